//! `bppo audit gradients` (Section "Gradient diagnostics", `app:grad`): the actor-loss gradient of a
//! frozen checkpoint split into its surrogate, entropy and penalty parts, with respect to the
//! policy mean mu and to log sigma, over B independently collected on-policy buffers.
//!
//! Each buffer is one rollout of the run's own shape (`num_envs` streams of `num_steps` steps) from
//! the frozen policy, under stream `GradientBuffer` of the seed convention with buffer index b, so
//! buffers differ by construction; their SHA-256 fingerprints (observations, samples, rewards,
//! done flags) are also checked for uniqueness before any statistic is computed (the paper's first
//! attempt replayed one buffer B times). Advantages come from GAE with the run's gamma, lambda and
//! truncation convention on rewards scaled by the run's frozen reward normaliser (when it had one).
//! The loss is the run's PPO actor loss on the whole buffer as one batch (advantages normalised over
//! the buffer); the policy is frozen, so every ratio is exactly 1.
//!
//! Per buffer and part: `<g_mu, mu>` on the paper's per-component scale (the mean over action
//! dimensions of the state-mean `(d L / d mu_i) mu_i`; the plain sum over all state-action
//! components, `d` times larger, is kept as `dot_mu_summed`), its cosine with mu
//! (undefined — `null` — when the part's gradient vector is exactly zero, as for the entropy part
//! under latent or no entropy, `eq:latentgrad`), the componentwise inward fraction (components where
//! a descent step moves mu toward 0, i.e. `g * mu > 0`, among components with `g != 0`), and the mean
//! per-dimension log-sigma gradient. Across buffers: means and 95% t-intervals.

use std::collections::BTreeMap;

use crate::error::{EvalError, Result};
use envs::{EnvFactory, StepOutcome};
use ppo::config::Truncation;
use ppo::head::ClipCounts;
use ppo::loss::{GradientParts, LossGrads, LossSettings, Minibatch, RolloutRows, minibatch_loss};
use ppo::rollout::RolloutBuffer;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde_json::{Value, json};

use crate::protocol::{Stream, mix, noise_rng, reset_seed};
use crate::results::{GRADIENTS_SCHEMA, GradientsResult, LogStdParts, MuPart, MuParts};
use crate::run::FrozenRun;
use crate::stats::t_interval;

/// One frozen on-policy buffer, `T x N` rows (row `t*N + k` is stream k at step t).
pub type Buffer = RolloutBuffer<f64>;

/// Index of the seed convention for episode `episode` of environment `env` of buffer `buffer`:
/// 24 bits of episode, 16 of environment, the rest buffer.
fn index(buffer: u64, env: u64, episode: u64) -> u64 {
    debug_assert!(episode < 1 << 24 && env < 1 << 16);
    (buffer << 40) | (env << 24) | episode
}

/// The episode slot that holds environment `env`'s action-noise stream (no buffer has 2^24 - 1
/// episodes per environment).
const NOISE_SLOT: u64 = (1 << 24) - 1;

/// The noise stream index of environment `env` of buffer `buffer`.
pub fn noise_index(buffer: u64, env: u64) -> u64 {
    index(buffer, env, NOISE_SLOT)
}

