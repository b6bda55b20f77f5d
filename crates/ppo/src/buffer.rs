//! Frozen-policy buffers and the actor-gradient split, for the evaluator and the gradient audits.
//!
//! [`collect_buffer`] runs a loaded (frozen) policy on one task instance with **caller-provided**
//! episode reset seeds and action-noise RNG, and computes GAE exactly as training would (the
//! checkpoint's truncation convention and, if the run normalised rewards, its *frozen* reward scale).
//! [`gradient_parts`] evaluates the PPO actor loss of the run's condition on such a buffer as one
//! minibatch and returns `d loss / d mu` per state and `d loss / d log sigma`, split into surrogate,
//! entropy and penalty parts ([`GradientParts`]). With a frozen policy the ratio is 1 at every sample.

use envs::{EnvFactory, TaskSpec};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::config::{Condition, TrainConfig, Truncation};
use crate::gae::gae;
use crate::head::{ClipCounts, HeadKind};
use crate::loss::{GradientParts, LossGrads, LossStats, Minibatch, minibatch_loss};
use crate::normalize::{NORMALIZE_EPSILON, RewardNormalizer};
use crate::policy::PolicyEval;

/// An on-policy buffer of one environment, step order.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OnPolicyBuffer {
    pub n: usize,
    pub obs_dim: usize,
    pub action_dim: usize,
    /// Raw observations (`n x obs_dim`).
    pub raw_obs: Vec<f64>,
    /// Normalised observations the policy saw (`n x obs_dim`).
    pub obs: Vec<f64>,
    /// Actor outputs (`n x actor_outputs`).
    pub actor_out: Vec<f64>,
    /// Stored samples (latent `u`, or Beta `x`), `n x action_dim`.
    pub samples: Vec<f64>,
    /// Executed actions, `n x action_dim`.
    pub actions: Vec<f64>,
    pub logp: Vec<f64>,
    pub values: Vec<f64>,
    /// Raw environment rewards.
    pub raw_rewards: Vec<f64>,
    /// Rewards as GAE saw them (frozen scaling, SB3 timeout bootstrap).
    pub rewards: Vec<f64>,
    pub dones: Vec<bool>,
    pub advantages: Vec<f64>,
    pub returns: Vec<f64>,
    /// Reset seeds of the episodes the buffer visited, in order.
    pub episode_seeds: Vec<u64>,
    pub clip_counts: ClipCounts,
}

