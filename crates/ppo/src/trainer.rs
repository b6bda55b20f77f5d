//! The PPO training loop: rollouts on a [`VecEnv`], GAE, minibatch updates, metrics, checkpoints,
//! resume.
//!
//! Random streams (all `ChaCha8Rng`, derivation in `docs/seeds.md`): `init` (network weights),
//! `action` (rollout sampling), `update` (minibatch permutations and the executed-entropy normals),
//! and the environment base seed `envs` from which [`envs::vec_env::episode_seed`] derives every
//! episode's reset seed. Nothing depends on thread counts or the clock (except the logged `sps`).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use envs::vec_env::{VecEnvState, VecStep, splitmix64};
use envs::{EnvFactory, EnvSpec, VecEnv};
use geometry::cells::{FourCells, PolicyBatch};
use geometry::maps::ActionBox;
use geometry::margin::{AbsoluteMargin, RangeMargin};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::adam::Adam;
use crate::checkpoint::{
    AdamMeta, CODE_REVISION, CheckpointFile, CheckpointKind, CheckpointMeta, EnvMeta, FORMAT, RngState, TensorSet,
    checkpoint_stem, record_sha256, write_atomic,
};
use crate::config::{Condition, Precision, TrainConfig, Truncation};
use crate::gae::gae;
use crate::head::{ClipCounts, HeadKind};
use crate::loss::{LossGrads, LossStats, Minibatch, minibatch_loss};
use crate::mlp::MlpTape;
use crate::normalize::RewardNormalizer;
use crate::pair::PairWorker;
use crate::policy::{Policy, PolicyWorkspace, mean_log_dispersion};
use crate::real::Real;
use crate::tensorboard::EventWriter;

/// Seed of a named random stream of a run: `splitmix64(splitmix64(seed) ^ fnv1a64(tag))`.
pub fn stream_seed(seed: u64, tag: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in tag.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    splitmix64(splitmix64(seed) ^ h)
}

/// One row of `metrics.csv` (one rollout + update).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IterationMetrics {
    pub iteration: u64,
    pub global_step: u64,
    pub learning_rate: f64,
    /// Episodes that ended during the rollout, and their mean raw return and length (NaN if none).
    pub episodes: u64,
    pub episode_return: f64,
    pub episode_length: f64,
    /// Mean log sigma (Beta: mean log of the Beta std over the rollout).
    pub mean_log_std: f64,
    /// Mean over minibatches of the entropy in the loss (latent H(u) when the condition has none).
    pub entropy: f64,
    pub approx_kl: f64,
    pub old_approx_kl: f64,
    pub clip_frac: f64,
    pub pg_loss: f64,
    pub value_loss: f64,
    pub entropy_loss: f64,
    pub penalty_loss: f64,
    /// Mean pre-clipping global gradient norm.
    pub grad_norm: f64,
    pub explained_variance: f64,
    /// Mean |mu| over the rollout's states and dimensions (NaN for Beta).
    pub mean_abs_mu: f64,
    /// Same-state four cells of the rollout at the 5% margin (NaN for Beta).
    pub p11: f64,
    pub p10: f64,
    pub p01: f64,
    /// Latent-interface clip incidence: fraction of components, and of steps with any component.
    pub latent_clip_components: f64,
    pub latent_clip_steps: f64,
    pub beta_edge_clamps: u64,
    /// Environment steps per second of this iteration (wall clock; the only nondeterministic column).
    pub sps: f64,
}

impl IterationMetrics {
    pub const COLUMNS: [&'static str; 27] = [
        "iteration",
        "global_step",
        "learning_rate",
        "episodes",
        "episode_return",
        "episode_length",
        "mean_log_std",
        "entropy",
        "approx_kl",
        "old_approx_kl",
        "clip_frac",
        "pg_loss",
        "value_loss",
        "entropy_loss",
        "penalty_loss",
        "grad_norm",
        "explained_variance",
        "mean_abs_mu",
        "p11",
        "p10",
        "p01",
        "latent_clip_components",
        "latent_clip_steps",
        "beta_edge_clamps",
        "sps",
        "",
        "",
    ];

    pub fn header() -> String {
        Self::COLUMNS.iter().filter(|c| !c.is_empty()).copied().collect::<Vec<_>>().join(",")
    }

    pub fn csv_row(&self) -> String {
        let f = |x: f64| format!("{x}");
        [
            self.iteration.to_string(),
            self.global_step.to_string(),
            f(self.learning_rate),
            self.episodes.to_string(),
            f(self.episode_return),
            f(self.episode_length),
            f(self.mean_log_std),
            f(self.entropy),
            f(self.approx_kl),
            f(self.old_approx_kl),
            f(self.clip_frac),
            f(self.pg_loss),
            f(self.value_loss),
            f(self.entropy_loss),
            f(self.penalty_loss),
            f(self.grad_norm),
            f(self.explained_variance),
            f(self.mean_abs_mu),
            f(self.p11),
            f(self.p10),
            f(self.p01),
            f(self.latent_clip_components),
            f(self.latent_clip_steps),
            self.beta_edge_clamps.to_string(),
            format!("{:.1}", self.sps),
        ]
        .join(",")
    }