/// Collects buffer `b` (see the module docs).
pub fn collect_buffer(run: &FrozenRun, factory: &dyn EnvFactory, eval_seed: u64, b: u64) -> Result<Buffer> {
    let policy = run.policy();
    let cfg = run.config();
    let (n_envs, steps) = (cfg.num_envs, cfg.num_steps);
    let d = policy.action_dim();
    let od = policy.obs_dim();
    let reward_scale = run.loaded.meta.reward_normalizer.as_ref().map(|r| r.frozen());
    let mut envs = Vec::new();
    let mut obs = vec![0.0; n_envs * od];
    let mut episode = vec![0u64; n_envs];
    let mut rngs = Vec::new();
    for k in 0..n_envs {
        let mut env = factory.make(run.task())?;
        env.reset(
            reset_seed(eval_seed, Stream::GradientBuffer, index(b, k as u64, 0)),
            &mut obs[k * od..(k + 1) * od],
        )?;
        envs.push(env);
        rngs.push(noise_rng(eval_seed, Stream::GradientBuffer, noise_index(b, k as u64)));
    }
    let mut buf = Buffer::new(n_envs);
    let mut norm = vec![0.0; od];
    let mut sample = vec![0.0; d];
    let mut action = vec![0.0; d];
    let mut counts = ClipCounts::default();
    let mut next = vec![0.0; od];
    let mut noise = vec![Vec::new(); n_envs];
    for t in 0..steps {
        for k in 0..n_envs {
            let o = &obs[k * od..(k + 1) * od];
            policy.normalize_obs(o, &mut norm);
            let out = policy.actor_outputs_normalized(&norm, 1);
            let v = policy.values_normalized(&norm, 1)[0];
            let logp = policy.sample_step(&norm, &out, t, &mut noise[k], &mut rngs[k], &mut sample, &mut counts)?;
            policy.execute(&sample, &mut action, &mut counts);
            let StepOutcome { reward, terminated, truncated, .. } = envs[k].step(&action, &mut next)?;
            let r = match &reward_scale {
                Some(scale) => scale.apply(reward),
                None => reward,
            };
            buf.push_obs(&norm);
            buf.push_policy(&out, &[v]);
            buf.push_sample(&sample, logp);
            buf.push_outcome(r, terminated || truncated);
            if truncated && !terminated && cfg.truncation == Truncation::Sb3 {
                // SB3 bootstraps a timeout with the value of the terminal observation.
                let mut tn = vec![0.0; od];
                policy.normalize_obs(&next, &mut tn);
                let row = buf.len() - 1;
                buf.bootstrap_timeout(row, cfg.gamma, policy.values_normalized(&tn, 1)[0]);
            }
            if terminated || truncated {
                episode[k] += 1;
                envs[k].reset(
                    reset_seed(eval_seed, Stream::GradientBuffer, index(b, k as u64, episode[k])),
                    &mut obs[k * od..(k + 1) * od],
                )?;
            } else {
                obs[k * od..(k + 1) * od].copy_from_slice(&next);
            }
        }
    }
    let mut last_values = vec![0.0; n_envs];
    for k in 0..n_envs {
        policy.normalize_obs(&obs[k * od..(k + 1) * od], &mut norm);
        last_values[k] = policy.values_normalized(&norm, 1)[0];
    }
    buf.compute_advantages(&last_values, cfg.gamma, cfg.gae_lambda);
    Ok(buf)
}

/// Refuses duplicated buffers, naming the first pair.
pub fn check_unique(fingerprints: &[String]) -> Result<()> {
    let mut seen: BTreeMap<&str, usize> = BTreeMap::new();
    for (i, f) in fingerprints.iter().enumerate() {
        if let Some(j) = seen.insert(f.as_str(), i) {
            return Err(EvalError::Refused(format!(
                "buffers {j} and {i} are identical (SHA-256 {f}); refusing to compute statistics over replayed data"
            )));
        }
    }
    Ok(())
}

/// Per-buffer statistics of one gradient part.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PartStats {
    /// `<g_mu, mu>` on the paper's scale: the mean over action dimensions of the state-mean
    /// `(d L / d mu_i) mu_i`, i.e. the sum over all `N x d` components of `g * mu` (where `g`
    /// already carries the minibatch's `1/N`) divided by `d`.
    pub dot_mu: f64,
    /// The plain sum over all `N x d` components of `g * mu` (`d` times [`Self::dot_mu`]).
    pub dot_mu_summed: f64,
    /// `None` when the part's gradient with respect to mu is exactly zero.
    pub cosine: Option<f64>,
    pub inward_fraction: Option<f64>,
    pub mean_log_std: f64,
}

