//! `bppo bench update`: wall time of the PPO update phase (forward, backward, global gradient clip,
//! Adam, with the K = 4 executed-entropy term) at the paper's two network sizes, on a synthetic
//! rollout from a stand-in task with the right dimensions.
//!
//! * `dog`: 223-64-64-38 tanh, CleanRL preset: 10 epochs x 32 minibatches of 64 = 320 minibatches.
//! * `myoleg`: 101-512-512-80 ReLU, SB3 preset, one 2048-step rollout: 10 epochs x 16 minibatches of
//!   128 = 160 minibatches; `update_threads = 2` runs actor and critic on separate threads.

use std::time::Instant;

use envs::{Env, EnvFactory, EnvSpec, StepOutcome, TaskSpec};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use nn::real::Real;
use ppo::config::{Precision, TrainConfig};
use ppo::objective::Condition;
use ppo::trainer::Trainer;

use crate::tasks::median;

/// A task with given dimensions and random observations (the update does not care about dynamics).
struct StandIn {
    spec: EnvSpec,
    rng: ChaCha8Rng,
}

impl Env for StandIn {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> envs::Result<()> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        obs.iter_mut().for_each(|o| *o = self.rng.random_range(-1.0..1.0));
        Ok(())
    }
    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> envs::Result<StepOutcome> {
        obs.iter_mut().for_each(|o| *o = self.rng.random_range(-1.0..1.0));
        Ok(StepOutcome {
            reward: action.iter().map(|a| -a * a).sum::<f64>() + self.rng.random_range(-1.0..1.0),
            ..Default::default()
        })
    }
}

struct StandInFactory {
    obs_dim: usize,
    action_dim: usize,
    unit_box: bool,
}

impl EnvFactory for StandInFactory {
    fn make(&self, _task: &TaskSpec) -> envs::Result<Box<dyn Env>> {
        let lo = if self.unit_box { 0.0 } else { -1.0 };
        Ok(Box::new(StandIn {
            spec: EnvSpec {
                name: "stand-in".into(),
                obs_dim: self.obs_dim,
                action_dim: self.action_dim,
                action_low: vec![lo; self.action_dim],
                action_high: vec![1.0; self.action_dim],
                control_dt: 0.01,
                max_episode_steps: 1000,
            },
            rng: ChaCha8Rng::seed_from_u64(0),
        }))
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct UpdateTiming {
    pub size: UpdateSize,
    pub precision: String,
    pub update_threads: usize,
    pub minibatches: usize,
    pub minibatch_size: usize,
    pub condition: String,
    /// Seconds per update phase (one rollout), every repeat, without the random draws made ahead.
    pub seconds: Vec<f64>,
    pub median_seconds: f64,
    pub ms_per_minibatch: f64,
    /// Epochs of permutations and normals drawn before each update phase, as training draws them
    /// during the rollout when there is a second update thread (`ppo::draws`); the update phase
    /// draws the rest itself, inside `seconds`.
    pub epochs_drawn_ahead: usize,
    /// Median seconds of those draws made ahead (outside `seconds`; in training, beside the rollout).
    pub median_ahead_seconds: f64,
}

geometry::named_enum! {
    /// The two network sizes of the paper.
    pub enum UpdateSize: "size" {
        /// CleanRL Dog-Stand: 223-64-64-38 tanh, 320 minibatches of 64.
        Dog = "dog",
        /// SB3 MyoLeg: 101-512-512-80 ReLU, 160 minibatches of 128.
        Myoleg = "myoleg",
    }
}

/// The configuration benchmarked for a size.
pub fn bench_config(
    size: UpdateSize,
    precision: Precision,
    update_threads: usize,
    condition: Condition,
) -> anyhow::Result<(TrainConfig, StandInDims)> {
    let (mut cfg, dims) = match size {
        UpdateSize::Dog => (TrainConfig::cleanrl_dog(), StandInDims { obs_dim: 223, action_dim: 38, unit_box: false }),
        UpdateSize::Myoleg => {
            let mut c = TrainConfig::sb3_myoleg();
            c.num_envs = 1;
            (c, StandInDims { obs_dim: 101, action_dim: 80, unit_box: true })
        }
    };
    cfg.precision = precision;
    cfg.update_threads = ppo::config::Threads::Count(update_threads);
    cfg.condition = condition;
    cfg.env_threads = ppo::config::Threads::Count(1);
    cfg.task = TaskSpec::new("stand-in");
    cfg.total_steps = cfg.batch_size() as u64 * 1000;
    cfg.validate()?;
    Ok((cfg, dims))
}

pub struct StandInDims {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub unit_box: bool,
}

/// Times `repeats` update phases after one warm-up rollout + update.
pub fn bench_update(
    size: UpdateSize,
    precision: Precision,
    update_threads: usize,
    condition: Condition,
    repeats: usize,
) -> anyhow::Result<UpdateTiming> {
    let (cfg, dims) = bench_config(size, precision, update_threads, condition)?;
    match precision {
        Precision::F32 => run::<f32>(size, cfg, dims, repeats),
        Precision::F64 => run::<f64>(size, cfg, dims, repeats),
    }
}

fn run<T: Real>(size: UpdateSize, cfg: TrainConfig, dims: StandInDims, repeats: usize) -> anyhow::Result<UpdateTiming> {
    let factory = StandInFactory { obs_dim: dims.obs_dim, action_dim: dims.action_dim, unit_box: dims.unit_box };
    let mut t = Trainer::<T>::new(cfg.clone(), &factory)?;
    t.run_iteration()?; // fills the rollout (and warms caches)
    let (mut seconds, mut ahead_seconds, mut epochs_drawn_ahead) = (Vec::new(), Vec::new(), 0);
    for _ in 0..repeats.max(1) {
        let ahead = Instant::now();
        epochs_drawn_ahead = t.draw_update_ahead();
        ahead_seconds.push(ahead.elapsed().as_secs_f64());
        let start = Instant::now();
        t.update_only(cfg.learning_rate)?;
        seconds.push(start.elapsed().as_secs_f64());
    }
    let median_seconds = median(seconds.clone());
    let minibatches = cfg.update_epochs * cfg.batch_size() / cfg.minibatch_size;
    Ok(UpdateTiming {
        size,
        precision: T::NAME.to_string(),
        update_threads: cfg.update_threads(),
        minibatches,
        minibatch_size: cfg.minibatch_size,
        condition: cfg.condition.name().to_string(),
        seconds,
        median_seconds,
        ms_per_minibatch: 1e3 * median_seconds / minibatches as f64,
        epochs_drawn_ahead,
        median_ahead_seconds: median(ahead_seconds),
    })
}