    /// Scalars for TensorBoard (tag, value).
    pub fn scalars(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("charts/learning_rate", self.learning_rate),
            ("charts/episode_return", self.episode_return),
            ("charts/episode_length", self.episode_length),
            ("charts/sps", self.sps),
            ("policy/mean_log_std", self.mean_log_std),
            ("policy/mean_abs_mu", self.mean_abs_mu),
            ("policy/p11", self.p11),
            ("policy/p10", self.p10),
            ("policy/p01", self.p01),
            ("losses/entropy", self.entropy),
            ("losses/approx_kl", self.approx_kl),
            ("losses/old_approx_kl", self.old_approx_kl),
            ("losses/clip_frac", self.clip_frac),
            ("losses/policy_loss", self.pg_loss),
            ("losses/value_loss", self.value_loss),
            ("losses/entropy_loss", self.entropy_loss),
            ("losses/penalty_loss", self.penalty_loss),
            ("losses/grad_norm", self.grad_norm),
            ("losses/explained_variance", self.explained_variance),
            ("interface/latent_clip_components", self.latent_clip_components),
            ("interface/latent_clip_steps", self.latent_clip_steps),
            ("interface/beta_edge_clamps", self.beta_edge_clamps as f64),
        ]
    }
}

/// Rollout storage, `t * num_envs + i` order.
#[derive(Default)]
struct Rollout<T: Real> {
    obs: Vec<T>,
    samples: Vec<f64>,
    actor_out: Vec<f64>,
    logp: Vec<f64>,
    values: Vec<f64>,
    rewards: Vec<f64>,
    dones: Vec<bool>,
    advantages: Vec<f64>,
    returns: Vec<f64>,
}

/// The whole mutable state of a training run.
pub struct Trainer<T: Real> {
    pub cfg: TrainConfig,
    pub spec: EnvSpec,
    pub policy: Policy<T>,
    pub adam: Adam,
    vec_env: VecEnv,
    reward_norm: Option<RewardNormalizer>,
    rng_action: ChaCha8Rng,
    rng_update: ChaCha8Rng,
    /// Current (normalised) observations, `num_envs x obs_dim`.
    current_obs: Vec<f64>,
    pub iteration: u64,
    pub global_step: u64,
    rollout: Rollout<T>,
    /// The second update thread (`update_threads = 2`).
    helper: Option<PairWorker>,
    grad_actor: Vec<T>,
    grad_critic: Vec<T>,
    ws: PolicyWorkspace<T>,
}

