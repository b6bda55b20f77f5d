//! The PPO iteration, readable top to bottom as in CleanRL's `ppo_continuous_action.py`:
//! [`Trainer::run_iteration`] collects a rollout (`Trainer::collect_rollout`), computes GAE,
//! measures the rollout's geometry, and runs `update_epochs` epochs of shuffled minibatch updates
//! (`Trainer::update`: one [`minibatch_step`] per minibatch: forward, loss, backward, global
//! gradient-norm clip, Adam).
//! The run directory around it (metrics, checkpoints, resume) is [`crate::run_dir`].
//!
//! Random streams (all `ChaCha8Rng`, derivation in `docs/seeds.md`): `init` (network weights),
//! `action` (rollout sampling), `update` (minibatch permutations and the entropy estimator's
//! normals), and the environment base seed `envs` from which [`envs::vec_env::episode_seed`]
//! derives every episode's reset seed. Nothing depends on thread counts or the clock (except the
//! logged `sps`).

use std::time::Instant;

use crate::error::{PpoError, Result};
use envs::vec_env::{VecEnvState, VecStep, splitmix64};
use envs::{EnvFactory, EnvSpec, VecEnv};
use geometry::cells::PolicyBatch;
use geometry::margin::RangeMargin;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::{
    AdamMeta, CODE_REVISION, CheckpointFile, CheckpointKind, CheckpointMeta, EnvMeta, FORMAT, RngState, TensorSet,
};
use crate::config::{TrainConfig, Truncation};
use crate::draws::{AHEAD_BYTES, DrawShape, UpdateDraws};
use crate::head::ClipCounts;
use crate::loss::{LossSettings, LossStats, RolloutRows};
use crate::metrics::IterationMetrics;
use crate::normalize::RewardNormalizer;
use crate::policy::{Policy, PolicyWorkspace, mean_log_dispersion};
use crate::rollout::RolloutBuffer;
use crate::step::{MinibatchInput, NonFiniteLoss, StepWorkspace, minibatch_step};
use nn::adam::Adam;
use nn::mlp::FEW_ROWS;
use nn::real::Real;
use nn::threads::UpdateThreads;

/// Seed of a named random stream of a run: `splitmix64(splitmix64(seed) ^ fnv1a64(tag))`.
pub fn stream_seed(seed: u64, tag: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in tag.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    splitmix64(splitmix64(seed) ^ h)
}

/// What a rollout saw besides the buffer.
#[derive(Clone, Copy, Debug, Default)]
struct RolloutStats {
    episodes: u64,
    return_sum: f64,
    length_sum: f64,
    counts: ClipCounts,
}

/// The whole mutable state of a training run.
pub struct Trainer<T: Real> {
    pub cfg: TrainConfig,
    pub spec: EnvSpec,
    pub policy: Policy<T>,
    pub adam: Adam<T>,
    /// The loss's settings, with the condition resolved for the head.
    settings: LossSettings,
    vec_env: VecEnv,
    reward_norm: Option<RewardNormalizer>,
    rng_action: ChaCha8Rng,
    rng_update: ChaCha8Rng,
    /// Current (normalised) observations, `num_envs x obs_dim`.
    current_obs: Vec<f64>,
    pub iteration: u64,
    pub global_step: u64,
    rollout: RolloutBuffer<T>,
    threads: UpdateThreads,
    step_ws: StepWorkspace<T>,
    ws: PolicyWorkspace<T>,
    /// gSDE's exploration matrix of each environment (redrawn at every rollout's start).
    gsde_noise: Vec<Vec<f64>>,
    /// The update phase's permutations and normals (see [`crate::draws`]).
    draws: UpdateDraws,
}