/// The statistics of one part's gradient `g_mu` (`N x d`, with the loss's `1/N`) against the means
/// `mu`, for a `d`-dimensional policy.
pub fn part_stats(g_mu: &[f64], mu: &[f64], g_log_std: &[f64], d: usize) -> PartStats {
    let (mut dot, mut gg, mut mm, mut inward, mut nonzero) = (0.0, 0.0, 0.0, 0usize, 0usize);
    for (&g, &m) in g_mu.iter().zip(mu) {
        dot += g * m;
        gg += g * g;
        mm += m * m;
        if g != 0.0 {
            nonzero += 1;
            if g * m > 0.0 {
                inward += 1;
            }
        }
    }
    let cosine = (gg > 0.0 && mm > 0.0).then(|| dot / (gg.sqrt() * mm.sqrt()));
    let inward_fraction = (nonzero > 0).then(|| inward as f64 / nonzero as f64);
    let mean_log_std = if g_log_std.is_empty() { 0.0 } else { g_log_std.iter().sum::<f64>() / g_log_std.len() as f64 };
    PartStats { dot_mu: dot / d as f64, dot_mu_summed: dot, cosine, inward_fraction, mean_log_std }
}

/// The run's loss settings as the audit evaluates them: always the exact f64 estimator (the f32
/// training path's fast transcendentals are a speed device, not part of the objective).
pub fn audit_loss_settings(run: &FrozenRun) -> Result<LossSettings> {
    let mut settings = run.config().loss_settings()?;
    settings.fast_math = false;
    Ok(settings)
}

/// The standard normals of the entropy estimator for buffer `b` (`n x` what the run's entropy term
/// needs per state; empty when it needs none), from their own stream of the seed convention.
pub fn entropy_eps(run: &FrozenRun, n: usize, eval_seed: u64, b: u64) -> Result<Vec<f64>> {
    let noise = run.config().objective()?.entropy_noise_per_state(run.policy().action_dim());
    if noise == 0 {
        return Ok(Vec::new());
    }
    let mut rng = ChaCha8Rng::seed_from_u64(mix(eval_seed, Stream::GradientBuffer, index(b, 0xffff, 0)));
    Ok((0..n * noise).map(|_| StandardNormal.sample(&mut rng)).collect())
}

/// The frozen buffer as one PPO minibatch (`eps`: from [`entropy_eps`]).
pub fn minibatch<'a>(run: &'a FrozenRun, buf: &'a Buffer, eps: &'a [f64]) -> Minibatch<'a> {
    Minibatch {
        n: buf.len(),
        actor_out: &buf.actor_out,
        log_std: run.policy().log_std(),
        values: &buf.values,
        rollout: RolloutRows {
            samples: &buf.samples,
            old_logp: &buf.logp,
            advantages: &buf.advantages,
            returns: &buf.returns,
            old_values: &buf.values,
            entropy_eps: eps,
        },
    }
}

/// The gradient parts of the run's actor loss on buffer `b`.
pub fn buffer_parts(run: &FrozenRun, buf: &Buffer, eval_seed: u64, b: u64) -> Result<GradientParts> {
    let eps = entropy_eps(run, buf.len(), eval_seed, b)?;
    let mut grads = LossGrads::default();
    let mut parts = GradientParts::default();
    minibatch_loss(
        run.policy().head(),
        &audit_loss_settings(run)?,
        &minibatch(run, buf, &eps),
        &mut grads,
        Some(&mut parts),
    )?;
    Ok(parts)
}

/// The gradient audit decomposes the loss gradient with respect to a Gaussian mean and log sigma,
/// so it runs on exactly the heads that have them ([`ppo::head::HeadKind::has_latent_gaussian`];
/// study planners ask the same rule).
pub fn refuse_unless_audited(run: &FrozenRun) -> Result<()> {
    let head = run.policy().head().kind;
    if !head.has_latent_gaussian() {
        return Err(EvalError::Refused(format!(
            "run {} has a {head} head; the gradient audit decomposes the Gaussian mean and log sigma",
            run.run_dir.display()
        )));
    }
    Ok(())
}

/// Collects buffers `0..buffers` and runs [`audit_buffers`] on them.
pub fn audit(run: &FrozenRun, factory: &dyn EnvFactory, buffers: usize, eval_seed: u64) -> Result<GradientsResult> {
    if buffers < 2 {
        return Err(EvalError::Refused(format!(
            "--buffers {buffers}: expected at least 2 independent buffers for intervals"
        )));
    }
    refuse_unless_audited(run)?;
    let collected: Vec<(u64, Buffer)> = {
        use rayon::prelude::*;
        (0..buffers as u64)
            .into_par_iter()
            .map(|b| Ok((b, collect_buffer(run, factory, eval_seed, b)?)))
            .collect::<Result<_>>()?
    };
    audit_buffers(run, &collected, eval_seed)
}

