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

mod collect;

use std::time::Instant;

use crate::error::{PpoError, Result};
use envs::vec_env::{VecEnvState, splitmix64};
use envs::{EnvFactory, EnvSpec, VecEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::{
    AdamMeta, CODE_REVISION, CheckpointFile, CheckpointKind, CheckpointMeta, EnvMeta, FORMAT, RngState, TensorSet,
};
use crate::config::TrainConfig;
use crate::draws::{AHEAD_BYTES, DrawShape, UpdateDraws};
use crate::head::ClipCounts;
use crate::loss::{LossSettings, LossStats, RolloutRows};
use crate::metrics::{IterationMetrics, RolloutGeometry};
use crate::normalize::{ObsNormalizer, RewardNormalizer, RunningMeanStd};
use crate::policy::{Policy, PolicyWorkspace, mean_log_dispersion};
use crate::rollout::RolloutBuffer;
use crate::step::{MinibatchInput, NonFiniteLoss, StepWorkspace, minibatch_step};
use nn::adam::Adam;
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
    /// Every environment's observation statistics (empty without normalisation); the policy
    /// carries a copy of environment 0's ([`Trainer::sync_policy_normalizer`]).
    obs_norms: Vec<ObsNormalizer>,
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
        let obs_norms = match &policy.obs_normalizer {
            Some(n) => vec![n.clone(); cfg.num_envs],
            None => Vec::new(),
        };
        let mut t = Self::assemble(cfg, spec, policy, adam, vec_env, obs_norms, reward_norm)?;
        // The initial observations pass through the normaliser like every later one (Gymnasium's
        // NormalizeObservation.reset).
        let raw = t.vec_env.obs().to_vec();
        let d = t.spec.obs_dim;
        for i in 0..t.cfg.num_envs {
            t.observe(&raw[i * d..(i + 1) * d], i);
        }
        t.sync_policy_normalizer();
        Ok(t)
    }

    fn assemble(
        cfg: TrainConfig,
        spec: EnvSpec,
        policy: Policy<T>,
        adam: Adam<T>,
        vec_env: VecEnv,
        obs_norms: Vec<ObsNormalizer>,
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
            obs_norms,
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
        match self.obs_norms.get_mut(i) {
            Some(n) => n.update_apply(raw, row),
            None => row.copy_from_slice(raw),
        }
    }

    /// Gives the policy environment 0's current observation statistics (what evaluation and
    /// every saved policy use).
    fn sync_policy_normalizer(&mut self) {
        if let (Some(p), Some(n)) = (self.policy.obs_normalizer.as_mut(), self.obs_norms.first()) {
            p.clone_from(n);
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
        self.sync_policy_normalizer();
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
        let g = RolloutGeometry::compute(head, &r.actor_out, &self.policy.log_std, batch);
        (m.mean_abs_mu, m.p11, m.p10, m.p01) = (g.mean_abs_mu, g.p11, g.p10, g.p01);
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
            obs_rms_count: self.obs_norms.first().map(|n| n.rms.count),
            obs_rms_env_counts: self.obs_norms.iter().skip(1).map(|n| n.rms.count).collect(),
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
        // Environment 0's statistics are the policy's; the others are for resuming.
        for (i, n) in self.obs_norms.iter().enumerate() {
            let name = if i == 0 { "obs_rms".to_string() } else { format!("obs_rms.env{i}") };
            ts.push(&format!("{name}.mean"), &n.rms.mean);
            ts.push(&format!("{name}.var"), &n.rms.var);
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
        let written_before = |what: &str| {
            PpoError::Checkpoint(format!(
                "{what} for {} environments: the state was written by a bppo whose environments shared \
                 one normaliser; resume it with that version, or train with one environment",
                cfg.num_envs
            ))
        };
        let obs_norms = match &policy.obs_normalizer {
            None => Vec::new(),
            Some(first) => {
                if meta.obs_rms_env_counts.len() + 1 != cfg.num_envs {
                    return Err(written_before("one set of observation statistics"));
                }
                let mut all = vec![first.clone()];
                for (k, &count) in meta.obs_rms_env_counts.iter().enumerate() {
                    let (mean, var) = (
                        file.tensor(&format!("obs_rms.env{}.mean", k + 1))?,
                        file.tensor(&format!("obs_rms.env{}.var", k + 1))?,
                    );
                    all.push(ObsNormalizer { rms: RunningMeanStd { mean, var, count }, clip: first.clip });
                }
                all
            }
        };
        if let Some(r) = &meta.reward_normalizer
            && !r.fits(cfg.num_envs)
        {
            return Err(written_before("one set of return statistics"));
        }
        let mut t = Self::assemble(cfg, spec, policy, adam, vec_env, obs_norms, meta.reward_normalizer.clone())?;
        t.rng_action = meta.rng_action.restore()?;
        t.rng_update = meta.rng_update.restore()?;
        t.current_obs = file.tensor("env.obs")?;
        t.iteration = meta.iteration;
        t.global_step = meta.step;
        Ok(t)
    }
}