impl<T: Real> Trainer<T> {
    /// A fresh run: builds the environments, initialises the policy and resets every environment.
    pub fn new(cfg: TrainConfig, factory: &dyn EnvFactory) -> Result<Self> {
        cfg.validate()?;
        let vec_env = VecEnv::new(factory, &cfg.task, cfg.num_envs, stream_seed(cfg.seed, "envs"), cfg.env_threads())?;
        let spec = vec_env.spec().clone();
        let mut rng_init = ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "init"));
        let policy = Policy::<T>::new(&cfg, &spec, &mut rng_init)?;
        let adam = policy.new_adam(cfg.adam_eps);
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
        adam: Adam<T>,
        vec_env: VecEnv,
        reward_norm: Option<RewardNormalizer>,
    ) -> Result<Self> {
        let threads = UpdateThreads::new(cfg.update_threads()).map_err(|e| PpoError::Thread(e.to_string()))?;
        Ok(Self {
            settings: cfg.loss_settings()?,
            rng_action: ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "action")),
            rng_update: ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "update")),
            current_obs: vec![0.0; cfg.num_envs * spec.obs_dim],
            rollout: RolloutBuffer::new(cfg.num_envs),
            cfg,
            spec,
            policy,
            adam,
            vec_env,
            reward_norm,
            iteration: 0,
            global_step: 0,
            threads,
            step_ws: StepWorkspace::default(),
            ws: PolicyWorkspace::default(),
            gsde_noise: Vec::new(),
            draws: UpdateDraws::default(),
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

    /// One PPO iteration: a rollout of `num_steps` per environment, GAE, the rollout's geometry,
    /// and `update_epochs` epochs of minibatch updates.
    pub fn run_iteration(&mut self) -> Result<IterationMetrics> {
        let start = Instant::now();
        let batch = self.cfg.batch_size();
        // CleanRL's annealing: lr * (1 - (iteration - 1) / num_iterations), once per rollout.
        let lr = if self.cfg.anneal_lr {
            (1.0 - self.iteration as f64 / self.cfg.num_iterations() as f64) * self.cfg.learning_rate
        } else {
            self.cfg.learning_rate
        };

        let rollout = match self.epochs_to_draw_ahead() {
            0 => self.collect_rollout()?,
            epochs => self.collect_rollout_drawing_ahead(epochs)?,
        };
        self.global_step += batch as u64;
        let mut last_values = Vec::new();
        let mut out = Vec::new();
        self.policy.forward_normalized(
            &self.current_obs,
            self.cfg.num_envs,
            &mut self.ws,
            &mut out,
            Some(&mut last_values),
        );
        self.rollout.compute_advantages(&last_values, self.cfg.gamma, self.cfg.gae_lambda);

        let mut m = self.rollout_metrics(lr, &rollout);
        let update_start = Instant::now();
        m.phases.rollout = (update_start - start).as_secs_f64();
        let (stats, grad_norm, n_mb) = self.update(lr)?;
        m.phases.update = update_start.elapsed().as_secs_f64();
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

    fn draw_shape(&self) -> DrawShape {
        DrawShape {
            batch: self.cfg.batch_size(),
            noise_per_state: self.settings.objective.entropy_noise_per_state(self.spec.action_dim),
        }
    }

    /// How many epochs of the next update's random draws to make while the rollout runs: none
    /// with one update thread (no core to spare) or nothing worth drawing (no entropy estimator:
    /// a permutation is microseconds), else as many as fit in [`AHEAD_BYTES`].
    fn epochs_to_draw_ahead(&self) -> usize {
        let shape = self.draw_shape();
        if !self.threads.is_parallel() || shape.noise_per_state == 0 {
            return 0;
        }
        shape.epochs_within(self.cfg.update_epochs, AHEAD_BYTES)
    }

    /// [`Trainer::collect_rollout`] while a second thread draws the first `epochs` epochs of the
    /// next update's permutations and normals, which would otherwise be drawn one minibatch at a
    /// time on the update's critical path (about a seventh of a Dog-size update on two threads). A
    /// single environment's rollout leaves that core idle. Should the thread not start, the update
    /// draws them itself.
    fn collect_rollout_drawing_ahead(&mut self, epochs: usize) -> Result<RolloutStats> {
        let shape = self.draw_shape();
        let mut rng = self.rng_update.clone();
        let mut draws = std::mem::take(&mut self.draws);
        let (rollout, drawn) = std::thread::scope(|s| {
            let drawer = std::thread::Builder::new().name("bppo-draws".into()).spawn_scoped(s, move || {
                draws.draw_ahead(&mut rng, shape, epochs);
                (rng, draws)
            });
            let rollout = self.collect_rollout();
            (rollout, drawer.map(|h| h.join()))
        });
        match drawn {
            Ok(Ok((rng, draws))) => (self.rng_update, self.draws) = (rng, draws),
            Ok(Err(panic)) => std::panic::resume_unwind(panic),
            // The thread did not start: nothing was drawn and the stream is as it was.
            Err(_) => {}
        }
        rollout
    }

    /// Draws the next update's random numbers now, as [`Trainer::run_iteration`] does while the
    /// rollout runs (benchmarks: the update phase as it runs in training). Returns the epochs drawn.
    pub fn draw_update_ahead(&mut self) -> usize {
        let epochs = self.epochs_to_draw_ahead();
        let shape = self.draw_shape();
        self.draws.draw_ahead(&mut self.rng_update, shape, epochs);
        epochs
    }

    /// Steps every environment `num_steps` times with actions sampled from the policy, filling the
    /// rollout buffer (rewards normalised and, under SB3's convention, timeouts bootstrapped).
    fn collect_rollout(&mut self) -> Result<RolloutStats> {
        let (n_envs, steps) = (self.cfg.num_envs, self.cfg.num_steps);
        let (od, ad) = (self.spec.obs_dim, self.spec.action_dim);
        let w = self.policy.head.actor_outputs();
        self.rollout.clear();
        let mut stats = RolloutStats::default();
        let mut vstep = VecStep::default();
        let (mut out, mut values) = (Vec::new(), Vec::new());
        let mut sample = vec![0.0; ad];
        let mut actions = vec![0.0; n_envs * ad];
        let mut term_obs = vec![0.0; od];
        let gsde = self.policy.head.gsde;
        let mut phi = Vec::new();
        // The parameters stay fixed through the rollout: one packed snapshot serves every step.
        let nets = (n_envs < FEW_ROWS).then(|| self.policy.rollout_nets());
        for t in 0..steps {
            self.policy.forward_normalized_with(
                nets.as_ref(),
                &self.threads,
                &self.current_obs,
                n_envs,
                &mut self.ws,
                &mut out,
                Some(&mut values),
            );
            self.rollout.push_obs(&self.current_obs);
            // gSDE: one exploration matrix per environment, drawn in environment order from the
            // action-noise stream at the rollout's start and every `sample_freq` steps.
            if let Some(g) = &gsde
                && g.redraw_at(t)
            {
                self.gsde_noise.resize_with(n_envs, Vec::new);
                for e in &mut self.gsde_noise {
                    g.draw_matrix(&self.policy.log_std, &mut self.rng_action, e);
                }
            }
            for i in 0..n_envs {
                let row = &out[i * w..(i + 1) * w];
                let logp = match &gsde {
                    None => self.policy.head.sample(
                        row,
                        &self.policy.log_std,
                        &mut self.rng_action,
                        &mut sample,
                        &mut stats.counts,
                    )?,
                    Some(g) => {
                        self.policy.features(&self.ws.actor_tape, i, &mut phi);
                        g.sample(&phi, &self.gsde_noise[i], &row[..ad], &row[ad..], &mut sample)
                    }
                };
                self.policy.head.execute(&sample, &mut actions[i * ad..(i + 1) * ad], &mut stats.counts);
                self.rollout.push_sample(&sample, logp);
            }
            self.rollout.push_policy(&out, &values);
            self.vec_env.step(&actions, &mut vstep)?;
            let raw = self.vec_env.obs().to_vec();
            let mut timeouts: Vec<(usize, Vec<f64>)> = Vec::new();
            for i in 0..n_envs {
                let done = vstep.done(i);
                if done {
                    // The terminal observation is what the wrapped environment returned from `step`.
                    let t_raw = &vstep.terminal_obs[i * od..(i + 1) * od];
                    match self.policy.obs_normalizer.as_mut() {
                        Some(n) => n.update_apply(t_raw, &mut term_obs),
                        None => term_obs.copy_from_slice(t_raw),
                    }
                    if self.cfg.truncation == Truncation::Sb3 && vstep.truncated[i] && !vstep.terminated[i] {
                        timeouts.push((i, term_obs.clone()));
                    }
                }
                self.observe(&raw[i * od..(i + 1) * od], i);
                let mut rew = vstep.reward[i];
                if let Some(rn) = self.reward_norm.as_mut() {
                    rew = rn.step(i, rew, vstep.terminated[i]);
                }
                self.rollout.push_outcome(rew, done);
            }
            if !timeouts.is_empty() {
                let obs: Vec<f64> = timeouts.iter().flat_map(|(_, o)| o.iter().copied()).collect();
                let (mut o2, mut v2) = (Vec::new(), Vec::new());
                self.policy.forward_normalized_with(
                    nets.as_ref(),
                    &self.threads,
                    &obs,
                    timeouts.len(),
                    &mut self.ws,
                    &mut o2,
                    Some(&mut v2),
                );
                let base = self.rollout.len() - n_envs;
                for (j, (i, _)) in timeouts.iter().enumerate() {
                    self.rollout.bootstrap_timeout(base + i, self.cfg.gamma, v2[j]);
                }
            }
            for f in &vstep.finished {
                stats.episodes += 1;
                stats.return_sum += f.episode_return;
                stats.length_sum += f.length as f64;
            }
        }
        Ok(stats)
    }

    /// The rollout's part of the metrics: episodes, dispersion, clip incidence and the same-state
    /// four cells at the paper's 5% margin (NaN for Beta heads and for clip boxes that differ
    /// across dimensions).
    fn rollout_metrics(&self, lr: f64, s: &RolloutStats) -> IterationMetrics {
        let r = &self.rollout;
        let (batch, ad) = (r.len(), self.spec.action_dim);
        let head = &self.policy.head;
        let mut m = IterationMetrics {
            iteration: self.iteration + 1,
            global_step: self.global_step,
            learning_rate: lr,
            episodes: s.episodes,
            episode_return: if s.episodes > 0 { s.return_sum / s.episodes as f64 } else { f64::NAN },
            episode_length: if s.episodes > 0 { s.length_sum / s.episodes as f64 } else { f64::NAN },
            mean_log_std: mean_log_dispersion(head, &self.policy.log_std, &r.actor_out, batch),
            latent_clip_components: s.counts.latent_components as f64 / (batch * ad) as f64,
            latent_clip_steps: s.counts.latent_steps as f64 / batch as f64,
            beta_edge_clamps: s.counts.beta_edge_clamps,
            explained_variance: r.explained_variance(),
            ..Default::default()
        };
        (m.mean_abs_mu, m.p11, m.p10, m.p01) = (f64::NAN, f64::NAN, f64::NAN, f64::NAN);
        if head.has_latent_gaussian() {
            let (mu, _) = head.gaussian_rows(&r.actor_out, &self.policy.log_std, batch);
            m.mean_abs_mu = mu.iter().map(|x| x.abs()).sum::<f64>() / (batch * ad) as f64;
            let margin = head.kind.margin(RangeMargin::paper_default().fraction());
            let cells = (|| {
                let boundary = head.boundary().ok()??;
                let (mu, log_std) = head.geometry_rows(&r.actor_out, &self.policy.log_std, batch);
                let batch = PolicyBatch::new(&mu, &log_std, batch, ad).ok()?;
                boundary.cells(&batch, &margin.ok()?).ok()
            })();
            if let Some(c) = cells {
                (m.p11, m.p10, m.p01) = (c.cells.p11, c.cells.p10, c.cells.p01);
            }
        }
        m
    }

    /// GAE returns of the last rollout (`t * num_envs + i` order).
    pub fn last_returns(&self) -> &[f64] {
        &self.rollout.returns
    }

    /// Runs the update phase again on the last rollout (benchmarks only: it advances the optimiser and
    /// the update RNG like a real update would).
    pub fn update_only(&mut self, lr: f64) -> Result<LossStats> {
        Ok(self.update(lr)?.0)
    }

    /// `update_epochs` passes of shuffled minibatches over the rollout. Returns summed statistics,
    /// the summed gradient norm and the number of minibatches.
    fn update(&mut self, lr: f64) -> Result<(LossStats, f64, usize)> {
        let cfg = &self.cfg;
        let (od, ad) = (self.spec.obs_dim, self.spec.action_dim);
        let n = cfg.minibatch_size;
        let shape = self.draw_shape();
        let noise = shape.noise_per_state;
        let mut sum = LossStats::default();
        let mut grad_norm_sum = 0.0;
        let mut n_mb = 0;
        let mut mb_obs: Vec<T> = Vec::with_capacity(n * od);
        let (mut s, mut lp, mut adv, mut ret, mut val) = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for epoch in 0..cfg.update_epochs {
            let draws = self.draws.epoch(epoch, &mut self.rng_update, shape);
            for (j, chunk) in draws.order.chunks(n).enumerate() {
                // Gather the minibatch.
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
                let mb = MinibatchInput {
                    n: chunk.len(),
                    obs: &mb_obs,
                    rollout: RolloutRows {
                        samples: &s,
                        old_logp: &lp,
                        advantages: &adv,
                        returns: &ret,
                        old_values: &val,
                        entropy_eps: draws.minibatch_eps(j * n, chunk.len(), noise),
                    },
                };
                let report = minibatch_step(
                    &mut self.policy,
                    &self.settings,
                    &mut self.adam,
                    &self.threads,
                    lr,
                    cfg.max_grad_norm,
                    &mb,
                    &mut self.step_ws,
                )?
                .map_err(|NonFiniteLoss(st)| {
                    PpoError::Checkpoint(format!(
                        "non-finite loss {} at iteration {} (policy loss {}, value loss {})",
                        st.total,
                        self.iteration + 1,
                        st.pg_loss,
                        st.v_loss
                    ))
                })?;
                sum.add(&report.stats);
                grad_norm_sum += report.grad_norm;
                n_mb += 1;
            }
        }
        self.draws.finish();
        Ok((sum, grad_norm_sum, n_mb))
    }

    /// Serialises the complete training state (see [`crate::checkpoint`]).
    pub fn state_bytes(&self, kind: CheckpointKind, metrics_rows: u64) -> Result<Vec<u8>> {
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
        let (adam_m, adam_v) = self.adam.moments_f64();
        ts.push("adam.m", &adam_m);
        ts.push("adam.v", &adam_v);
        ts.push("env.obs", &self.current_obs);
        for (i, a) in snap.actions.iter().enumerate() {
            ts.push(&format!("env.actions.{i}"), a);
        }
        ts.to_bytes(&meta)
    }

    /// Rebuilds a trainer from a saved state; the environments are rebuilt by replay.
    pub fn restore(file: &CheckpointFile, factory: &dyn EnvFactory) -> Result<Self> {
        let meta = &file.meta;
        let cfg = meta.config.clone();
        let mut vec_env = VecEnv::new(factory, &cfg.task, cfg.num_envs, meta.env.base_seed, cfg.env_threads())?;
        let spec = vec_env.spec().clone();
        let policy = file.policy::<T>()?;
        let mut adam = policy.new_adam(meta.adam.eps);
        adam.t = meta.adam.t;
        let (m, v): (Vec<f64>, Vec<f64>) = (file.tensor("adam.m")?, file.tensor("adam.v")?);
        if adam.set_moments_f64(&m, &v).is_none() {
            return Err(PpoError::Checkpoint(format!(
                "optimiser state has {} and {} moments for {} parameters",
                m.len(),
                v.len(),
                policy.num_params()
            )));
        }
        let actions =
            (0..cfg.num_envs).map(|i| file.tensor::<f64>(&format!("env.actions.{i}"))).collect::<Result<Vec<_>>>()?;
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