impl OnPolicyBuffer {
    /// SHA-256 over the raw observations and samples (the paper's "buffer fingerprint": distinct
    /// buffers must have distinct fingerprints).
    pub fn fingerprint(&self) -> String {
        let mut bytes = Vec::with_capacity(8 * (self.raw_obs.len() + self.samples.len()));
        for x in self.raw_obs.iter().chain(&self.samples) {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
        crate::checkpoint::sha256_hex(&bytes)
    }
}

/// Frozen reward scaling: `r / sqrt(var + 1e-8)` with the checkpoint's return statistics, clipped.
fn frozen_reward_scale(rn: Option<&RewardNormalizer>, r: f64) -> f64 {
    match rn {
        Some(n) => (r / (n.rms.var[0] + NORMALIZE_EPSILON).sqrt()).clamp(-n.clip, n.clip),
        None => r,
    }
}

/// Collects `steps` transitions with a frozen policy. Episode `k` (0-based) resets with
/// `episode_seeds[k]`; it is an error if the buffer needs more episodes than seeds given. Samples are
/// drawn from `action_rng` (Gaussian heads: `d` standard normals per step in dimension order).
#[allow(clippy::too_many_arguments)]
pub fn collect_buffer(
    policy: &dyn PolicyEval,
    cfg: &TrainConfig,
    reward_normalizer: Option<&RewardNormalizer>,
    factory: &dyn EnvFactory,
    task: &TaskSpec,
    steps: usize,
    episode_seeds: &[u64],
    action_rng: &mut dyn Rng,
) -> anyhow::Result<OnPolicyBuffer> {
    let mut env = factory.make(task)?;
    let (od, ad) = (env.spec().obs_dim, env.spec().action_dim);
    if od != policy.obs_dim() || ad != policy.action_dim() {
        anyhow::bail!("task {} has obs/action dims {od}/{ad}; the policy expects {}/{}", task.name, policy.obs_dim(), policy.action_dim());
    }
    let head = policy.head().clone();
    let w = head.actor_outputs();
    let mut b = OnPolicyBuffer { n: steps, obs_dim: od, action_dim: ad, ..Default::default() };
    let mut seeds = episode_seeds.iter();
    let mut next_seed = |b: &mut OnPolicyBuffer| -> anyhow::Result<u64> {
        let s = *seeds.next().ok_or_else(|| anyhow::anyhow!("the buffer needs more than the {} episode seeds given", episode_seeds.len()))?;
        b.episode_seeds.push(s);
        Ok(s)
    };
    let mut raw = vec![0.0; od];
    env.reset(next_seed(&mut b)?, &mut raw);
    let mut z = vec![0.0; od];
    let mut sample = vec![0.0; ad];
    let mut action = vec![0.0; ad];
    let mut next_raw = vec![0.0; od];
    let mut counts = ClipCounts::default();
    for _ in 0..steps {
        policy.normalize_obs(&raw, &mut z);
        let out = policy.actor_outputs_normalized(&z, 1);
        let v = policy.values_normalized(&z, 1)[0];
        let logp = head.sample(&out, policy.log_std(), action_rng, &mut sample, &mut counts)?;
        head.execute(&sample, &mut action, &mut counts);
        let o = env.step(&action, &mut next_raw);
        b.raw_obs.extend_from_slice(&raw);
        b.obs.extend_from_slice(&z);
        b.actor_out.extend_from_slice(&out[..w]);
        b.samples.extend_from_slice(&sample);
        b.actions.extend_from_slice(&action);
        b.logp.push(logp);
        b.values.push(v);
        b.raw_rewards.push(o.reward);
        let mut r = frozen_reward_scale(reward_normalizer, o.reward);
        if o.done() {
            if cfg.truncation == Truncation::Sb3 && o.truncated && !o.terminated {
                policy.normalize_obs(&next_raw, &mut z);
                r += cfg.gamma * policy.values_normalized(&z, 1)[0];
            }
            env.reset(next_seed(&mut b)?, &mut raw);
        } else {
            raw.copy_from_slice(&next_raw);
        }
        b.rewards.push(r);
        b.dones.push(o.done());
    }
    policy.normalize_obs(&raw, &mut z);
    let last = policy.values_normalized(&z, 1);
    b.advantages = vec![0.0; steps];
    b.returns = vec![0.0; steps];
    gae(&b.rewards, &b.values, &b.dones, &last, 1, cfg.gamma, cfg.gae_lambda, &mut b.advantages, &mut b.returns);
    b.clip_counts = counts;
    Ok(b)
}

/// The actor-loss gradient of the run's condition on `buffer` (one minibatch, advantages normalised
/// over the whole buffer when the run normalises them), split into surrogate, entropy and penalty
/// parts. Executed entropy draws its `n x (K/2) x d` normals from `eps_rng` in state order.
pub fn gradient_parts(policy: &dyn PolicyEval, cfg: &TrainConfig, buffer: &OnPolicyBuffer, eps_rng: &mut dyn Rng) -> anyhow::Result<(GradientParts, LossStats)> {
    let n = buffer.n;
    let head = policy.head();
    let actor_out = policy.actor_outputs_normalized(&buffer.obs, n);
    let values = policy.values_normalized(&buffer.obs, n);
    let settings = cfg.loss_settings();
    let mut eps = Vec::new();
    if cfg.condition == Condition::Executed && head.kind != HeadKind::Beta {
        for _ in 0..n * (cfg.executed_samples / 2) * head.action_dim() {
            eps.push(StandardNormal.sample(&mut *eps_rng));
        }
    }
    let mb = Minibatch {
        n,
        actor_out: &actor_out,
        log_std: policy.log_std(),
        values: &values,
        samples: &buffer.samples,
        old_logp: &buffer.logp,
        advantages: &buffer.advantages,
        returns: &buffer.returns,
        old_values: &buffer.values,
        entropy_eps: &eps,
    };
    let mut parts = GradientParts::default();
    let stats = minibatch_loss(head, &settings, &mb, &mut LossGrads::default(), Some(&mut parts))?;
    Ok((parts, stats))
}