/// The `bppo.gradients/2` result of already collected buffers `(index, buffer)`. Their
/// fingerprints are checked for uniqueness before anything else: a replayed buffer is an error.
pub fn audit_buffers(run: &FrozenRun, collected: &[(u64, Buffer)], eval_seed: u64) -> Result<GradientsResult> {
    let fingerprints: Vec<String> = collected.iter().map(|(_, b)| b.fingerprint()).collect();
    check_unique(&fingerprints)?;
    let buffers = collected.len();
    if buffers < 2 {
        return Err(EvalError::Refused(format!(
            "{buffers} buffers: expected at least 2 independent buffers for intervals"
        )));
    }
    refuse_unless_audited(run)?;
    let has_penalty = run.config().objective()?.penalty.is_some();
    let mut per: BTreeMap<&str, Vec<PartStats>> = BTreeMap::new();
    let mut net_log_std = Vec::new();
    for (b, buf) in collected {
        let p = buffer_parts(run, buf, eval_seed, *b)?;
        let head = run.policy().head();
        let n = buf.len();
        let mu = head.mean_columns(&buf.actor_out, n);
        let d = run.policy().action_dim();
        let s = part_stats(&head.mean_columns(&p.surrogate_out, n), &mu, &p.surrogate_log_std, d);
        let e = part_stats(&head.mean_columns(&p.entropy_out, n), &mu, &p.entropy_log_std, d);
        let q = part_stats(&head.mean_columns(&p.penalty_out, n), &mu, &p.penalty_log_std, d);
        net_log_std.push(s.mean_log_std + e.mean_log_std + q.mean_log_std);
        per.entry("surrogate").or_default().push(s);
        per.entry("entropy").or_default().push(e);
        per.entry("penalty").or_default().push(q);
    }
    let summarize = |v: &[PartStats]| -> MuPart {
        let dots: Vec<f64> = v.iter().map(|s| s.dot_mu).collect();
        let summed: Vec<f64> = v.iter().map(|s| s.dot_mu_summed).collect();
        let cos: Option<Vec<f64>> = v.iter().map(|s| s.cosine).collect();
        let inward: Option<Vec<f64>> = v.iter().map(|s| s.inward_fraction).collect();
        MuPart {
            dot_mu: t_interval(&dots),
            dot_mu_summed: t_interval(&summed),
            cosine: cos.map(|c| t_interval(&c)),
            inward_fraction: inward.map(|c| c.iter().sum::<f64>() / c.len() as f64),
            per_buffer_dot_mu: dots,
            per_buffer_dot_mu_summed: summed,
        }
    };
    let ls = |v: &[PartStats]| t_interval(&v.iter().map(|s| s.mean_log_std).collect::<Vec<_>>());
    let settings = json!({ "buffers": buffers, "eval_seed": eval_seed, "num_envs": run.config().num_envs, "num_steps": run.config().num_steps });
    Ok(GradientsResult {
        header: run.header(GRADIENTS_SCHEMA, &settings),
        checkpoint: run.checkpoint_ref(),
        run: run.run_ref(),
        buffers,
        fingerprints,
        mu: MuParts {
            surrogate: summarize(&per["surrogate"]),
            entropy: summarize(&per["entropy"]),
            penalty: has_penalty.then(|| summarize(&per["penalty"])),
        },
        log_std: LogStdParts {
            surrogate: ls(&per["surrogate"]),
            entropy: ls(&per["entropy"]),
            penalty: has_penalty.then(|| ls(&per["penalty"])),
            net: t_interval(&net_log_std),
        },
    })
}

