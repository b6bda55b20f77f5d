//! `bppo train`: PPO on any registered task, with the paper's entropy conditions and heads.
//!
//! Configuration layers: `--preset` (default `quick`; `cleanrl-dog`, `sb3-myoleg` reproduce the
//! appendix table), then `--config FILE.toml`, then `--set KEY=VALUE` (dotted keys, TOML values),
//! then the explicit flags below, then task options (`--KEY VALUE` after the flags, e.g.
//! `--action-dim 8`). The resolved configuration is written to `OUT/config.toml`;
//! `--resume OUT` continues a run from `OUT/resume.safetensors` with exactly that configuration.

use crate::ExitCode;
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use mujoco_tasks::TaskRegistry;
use ppo::config::{Flags, Precision, Preset, TrainConfig, resolve};
use ppo::head::HeadKind;
use ppo::metrics::IterationMetrics;
use ppo::objective::Condition;
use ppo::run_dir::{create_run_dir, read_run_config, train, train_holding};

#[derive(Args)]
pub struct TrainArgs {
    /// Preset (`quick` trains the built-in bounded-reach task).
    #[arg(long, value_enum, default_value_t = Preset::Quick)]
    preset: Preset,
    /// A TOML file of configuration fields overriding the preset.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override any configuration field: KEY=VALUE (dotted keys, TOML values), repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Task name (see `bppo env list`).
    #[arg(long)]
    task: Option<String>,
    /// Entropy condition or mean penalty.
    #[arg(long, value_enum)]
    condition: Option<Condition>,
    /// Policy head.
    #[arg(long, value_enum)]
    head: Option<HeadKind>,
    #[arg(long)]
    seed: Option<u64>,
    /// Environment steps to train for (rounded down to whole rollouts).
    #[arg(long)]
    steps: Option<u64>,
    #[arg(long)]
    num_envs: Option<usize>,
    /// Network precision.
    #[arg(long, value_enum)]
    precision: Option<Precision>,
    /// Output run directory (created; must not exist or be empty).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this directory (no other configuration flags allowed).
    #[arg(long, conflicts_with_all = ["preset", "config", "set", "task", "condition", "head", "seed", "steps", "num_envs", "precision", "out"])]
    resume: Option<PathBuf>,
    /// No progress bar; one summary line per iteration on stderr instead.
    #[arg(long)]
    quiet: bool,
    /// Task options: `--KEY VALUE` pairs passed to the task, after this command's own flags or mixed
    /// with them (a name that is one of this command's flags is read as that flag).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, value_name = "--KEY VALUE")]
    options: Vec<String>,
}

fn resolved_config(a: &TrainArgs) -> anyhow::Result<TrainConfig> {
    let file = match &a.config {
        Some(p) => {
            Some(std::fs::read_to_string(p).with_context(|| format!("cannot read config file {}", p.display()))?)
        }
        None => None,
    };
    let flags = Flags {
        condition: a.condition,
        head: a.head,
        seed: a.seed,
        total_steps: a.steps,
        num_envs: a.num_envs,
        precision: a.precision,
    };
    let mut cfg = resolve(a.preset, file.as_deref(), &a.set, &flags)?;
    if let Some(t) = &a.task {
        let spec = crate::cmd::env::task_spec(t, &a.options)?;
        if spec.name != cfg.task.name {
            cfg.task.options.clear();
        }
        cfg.task.name = spec.name;
        cfg.task.options.extend(spec.options);
    } else if !a.options.is_empty() {
        let spec = crate::cmd::env::task_spec(&cfg.task.name, &a.options)?;
        cfg.task.options.extend(spec.options);
    }
    cfg.validate()?;
    Ok(cfg)
}

pub fn run_train(a: TrainArgs) -> anyhow::Result<ExitCode> {
    let (cfg, dir, resume, lock) = match &a.resume {
        Some(dir) => {
            if !a.options.is_empty() {
                bail!("--resume takes no task options (the run's config.toml fixes them)");
            }
            (read_run_config(dir)?, dir.clone(), true, None)
        }
        None => {
            let cfg = resolved_config(&a)?;
            let out = a.out.clone().ok_or_else(|| anyhow::anyhow!("--out DIR is required (or --resume DIR)"))?;
            // Build one environment and the head on its box first, so that a bad task, option or
            // action box fails before anything is written.
            use envs::EnvFactory;
            let env = TaskRegistry.make(&cfg.task)?;
            ppo::policy::head_for(&cfg, env.spec())?;
            let lock = create_run_dir(&out, &cfg)?;
            (cfg, out, false, Some(lock))
        }
    };
    let iterations = cfg.num_iterations();
    let batch = cfg.batch_size() as u64;
    let bar = if a.quiet {
        ProgressBar::hidden()
    } else {
        let b = ProgressBar::new(iterations * batch);
        b.set_style(
            ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} steps  {per_sec}  ETA {eta}  {msg}",
            )
            .unwrap(),
        );
        b
    };
    let quiet = a.quiet;
    let mut observer = |m: &IterationMetrics| {
        bar.set_position(m.global_step);
        let msg = format!("return {:.2}  log_std {:.3}  kl {:.4}", m.episode_return, m.mean_log_std, m.approx_kl);
        if quiet {
            eprintln!("iter {:>5}  step {:>10}  {msg}  sps {:.0}", m.iteration, m.global_step, m.sps);
        } else {
            bar.set_message(msg);
        }
    };
    let summary = match lock {
        Some(lock) => train_holding(lock, &cfg, &TaskRegistry, &dir, resume, &mut observer)?,
        None => train(&cfg, &TaskRegistry, &dir, resume, &mut observer)?,
    };
    bar.finish_and_clear();
    let last = summary.last.as_ref();
    println!(
        "trained {} iterations ({} steps) of {} / {} / {} / seed {}: final return {:.3}, mean log sigma {:.4}",
        summary.iterations,
        summary.global_step,
        cfg.task.name,
        cfg.condition,
        cfg.head,
        cfg.seed,
        last.map(|m| m.episode_return).unwrap_or(f64::NAN),
        last.map(|m| m.mean_log_std).unwrap_or(f64::NAN)
    );
    println!("run directory {}; final checkpoint {}", summary.run_dir.display(), summary.final_checkpoint.display());
    Ok(ExitCode::SUCCESS)
}