impl<T: Real> Trainer<T> {
    /// A fresh run: builds the environments, initialises the policy and resets every environment.
    pub fn new(cfg: TrainConfig, factory: &dyn EnvFactory) -> anyhow::Result<Self> {
        cfg.validate()?;
        let vec_env = VecEnv::new(factory, &cfg.task, cfg.num_envs, stream_seed(cfg.seed, "envs"), cfg.env_threads)?;
        let spec = vec_env.spec().clone();
        let mut rng_init = ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "init"));
        let policy = Policy::<T>::new(&cfg, &spec, &mut rng_init)?;
        let adam = Adam::new(policy.num_params(), cfg.adam_eps);
        let reward_norm = cfg.normalize_reward.then(|| RewardNormalizer::new(cfg.num_envs, cfg.gamma, cfg.reward_clip));
        let mut t = Self::assemble(cfg, spec, policy, adam, vec_env, reward_norm)?;
        // The initial observations pass through the normaliser like every later one (Gymnasium's
        // NormalizeObservation.reset).
        let raw = t.vec_env.obs().to_vec();
        let d = t.spec.obs_dim;
        for i in 0..t.cfg.num_envs {
            t.observe(&raw[i * d..(i + 1) * d], i);
        }
        Ok(t)
    }

    fn assemble(
        cfg: TrainConfig,
        spec: EnvSpec,
        policy: Policy<T>,
        adam: Adam,
        vec_env: VecEnv,
        reward_norm: Option<RewardNormalizer>,
    ) -> anyhow::Result<Self> {
        let helper = if cfg.update_threads > 1 {
            Some(PairWorker::new().context("cannot start the update thread")?)
        } else {
            None
        };
        let n_actor = policy.actor.num_params();
        let n_critic = policy.critic.num_params();
        Ok(Self {
            rng_action: ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "action")),
            rng_update: ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "update")),
            current_obs: vec![0.0; cfg.num_envs * spec.obs_dim],
            cfg,
            spec,
            policy,
            adam,
            vec_env,
            reward_norm,
            iteration: 0,
            global_step: 0,
            rollout: Rollout::default(),
            helper,
            grad_actor: vec![T::ZERO; n_actor],
            grad_critic: vec![T::ZERO; n_critic],
            ws: PolicyWorkspace::default(),
        })
    }

    /// Normalises (and, when training with normalisation, first records) an observation of env `i`
    /// into `current_obs` row `i`.
    fn observe(&mut self, raw: &[f64], i: usize) {
        let d = self.spec.obs_dim;
        let row = &mut self.current_obs[i * d..(i + 1) * d];
        match self.policy.obs_normalizer.as_mut() {
            Some(n) => n.update_apply(raw, row),
            None => row.copy_from_slice(raw),
        }
    }

    pub fn num_iterations(&self) -> u64 {
        self.cfg.num_iterations()
    }

    pub fn is_done(&self) -> bool {
        self.iteration >= self.num_iterations()
    }

    /// One rollout of `num_steps` per environment, GAE, and `update_epochs` epochs of minibatch updates.
    pub fn run_iteration(&mut self) -> anyhow::Result<IterationMetrics> {
        let start = Instant::now();
        let cfg = self.cfg.clone();
        let (n_envs, steps) = (cfg.num_envs, cfg.num_steps);
        let (od, ad) = (self.spec.obs_dim, self.spec.action_dim);
        let w = self.policy.head.actor_outputs();
        let batch = n_envs * steps;
        let lr = if cfg.anneal_lr {
            (1.0 - self.iteration as f64 / cfg.num_iterations() as f64) * cfg.learning_rate
        } else {
            cfg.learning_rate
        };

        // ---- rollout ----
        let r = &mut self.rollout;
        r.obs.clear();
        r.samples.clear();
        r.actor_out.clear();
        r.logp.clear();
        r.values.clear();
        r.rewards.clear();
        r.dones.clear();
        let mut counts = ClipCounts::default();
        let mut vstep = VecStep::default();
        let mut out = Vec::new();
        let mut values = Vec::new();
        let mut sample = vec![0.0; ad];
        let mut actions = vec![0.0; n_envs * ad];
        let mut term_obs = vec![0.0; od];
        let (mut ep_count, mut ep_ret, mut ep_len) = (0u64, 0.0, 0.0);
        for _ in 0..steps {
            self.policy.forward_normalized(&self.current_obs, n_envs, &mut self.ws, &mut out, Some(&mut values));
            self.rollout.obs.extend(self.current_obs.iter().map(|&x| T::from_f64(x)));
            for i in 0..n_envs {
                let row = &out[i * w..(i + 1) * w];
                let logp = self.policy.head.sample(
                    row,
                    &self.policy.log_std,
                    &mut self.rng_action,
                    &mut sample,
                    &mut counts,
                )?;
                self.policy.head.execute(&sample, &mut actions[i * ad..(i + 1) * ad], &mut counts);
                self.rollout.samples.extend_from_slice(&sample);
                self.rollout.logp.push(logp);
            }
            self.rollout.actor_out.extend_from_slice(&out);
            self.rollout.values.extend_from_slice(&values);
            self.vec_env.step(&actions, &mut vstep);
            let raw = self.vec_env.obs().to_vec();
            let mut bootstrap: Vec<(usize, Vec<f64>)> = Vec::new();
            for i in 0..n_envs {
                let done = vstep.done(i);
                if done {
                    // The terminal observation is what the wrapped environment returned from `step`.
                    let t_raw = &vstep.terminal_obs[i * od..(i + 1) * od];
                    match self.policy.obs_normalizer.as_mut() {
                        Some(n) => n.update_apply(t_raw, &mut term_obs),
                        None => term_obs.copy_from_slice(t_raw),
                    }
                    if cfg.truncation == Truncation::Sb3 && vstep.truncated[i] && !vstep.terminated[i] {
                        bootstrap.push((i, term_obs.clone()));
                    }
                }
                self.observe(&raw[i * od..(i + 1) * od], i);
                let mut rew = vstep.reward[i];
                if let Some(rn) = self.reward_norm.as_mut() {
                    rew = rn.step(i, rew, vstep.terminated[i]);
                }
                self.rollout.rewards.push(rew);
                self.rollout.dones.push(done);
            }
            if !bootstrap.is_empty() {
                let k = bootstrap.len();
                let obs: Vec<f64> = bootstrap.iter().flat_map(|(_, o)| o.iter().copied()).collect();
                let mut o2 = Vec::new();
                let mut v2 = Vec::new();
                self.policy.forward_normalized(&obs, k, &mut self.ws, &mut o2, Some(&mut v2));
                let base = self.rollout.rewards.len() - n_envs;
                for (j, (i, _)) in bootstrap.iter().enumerate() {
                    self.rollout.rewards[base + i] += cfg.gamma * v2[j];
                }
            }
            for f in &vstep.finished {
                ep_count += 1;
                ep_ret += f.episode_return;
                ep_len += f.length as f64;
            }
        }
        self.global_step += batch as u64;
        self.policy.forward_normalized(&self.current_obs, n_envs, &mut self.ws, &mut out, Some(&mut values));
        let r = &mut self.rollout;
        r.advantages.resize(batch, 0.0);
        r.returns.resize(batch, 0.0);
        gae(
            &r.rewards,
            &r.values,
            &r.dones,
            &values,
            n_envs,
            cfg.gamma,
            cfg.gae_lambda,
            &mut r.advantages,
            &mut r.returns,
        );

        // ---- rollout geometry ----
        let mut m = IterationMetrics {
            iteration: self.iteration + 1,
            global_step: self.global_step,
            learning_rate: lr,
            ..Default::default()
        };
        m.episodes = ep_count;
        m.episode_return = if ep_count > 0 { ep_ret / ep_count as f64 } else { f64::NAN };
        m.episode_length = if ep_count > 0 { ep_len / ep_count as f64 } else { f64::NAN };
        m.mean_log_std = mean_log_dispersion(&self.policy.head, &self.policy.log_std, &r.actor_out, batch);
        m.latent_clip_components = counts.latent_components as f64 / (batch * ad) as f64;
        m.latent_clip_steps = counts.latent_steps as f64 / batch as f64;
        m.beta_edge_clamps = counts.beta_edge_clamps;
        if self.policy.head.is_gaussian() {
            m.mean_abs_mu = r.actor_out.iter().map(|x| x.abs()).sum::<f64>() / (batch * ad) as f64;
            let cells = PolicyBatch::new(&r.actor_out, &self.policy.log_std, batch, ad).ok().and_then(|b| {
                match self.policy.head.kind {
                    HeadKind::Clip => {
                        let (lo, hi) = (self.spec.action_low[0], self.spec.action_high[0]);
                        let uniform = self.spec.action_low.iter().all(|&l| l == lo)
                            && self.spec.action_high.iter().all(|&h| h == hi);
                        if uniform {
                            FourCells::clip(&b, ActionBox { lo, hi }, AbsoluteMargin::new(0.05).ok()?).ok()
                        } else {
                            None
                        }
                    }
                    _ => Some(FourCells::tanh(&b, RangeMargin::paper_default())),
                }
            });
            let (p11, p10, p01) = cells.map(|c| (c.p11, c.p10, c.p01)).unwrap_or((f64::NAN, f64::NAN, f64::NAN));
            (m.p11, m.p10, m.p01) = (p11, p10, p01);
        } else {
            (m.mean_abs_mu, m.p11, m.p10, m.p01) = (f64::NAN, f64::NAN, f64::NAN, f64::NAN);
        }
        let var = |xs: &mut dyn Iterator<Item = f64>| {
            let v: Vec<f64> = xs.collect();
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64
        };
        let var_y = var(&mut r.returns.iter().copied());
        m.explained_variance = if var_y == 0.0 {
            f64::NAN
        } else {
            1.0 - var(&mut r.returns.iter().zip(&r.values).map(|(a, b)| a - b)) / var_y
        };

        // ---- update ----
        let (stats, grad_norm, n_mb) = self.update(lr)?;
        let inv = 1.0 / n_mb as f64;
        m.entropy = stats.entropy * inv;
        m.approx_kl = stats.approx_kl * inv;
        m.old_approx_kl = stats.old_approx_kl * inv;
        m.clip_frac = stats.clip_frac * inv;
        m.pg_loss = stats.pg_loss * inv;
        m.value_loss = stats.v_loss * inv;
        m.entropy_loss = stats.entropy_loss * inv;
        m.penalty_loss = stats.penalty_loss * inv;
        m.grad_norm = grad_norm * inv;
        self.iteration += 1;
        m.sps = batch as f64 / start.elapsed().as_secs_f64();
        Ok(m)
    }

    /// GAE returns of the last rollout (`t * num_envs + i` order).
    pub fn last_returns(&self) -> &[f64] {
        &self.rollout.returns
    }

    /// Runs the update phase again on the last rollout (benchmarks only: it advances the optimiser and
    /// the update RNG like a real update would).
    pub fn update_only(&mut self, lr: f64) -> anyhow::Result<LossStats> {
        Ok(self.update(lr)?.0)
    }

    /// `update_epochs` passes of shuffled minibatches over the rollout. Returns summed statistics,
    /// the summed gradient norm and the number of minibatches.
    fn update(&mut self, lr: f64) -> anyhow::Result<(LossStats, f64, usize)> {
        let cfg = &self.cfg;
        let (od, ad) = (self.spec.obs_dim, self.spec.action_dim);
        let batch = cfg.batch_size();
        let n = cfg.minibatch_size;
        let settings = cfg.loss_settings();
        let half = cfg.executed_samples / 2;
        let executed = cfg.condition == Condition::Executed && self.policy.head.kind != HeadKind::Beta;
        let mut idx: Vec<usize> = (0..batch).collect();
        let mut sum = LossStats::default();
        let mut grad_norm_sum = 0.0;
        let mut n_mb = 0;
        let mut mb_obs: Vec<T> = Vec::with_capacity(n * od);
        let (mut s, mut lp, mut adv, mut ret, mut val) = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut eps = Vec::new();
        let mut actor_tape = MlpTape::<T>::default();
        let mut critic_tape = MlpTape::<T>::default();
        let mut grads = LossGrads::default();
        let mut d_out_t: Vec<T> = Vec::new();
        let mut d_val_t: Vec<T> = Vec::new();
        let (mut actor_out, mut values) = (Vec::new(), Vec::new());
        for _ in 0..cfg.update_epochs {
            idx.shuffle(&mut self.rng_update);
            for chunk in idx.chunks(n) {
                mb_obs.clear();
                s.clear();
                lp.clear();
                adv.clear();
                ret.clear();
                val.clear();
                let r = &self.rollout;
                for &k in chunk {
                    mb_obs.extend_from_slice(&r.obs[k * od..(k + 1) * od]);
                    s.extend_from_slice(&r.samples[k * ad..(k + 1) * ad]);
                    lp.push(r.logp[k]);
                    adv.push(r.advantages[k]);
                    ret.push(r.returns[k]);
                    val.push(r.values[k]);
                }
                eps.clear();
                if executed {
                    for _ in 0..chunk.len() * half * ad {
                        eps.push(StandardNormal.sample(&mut self.rng_update));
                    }
                }
                let (actor, critic) = (&self.policy.actor, &self.policy.critic);
                let nn = chunk.len();
                join(
                    self.helper.as_ref(),
                    || actor.forward(&mb_obs, nn, &mut actor_tape),
                    || critic.forward(&mb_obs, nn, &mut critic_tape),
                );
                actor_out.clear();
                actor_out.extend(actor_tape.output().iter().map(|x| x.to_f64()));
                values.clear();
                values.extend(critic_tape.output().iter().map(|x| x.to_f64()));
                let mb = Minibatch {
                    n: nn,
                    actor_out: &actor_out,
                    log_std: &self.policy.log_std,
                    values: &values,
                    samples: &s,
                    old_logp: &lp,
                    advantages: &adv,
                    returns: &ret,
                    old_values: &val,
                    entropy_eps: &eps,
                };
                let st = minibatch_loss(&self.policy.head, &settings, &mb, &mut grads, None)?;
                if !st.total.is_finite() {
                    bail!(
                        "non-finite loss {} at iteration {} (policy loss {}, value loss {})",
                        st.total,
                        self.iteration + 1,
                        st.pg_loss,
                        st.v_loss
                    );
                }
                add_stats(&mut sum, &st);
                d_out_t.clear();
                d_out_t.extend(grads.d_actor_out.iter().map(|&x| T::from_f64(x)));
                d_val_t.clear();
                d_val_t.extend(grads.d_values.iter().map(|&x| T::from_f64(x)));
                // Each thread also takes the squared norm of its own gradient while it is in cache.
                let (ga, gc) = (&mut self.grad_actor, &mut self.grad_critic);
                let (mut sq_actor, mut sq_critic) = (0.0, 0.0);
                join(
                    self.helper.as_ref(),
                    || {
                        actor.backward(&mb_obs, &mut actor_tape, &d_out_t, ga);
                        sq_actor = sum_sq(ga);
                    },
                    || {
                        critic.backward(&mb_obs, &mut critic_tape, &d_val_t, gc);
                        sq_critic = sum_sq(gc);
                    },
                );
                // Global gradient-norm clipping over every parameter (torch clip_grad_norm_).
                let log_std_grad: &[f64] = if self.policy.head.has_log_std() { &grads.d_log_std } else { &[] };
                let norm = (sq_actor + sq_critic + log_std_grad.iter().map(|x| x * x).sum::<f64>()).sqrt();
                grad_norm_sum += norm;
                let coef = (cfg.max_grad_norm / (norm + 1e-6)).min(1.0);
                let step = self.adam.begin_step(lr);
                let hyper = (self.adam.beta1, self.adam.beta2, self.adam.eps);
                // Adam is elementwise, so it is split at the middle of the parameter vector (actor,
                // critic, log_std) without changing any result: the caller takes the first half of
                // the actor, the helper the rest.
                let na = self.grad_actor.len();
                let nc = self.grad_critic.len();
                let split = ((na + nc + log_std_grad.len()) / 2).min(na);
                let (m_actor, m_rest) = self.adam.m.split_at_mut(na);
                let (v_actor, v_rest) = self.adam.v.split_at_mut(na);
                let (m_critic, m_log_std) = m_rest.split_at_mut(nc);
                let (v_critic, v_log_std) = v_rest.split_at_mut(nc);
                let (p_first, p_second) = self.policy.actor.params.split_at_mut(split);
                let (g_first, g_second) = self.grad_actor.split_at(split);
                let (m_first, m_second) = m_actor.split_at_mut(split);
                let (v_first, v_second) = v_actor.split_at_mut(split);
                let (p_critic, g_critic, p_log_std) =
                    (&mut self.policy.critic.params, &self.grad_critic, &mut self.policy.log_std);
                join(
                    self.helper.as_ref(),
                    || adam_apply(p_first, g_first, m_first, v_first, coef, step, hyper),
                    || {
                        adam_apply(p_second, g_second, m_second, v_second, coef, step, hyper);
                        adam_apply(p_critic, g_critic, m_critic, v_critic, coef, step, hyper);
                        adam_apply(p_log_std, log_std_grad, m_log_std, v_log_std, coef, step, hyper);
                    },
                );
                n_mb += 1;
            }
        }
        Ok((sum, grad_norm_sum, n_mb))
    }

    /// Serialises the complete training state (see [`crate::checkpoint`]).
    pub fn state_bytes(&self, kind: CheckpointKind, metrics_rows: u64) -> anyhow::Result<Vec<u8>> {
        let snap = self.vec_env.snapshot();
        let meta = CheckpointMeta {
            format: FORMAT.to_string(),
            kind,
            step: self.global_step,
            iteration: self.iteration,
            precision: self.cfg.precision,
            actor_sizes: self.policy.actor.sizes().to_vec(),
            critic_sizes: self.policy.critic.sizes().to_vec(),
            head: self.policy.head.clone(),
            code_revision: CODE_REVISION.to_string(),
            obs_rms_count: self.policy.obs_normalizer.as_ref().map(|n| n.rms.count),
            reward_normalizer: self.reward_norm.clone(),
            adam: AdamMeta { t: self.adam.t, beta1: self.adam.beta1, beta2: self.adam.beta2, eps: self.adam.eps },
            rng_action: RngState::of(&self.rng_action),
            rng_update: RngState::of(&self.rng_update),
            env: EnvMeta {
                base_seed: snap.base_seed,
                episode: snap.episode.clone(),
                episode_return: snap.episode_return.clone(),
                episode_length: snap.episode_length.clone(),
            },
            metrics_rows,
            config: self.cfg.clone(),
        };
        let mut ts = TensorSet::new();
        ts.push("actor", &self.policy.actor.params);
        ts.push("critic", &self.policy.critic.params);
        ts.push("log_std", &self.policy.log_std);
        if let Some(n) = &self.policy.obs_normalizer {
            ts.push("obs_rms.mean", &n.rms.mean);
            ts.push("obs_rms.var", &n.rms.var);
        }
        ts.push("adam.m", &self.adam.m);
        ts.push("adam.v", &self.adam.v);
        ts.push("env.obs", &self.current_obs);
        for (i, a) in snap.actions.iter().enumerate() {
            ts.push(&format!("env.actions.{i}"), a);
        }
        ts.to_bytes(&meta)
    }

    /// Rebuilds a trainer from a saved state; the environments are rebuilt by replay.
    pub fn restore(file: &CheckpointFile, factory: &dyn EnvFactory) -> anyhow::Result<Self> {
        let meta = &file.meta;
        let cfg = meta.config.clone();
        let mut vec_env = VecEnv::new(factory, &cfg.task, cfg.num_envs, meta.env.base_seed, cfg.env_threads)?;
        let spec = vec_env.spec().clone();
        let policy = file.policy::<T>()?;
        let mut adam = Adam::new(policy.num_params(), meta.adam.eps);
        adam.t = meta.adam.t;
        adam.m = file.tensor("adam.m")?;
        adam.v = file.tensor("adam.v")?;
        if adam.m.len() != policy.num_params() || adam.v.len() != policy.num_params() {
            bail!("optimiser state has {} moments for {} parameters", adam.m.len(), policy.num_params());
        }
        let actions = (0..cfg.num_envs)
            .map(|i| file.tensor::<f64>(&format!("env.actions.{i}")))
            .collect::<anyhow::Result<Vec<_>>>()?;
        vec_env.restore(&VecEnvState {
            base_seed: meta.env.base_seed,
            episode: meta.env.episode.clone(),
            actions,
            episode_return: meta.env.episode_return.clone(),
            episode_length: meta.env.episode_length.clone(),
        })?;
        let mut t = Self::assemble(cfg, spec, policy, adam, vec_env, meta.reward_normalizer.clone())?;
        t.rng_action = meta.rng_action.restore()?;
        t.rng_update = meta.rng_update.restore()?;
        t.current_obs = file.tensor("env.obs")?;
        t.iteration = meta.iteration;
        t.global_step = meta.step;
        Ok(t)
    }
}

