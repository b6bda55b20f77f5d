//! The training configuration and network tables (tab:hyperparams, tab:networks), read back from the
//! runs themselves: every value comes from a run's resolved `config.toml` and the layer sizes
//! recorded in its checkpoints, never from preset defaults. One column per task; where the
//! conditions of a task differ in a setting (the entropy coefficient, say), the cell lists the value
//! of each condition.

use std::fmt::Write as _;

use nn::mlp::Activation;
use ppo::config::TrainConfig;
use ppo::head::HeadKind;

use crate::exec::StudyDir;

/// One training run as the tables read it.
struct RunView {
    label: String,
    task: String,
    cfg: TrainConfig,
    actor: Vec<usize>,
    critic: Vec<usize>,
    /// The head as the checkpoint records it (its resolved map and boxes).
    head: ppo::head::ActionHead,
}

/// The first seed of every condition whose run has a resolved config and a checkpoint, with the
/// files read.
fn runs(dir: &StudyDir) -> (Vec<RunView>, Vec<String>) {
    let mut views = Vec::new();
    let mut sources = Vec::new();
    for c in &dir.plan.conditions {
        for seed in &dir.spec.seeds {
            let rel = format!("runs/{}-s{seed}", c.label);
            let run = dir.root.join(&rel);
            let Ok(cfg) = ppo::run_dir::read_run_config(&run) else { continue };
            let Some(meta) = first_checkpoint_meta(&run.join("checkpoints")) else { continue };
            sources.push(format!("{rel}/config.toml"));
            sources.push(format!("{rel}/checkpoints/{}", meta.0));
            views.push(RunView {
                label: c.label.clone(),
                task: c.task.name.clone(),
                cfg,
                actor: meta.1.actor_sizes,
                critic: meta.1.critic_sizes,
                head: meta.1.head,
            });
            break;
        }
    }
    (views, sources)
}

fn first_checkpoint_meta(dir: &std::path::Path) -> Option<(String, ppo::checkpoint::CheckpointMeta)> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.ends_with(".json"))
        .collect();
    names.sort();
    let name = names.into_iter().next()?;
    let meta = serde_json::from_str(&std::fs::read_to_string(dir.join(&name)).ok()?).ok()?;
    Some((name, meta))
}

fn layers(sizes: &[usize], activation: Activation) -> String {
    let chain = sizes.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(" → ");
    let act = match activation {
        Activation::Tanh => "tanh",
        Activation::Relu => "ReLU",
    };
    format!("{chain}, {act} hidden layers")
}

fn mlp_params(sizes: &[usize]) -> usize {
    sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
}

/// The log sigma parameters outside the networks: the shared vector, or gSDE's matrix.
fn log_std_params(r: &RunView) -> usize {
    match &r.head.gsde {
        Some(g) => g.num_params(),
        None if r.head.has_log_std_parameter() => r.head.action_dim(),
        None => 0,
    }
}

/// Trainable parameters: actor, critic and the log sigma parameters outside them.
fn parameters(r: &RunView) -> usize {
    mlp_params(&r.actor) + mlp_params(&r.critic) + log_std_params(r)
}

fn thousands(n: usize) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, ch) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(ch);
    }
    out
}

fn on_off(on: bool, detail: String) -> String {
    if on { detail } else { "none".into() }
}