pub fn summary(r: &GradientsResult) -> String {
    let v = &crate::results::to_json_value(r);
    let fmt = |p: &str| match v.pointer(p) {
        None => "n/a".to_string(),
        Some(Value::Null) => "undefined".to_string(),
        Some(x) => match (
            x.get("mean").and_then(Value::as_f64),
            x.pointer("/ci95/0").and_then(Value::as_f64),
            x.pointer("/ci95/1").and_then(Value::as_f64),
        ) {
            (Some(m), Some(lo), Some(hi)) => format!("{m:+.3e} [{lo:+.3e}, {hi:+.3e}]"),
            _ => x.to_string(),
        },
    };
    let mut s = format!("gradient decomposition over {} buffers (95% t-intervals)\n", v["buffers"]);
    for part in ["surrogate", "entropy", "penalty"] {
        if v.pointer(&format!("/mu/{part}")).is_some_and(|x| !x.is_null()) {
            s += &format!(
                "  {part:<9} <g_mu, mu> {}  cos {}  inward {}   d/dlog sigma {}\n",
                fmt(&format!("/mu/{part}/dot_mu")),
                fmt(&format!("/mu/{part}/cosine")),
                v.pointer(&format!("/mu/{part}/inward_fraction"))
                    .map(|x| if x.is_null() {
                        "undefined".into()
                    } else {
                        format!("{:.4}", x.as_f64().unwrap_or(f64::NAN))
                    })
                    .unwrap_or_default(),
                fmt(&format!("/log_std/{part}"))
            );
        }
    }
    s += &format!("  net d/dlog sigma {}\n", fmt("/log_std/net"));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_gradient_has_undefined_cosine_never_zero() {
        let s = part_stats(&[0.0; 4], &[1.0, -2.0, 0.5, 0.0], &[0.0; 2], 2);
        assert_eq!(s.cosine, None);
        assert_eq!(s.inward_fraction, None);
        assert_eq!(s.dot_mu, 0.0);
        let s = part_stats(&[1.0, -2.0, 0.0, 0.0], &[1.0, -2.0, 0.5, 0.0], &[1.0, 3.0], 2);
        assert!((s.cosine.unwrap() - 5.0 / (5f64.sqrt() * 5.25f64.sqrt())).abs() < 1e-12);
        assert_eq!(s.inward_fraction, Some(1.0));
        assert_eq!(s.mean_log_std, 2.0);
    }

    /// A hand-made buffer of N = 3 states and d = 4 dimensions: the summed `<g, mu>` is d times the
    /// paper's per-component figure, which is the mean over dimensions of the state-mean of
    /// `(d L / d mu_i) mu_i` (g carries the loss's 1/N).
    #[test]
    fn dot_mu_is_reported_per_component_and_summed() {
        let (n, d) = (3usize, 4usize);
        let dl_dmu: Vec<f64> = (0..n * d).map(|k| 0.1 * k as f64 - 0.4).collect();
        let mu: Vec<f64> = (0..n * d).map(|k| (k as f64 * 0.7).sin()).collect();
        let g: Vec<f64> = dl_dmu.iter().map(|x| x / n as f64).collect();
        let s = part_stats(&g, &mu, &[], d);
        let mut per_component = 0.0;
        for i in 0..d {
            let state_mean = (0..n).map(|k| dl_dmu[k * d + i] * mu[k * d + i]).sum::<f64>() / n as f64;
            per_component += state_mean / d as f64;
        }
        assert!((s.dot_mu - per_component).abs() < 1e-15, "{} vs {per_component}", s.dot_mu);
        assert!((s.dot_mu_summed / s.dot_mu - d as f64).abs() < 1e-12);
    }

    /// Every environment of every buffer has its own noise stream, distinct from every reset seed
    /// (a noise slot that overlapped the environment bits would give all environments one stream).
    #[test]
    fn noise_streams_are_distinct_per_environment_and_buffer() {
        let mut seen = std::collections::BTreeSet::new();
        for b in 0..4 {
            for k in 0..300 {
                assert!(seen.insert(noise_index(b, k)), "noise index of buffer {b} env {k} repeats");
                for e in 0..3 {
                    assert!(seen.insert(index(b, k, e)));
                }
            }
            assert!(seen.insert(index(b, 0xffff, 0)));
        }
    }

    #[test]
    fn duplicated_buffers_are_rejected() {
        let f = vec!["a".to_string(), "b".into(), "a".into()];
        let err = check_unique(&f).unwrap_err().to_string();
        assert!(err.contains("buffers 0 and 2"), "{err}");
        assert!(check_unique(&["a".into(), "b".into()]).is_ok());
    }
}