/// The Adam update of [`Adam::delta`] over slices (same arithmetic). On x86-64 with AVX2 the same
/// code is compiled for 4-wide vectors; no FMA is enabled, so the results are bit-identical.
#[inline]
fn adam_apply<T: Real>(
    params: &mut [T],
    grads: &[T],
    m: &mut [f64],
    v: &mut [f64],
    coef: f64,
    step: (f64, f64),
    hyper: (f64, f64, f64),
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked above).
            unsafe { adam_apply_avx2(params, grads, m, v, coef, step, hyper) };
            return;
        }
    }
    adam_apply_portable(params, grads, m, v, coef, step, hyper)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn adam_apply_avx2<T: Real>(
    params: &mut [T],
    grads: &[T],
    m: &mut [f64],
    v: &mut [f64],
    coef: f64,
    step: (f64, f64),
    hyper: (f64, f64, f64),
) {
    adam_apply_portable(params, grads, m, v, coef, step, hyper)
}

/// Adam in the parameter precision `T`, as torch keeps `exp_avg`/`exp_avg_sq` in the parameter dtype
/// (moments are stored as f64 but hold `T` values). For f64 this is exactly [`Adam::delta`].
#[inline(always)]
fn adam_apply_portable<T: Real>(
    params: &mut [T],
    grads: &[T],
    m: &mut [f64],
    v: &mut [f64],
    coef: f64,
    step: (f64, f64),
    (b1, b2, eps): (f64, f64, f64),
) {
    // 1 - beta is formed in f64, as torch takes it from a Python float.
    let (one_b1, one_b2) = (T::from_f64(1.0 - b1), T::from_f64(1.0 - b2));
    let (b1, b2, eps, coef) = (T::from_f64(b1), T::from_f64(b2), T::from_f64(eps), T::from_f64(coef));
    let (step_size, bc2_sqrt) = (T::from_f64(step.0), T::from_f64(step.1));
    for (((p, g), m), v) in params.iter_mut().zip(grads).zip(m.iter_mut()).zip(v.iter_mut()) {
        let g = g.mul(coef);
        let mm = b1.mul(T::from_f64(*m)).add(one_b1.mul(g));
        let vv = b2.mul(T::from_f64(*v)).add(one_b2.mul(g.mul(g)));
        *m = mm.to_f64();
        *v = vv.to_f64();
        *p = p.sub(step_size.mul(mm).div(vv.sqrt().div(bc2_sqrt).add(eps)));
    }
}