type Row = (&'static str, fn(&RunView) -> String);

const HYPERPARAMS: &[Row] = &[
    ("Observation / action dimensions", |r| format!("{} / {}", r.actor[0], r.head.action_dim())),
    ("Parallel environments", |r| r.cfg.num_envs.to_string()),
    ("Rollout length (per environment)", |r| r.cfg.num_steps.to_string()),
    ("Rollout batch", |r| thousands(r.cfg.num_envs * r.cfg.num_steps)),
    ("Minibatch size", |r| {
        format!("{} ({} minibatches)", r.cfg.minibatch_size, r.cfg.num_envs * r.cfg.num_steps / r.cfg.minibatch_size)
    }),
    ("Update epochs", |r| r.cfg.update_epochs.to_string()),
    ("Optimizer", |r| format!("Adam, eps = {:e}", r.cfg.adam_eps)),
    ("Learning rate", |r| {
        format!("{:e}, {}", r.cfg.learning_rate, if r.cfg.anneal_lr { "linearly annealed" } else { "constant" })
    }),
    ("Discount gamma", |r| r.cfg.gamma.to_string()),
    ("GAE lambda", |r| r.cfg.gae_lambda.to_string()),
    ("PPO clip coefficient", |r| r.cfg.clip_coef.to_string()),
    ("Value-loss coefficient", |r| format!("{} (loss scale {})", r.cfg.vf_coef, r.cfg.value_loss_scale)),
    ("Value clipping", |r| on_off(r.cfg.clip_vloss, format!("enabled, clip coefficient {}", r.cfg.vf_clip_coef))),
    ("Advantage normalization", |r| if r.cfg.norm_adv { "per minibatch".into() } else { "none".into() }),
    ("Maximum gradient norm", |r| r.cfg.max_grad_norm.to_string()),
    ("Initial log sigma", |r| r.cfg.network.log_std_init.to_string()),
    ("Observation normalization", |r| {
        on_off(r.cfg.normalize_obs, format!("running mean/variance, clipped to [-{0}, {0}]", r.cfg.obs_clip))
    }),
    ("Reward normalization", |r| {
        on_off(
            r.cfg.normalize_reward,
            format!("running return normalization, clipped to [-{0}, {0}]", r.cfg.reward_clip),
        )
    }),
    ("Action head", |r| {
        let latent = match r.head.latent_box {
            Some(b) => format!("latent box [-{b}, {b}]"),
            None => "unbounded latent".into(),
        };
        match r.head.kind {
            HeadKind::Tanh => format!("tanh, {} map, {latent}", r.head.squash),
            kind => format!("{kind}, {latent}"),
        }
    }),
    // The coefficients the loss uses (the condition resolved for the head), not the raw settings.
    ("Entropy coefficient", |r| match r.cfg.loss_settings() {
        Ok(s) if s.objective.entropy_bonus => s.objective.ent_coef.to_string(),
        Ok(_) => "0".into(),
        Err(e) => format!("unresolvable: {e}"),
    }),
    ("Executed-entropy samples", |r| format!("K = {}, antithetic", r.cfg.executed_samples)),
    ("Mean penalty", |r| match r.cfg.loss_settings() {
        Ok(s) => s.objective.penalty.map_or("none".into(), |(pen, lambda)| format!("{pen}, lambda = {lambda}")),
        Err(e) => format!("unresolvable: {e}"),
    }),
    ("Network precision", |r| r.cfg.precision.to_string()),
    ("Environment steps", |r| thousands(r.cfg.total_steps as usize)),
];

const NETWORKS: &[Row] = &[
    ("Actor mean", |r| layers(&r.actor, r.cfg.network.activation)),
    ("Critic", |r| layers(&r.critic, r.cfg.network.activation)),
    ("Actor dispersion", |r| {
        let init = r.cfg.network.log_std_init;
        if let Some(g) = &r.head.gsde {
            let shape =
                if g.full_std { format!("{} x {}", g.features, g.action_dim) } else { format!("{} x 1", g.features) };
            let std = if g.use_expln { "expln" } else { "exp" };
            let freq =
                if g.sample_freq > 0 { format!("every {} steps", g.sample_freq) } else { "once per rollout".into() };
            format!("gSDE: {shape} learned log std ({std}), initialized to {init}; exploration matrix drawn {freq}")
        } else if let Some(s) = &r.head.state_log_std {
            format!(
                "per-state log sigma from {} more actor outputs, {} onto [{}, {}], starting at {init}",
                r.head.action_dim(),
                if s.kind == ppo::head::LogStdKind::StateTanh { "tanh-rescaled" } else { "clamped" },
                s.min,
                s.max
            )
        } else if r.head.has_latent_gaussian() {
            format!("{} learned log sigma, initialized to {init}", r.head.action_dim())
        } else {
            "Beta concentrations from the actor output".into()
        }
    }),
    ("Initialization", |r| {
        format!("{} (orthogonal; gains sqrt 2 hidden, 0.01 actor output, 1 critic output)", r.cfg.network.init)
    }),
    ("Trainable parameters", |r| thousands(parameters(r))),
];

/// The cell of one setting for one task: the value most conditions share, then the conditions that
/// differ from it by label (`0.001; none: 0`).
fn cell(runs: &[&RunView], f: fn(&RunView) -> String) -> String {
    let values: Vec<String> = runs.iter().map(|r| f(r)).collect();
    let mut counts: Vec<(&String, usize)> = Vec::new();
    for v in &values {
        match counts.iter_mut().find(|c| c.0 == v) {
            Some(c) => c.1 += 1,
            None => counts.push((v, 1)),
        }
    }
    // The most common value; among equally common ones, the first condition's.
    let Some(common) = counts.iter().fold(None::<(&String, usize)>, |best, c| match best {
        Some(b) if b.1 >= c.1 => Some(b),
        _ => Some(*c),
    }) else {
        return String::new();
    };
    let mut parts = vec![common.0.clone()];
    for (r, v) in runs.iter().zip(&values) {
        if v != common.0 {
            parts.push(format!("{}: {v}", r.label));
        }
    }
    parts.join("; ")
}

fn latex_escape(s: &str) -> String {
    s.replace('\\', "\\textbackslash{}")
        .replace('_', "\\_")
        .replace('%', "\\%")
        .replace('&', "\\&")
        .replace('#', "\\#")
        .replace('→', "$\\rightarrow$")
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// One rendered table: Markdown, LaTeX, HTML.
pub(super) struct Rendered {
    pub md: String,
    pub tex: String,
    pub html: String,
}

fn render(title: &str, label: &str, rows: &[Row], tasks: &[(String, Vec<&RunView>)]) -> Rendered {
    let names: Vec<&str> = tasks.iter().map(|t| t.0.as_str()).collect();
    let mut md =
        format!("## {title} ({label})\n\n| Setting | {} |\n|---|{}\n", names.join(" | "), "---|".repeat(names.len()));
    let mut tex = format!(
        "% {title} ({label}), read from the runs' resolved configurations\n\\begin{{tabular}}{{l{}}}\n\\toprule\nSetting & {} \\\\\n\\midrule\n",
        "p{0.35\\textwidth}".repeat(names.len()),
        names.iter().map(|n| latex_escape(n)).collect::<Vec<_>>().join(" & ")
    );
    let mut html = format!(
        "<h2>{title} ({label})</h2><table><tr><th>Setting</th>{}</tr>",
        names.iter().map(|n| format!("<th>{}</th>", html_escape(n))).collect::<String>()
    );
    for (name, f) in rows {
        let cells: Vec<String> = tasks.iter().map(|(_, runs)| cell(runs, *f)).collect();
        let _ = writeln!(md, "| {name} | {} |", cells.join(" | "));
        let _ = writeln!(
            tex,
            "{} & {} \\\\",
            latex_escape(name),
            cells.iter().map(|c| latex_escape(c)).collect::<Vec<_>>().join(" & ")
        );
        let _ = write!(
            html,
            "<tr><td>{}</td>{}</tr>",
            html_escape(name),
            cells.iter().map(|c| format!("<td>{}</td>", html_escape(c))).collect::<String>()
        );
    }
    md.push('\n');
    tex.push_str("\\bottomrule\n\\end{tabular}\n");
    html.push_str("</table>");
    Rendered { md, tex, html }
}

/// tab:hyperparams and tab:networks of the study's runs, and the files they were read from; `None`
/// when no run has a resolved configuration and a checkpoint yet.
pub(super) fn config_tables(dir: &StudyDir) -> Option<(Rendered, Rendered, Vec<String>)> {
    let (views, sources) = runs(dir);
    if views.is_empty() {
        return None;
    }
    let mut tasks: Vec<(String, Vec<&RunView>)> = Vec::new();
    for v in &views {
        match tasks.iter_mut().find(|t| t.0 == v.task) {
            Some(t) => t.1.push(v),
            None => tasks.push((v.task.clone(), vec![v])),
        }
    }
    Some((
        render("Training configuration", "tab:hyperparams", HYPERPARAMS, &tasks),
        render("Policy and value networks", "tab:networks", NETWORKS, &tasks),
        sources,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameter_counts_of_the_paper_networks() {
        // tab:networks: Dog-Stand 39,565; MyoLeg 671,393.
        let dog = mlp_params(&[223, 64, 64, 38]) + mlp_params(&[223, 64, 64, 1]) + 38;
        let myo = mlp_params(&[101, 512, 512, 80]) + mlp_params(&[101, 512, 512, 1]) + 80;
        assert_eq!((thousands(dog), thousands(myo)), ("39,565".to_string(), "671,393".to_string()));
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(1000), "1,000");
    }
}