/// Sum of squares with four interleaved accumulators (a fixed order, so deterministic).
fn sum_sq<T: Real>(g: &[T]) -> f64 {
    let mut acc = [0.0f64; 4];
    let chunks = g.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for j in 0..4 {
            let x = c[j].to_f64();
            acc[j] += x * x;
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for x in rest {
        s += x.to_f64() * x.to_f64();
    }
    s
}

fn add_stats(a: &mut LossStats, b: &LossStats) {
    a.pg_loss += b.pg_loss;
    a.v_loss += b.v_loss;
    a.entropy += b.entropy;
    a.entropy_loss += b.entropy_loss;
    a.penalty_loss += b.penalty_loss;
    a.total += b.total;
    a.approx_kl += b.approx_kl;
    a.old_approx_kl += b.old_approx_kl;
    a.clip_frac += b.clip_frac;
}

/// Runs `a` and `b`, on two threads when there is a helper (results do not depend on which).
fn join<A: FnOnce(), B: FnOnce() + Send>(helper: Option<&PairWorker>, a: A, b: B) {
    match helper {
        Some(h) => h.join(a, b),
        None => {
            a();
            b();
        }
    }
}

/// What [`train`] did.
#[derive(Clone, Debug)]
pub struct RunSummary {
    pub run_dir: PathBuf,
    pub iterations: u64,
    pub global_step: u64,
    pub final_checkpoint: PathBuf,
    pub last: Option<IterationMetrics>,
}

pub const CONFIG_FILE: &str = "config.toml";
pub const METRICS_FILE: &str = "metrics.csv";
pub const RESUME_FILE: &str = "resume.safetensors";
pub const TB_DIR: &str = "tensorboard";

/// Prepares a fresh run directory: it must not exist or be empty. Writes `config.toml`.
pub fn create_run_dir(dir: &Path, cfg: &TrainConfig) -> anyhow::Result<()> {
    if dir.exists() {
        if !dir.is_dir() {
            bail!("output path {} exists and is not a directory", dir.display());
        }
        if std::fs::read_dir(dir)?.next().is_some() {
            bail!(
                "output directory {} is not empty; pass --resume {} to continue that run, or choose a new --out",
                dir.display(),
                dir.display()
            );
        }
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create output directory {}", dir.display()))?;
    // config.toml first: once it exists the directory is a resumable run.
    write_atomic(&dir.join(CONFIG_FILE), cfg.to_toml()?.as_bytes())
        .with_context(|| format!("output directory {} is not writable", dir.display()))?;
    std::fs::create_dir_all(dir.join("checkpoints"))?;
    Ok(())
}

/// Reads the resolved configuration of an existing run directory.
pub fn read_run_config(dir: &Path) -> anyhow::Result<TrainConfig> {
    let p = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&p)
        .with_context(|| format!("{} is not a bppo run directory (no readable {CONFIG_FILE})", dir.display()))?;
    let cfg = TrainConfig::from_toml(&text).with_context(|| format!("parsing {}", p.display()))?;
    cfg.validate()?;
    Ok(cfg)
}

/// Trains (or, with `resume`, continues) the run in `dir`; `cfg` must be the run's resolved config.
/// `observer` sees every iteration's metrics.
pub fn train(
    cfg: &TrainConfig,
    factory: &dyn EnvFactory,
    dir: &Path,
    resume: bool,
    observer: &mut dyn FnMut(&IterationMetrics),
) -> anyhow::Result<RunSummary> {
    match cfg.precision {
        Precision::F32 => train_typed::<f32>(cfg, factory, dir, resume, observer),
        Precision::F64 => train_typed::<f64>(cfg, factory, dir, resume, observer),
    }
}

fn truncate_lines(path: &Path, keep_lines: usize) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let kept: String = text.lines().take(keep_lines).map(|l| format!("{l}\n")).collect();
    write_atomic(path, kept.as_bytes())
}

fn train_typed<T: Real>(
    cfg: &TrainConfig,
    factory: &dyn EnvFactory,
    dir: &Path,
    resume: bool,
    observer: &mut dyn FnMut(&IterationMetrics),
) -> anyhow::Result<RunSummary> {
    let metrics_path = dir.join(METRICS_FILE);
    let resume_path = dir.join(RESUME_FILE);
    std::fs::create_dir_all(dir.join("checkpoints"))?;
    let (mut trainer, mut metrics_rows, tb_bytes) = if resume && resume_path.exists() {
        let file = CheckpointFile::read(&resume_path)?;
        if file.meta.config != *cfg {
            bail!(
                "{} was written with a different configuration than {}",
                resume_path.display(),
                dir.join(CONFIG_FILE).display()
            );
        }
        let t = Trainer::<T>::restore(&file, factory)?;
        let rows = file.meta.metrics_rows;
        truncate_lines(&metrics_path, rows as usize + 1)?;
        (t, rows, tb_offset(&file))
    } else {
        let t = Trainer::<T>::new(cfg.clone(), factory)?;
        write_atomic(&metrics_path, format!("{}\n", IterationMetrics::header()).as_bytes())?;
        (t, 0, 0)
    };
    let mut tb = if cfg.tensorboard { Some(EventWriter::open(&dir.join(TB_DIR), tb_bytes)?) } else { None };
    let mut metrics_file = std::fs::OpenOptions::new().append(true).open(&metrics_path)?;
    let mut last = None;
    let total = trainer.num_iterations();
    let batch = cfg.batch_size() as u64;
    let mut final_path = dir.join("checkpoints").join(format!("{}.safetensors", checkpoint_stem(total * batch)));
    while !trainer.is_done() {
        let prev = trainer.global_step;
        let m = trainer.run_iteration()?;
        writeln!(metrics_file, "{}", m.csv_row())?;
        metrics_file.sync_data()?;
        metrics_rows += 1;
        if let Some(tb) = tb.as_mut() {
            tb.write_scalars(m.global_step as i64, &m.scalars())?;
        }
        let now = trainer.global_step;
        let mut kind = None;
        if trainer.is_done() {
            kind = Some(CheckpointKind::Final);
        } else if cfg.checkpoint_steps.iter().any(|&s| prev < s && s <= now) {
            kind = Some(CheckpointKind::Scheduled);
        } else if cfg.checkpoint_every > 0 && now / cfg.checkpoint_every > prev / cfg.checkpoint_every {
            kind = Some(CheckpointKind::Periodic);
        }
        if let Some(kind) = kind {
            let mut bytes = trainer.state_bytes(kind, metrics_rows)?;
            if let Some(tb) = tb.as_ref() {
                bytes = with_tb_offset(bytes, tb.bytes_written())?;
            }
            let stem = checkpoint_stem(now);
            let path = dir.join("checkpoints").join(format!("{stem}.safetensors"));
            write_atomic(&path, &bytes)?;
            let meta_json = serde_json::to_string_pretty(&CheckpointFile::read(&path)?.meta)?;
            let json_path = dir.join("checkpoints").join(format!("{stem}.json"));
            write_atomic(&json_path, meta_json.as_bytes())?;
            record_sha256(dir, &format!("checkpoints/{stem}.safetensors"), &bytes)?;
            record_sha256(dir, &format!("checkpoints/{stem}.json"), meta_json.as_bytes())?;
            if kind == CheckpointKind::Final {
                final_path = path;
            }
        }
        if trainer.iteration % cfg.resume_every as u64 == 0 || trainer.is_done() {
            let mut bytes = trainer.state_bytes(CheckpointKind::Resume, metrics_rows)?;
            if let Some(tb) = tb.as_ref() {
                bytes = with_tb_offset(bytes, tb.bytes_written())?;
            }
            write_atomic(&resume_path, &bytes)?;
        }
        observer(&m);
        last = Some(m);
    }
    Ok(RunSummary {
        run_dir: dir.to_path_buf(),
        iterations: trainer.iteration,
        global_step: trainer.global_step,
        final_checkpoint: final_path,
        last,
    })
}

/// The TensorBoard file length is stored in the safetensors metadata under `"bppo_tb_bytes"`, so that
/// a resumed run can cut the event file back to the state it saved.
fn with_tb_offset(bytes: Vec<u8>, offset: u64) -> anyhow::Result<Vec<u8>> {
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| anyhow::anyhow!("{e}"))?;
    let (_, md) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut info = md.metadata().clone().unwrap_or_default();
    info.insert("bppo_tb_bytes".into(), offset.to_string());
    let tensors: Vec<(String, safetensors::tensor::TensorView<'_>)> = st.tensors();
    crate::checkpoint::canonical_header(safetensors::serialize(tensors, Some(info))?)
}

fn tb_offset(file: &CheckpointFile) -> u64 {
    file.raw_metadata("bppo_tb_bytes").and_then(|s| s.parse().ok()).unwrap_or(0)
}
