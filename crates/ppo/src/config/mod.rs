//! Training configuration: the two presets of the appendix table (`tab:hyperparams`, `tab:networks`),
//! a quick preset for the built-in task, TOML overrides and validation.
//!
//! A configuration is resolved in layers: preset -> TOML file -> `key=value` overrides (dotted keys,
//! TOML values, e.g. `network.actor_hidden=[32,32]`) -> explicit CLI flags. The resolved
//! configuration is written to `config.toml` in the run directory.

use crate::error::{PpoError, Result};
use envs::TaskSpec;
use geometry::maps::SquashMap;
use serde::{Deserialize, Serialize};

use crate::gsde::{Exploration, Gsde};
use crate::head::{HeadKind, LogStdKind, StateLogStd};
use crate::loss::LossSettings;
use crate::objective::{Condition, Objective};
use nn::mlp::Activation;

geometry::named_enum! {
    /// The trainer presets: `cleanrl-dog` and `sb3-myoleg` reproduce the appendix table field by
    /// field; `quick` is a small CleanRL-style configuration for the built-in `bounded-reach` task.
    pub enum Preset: "preset" {
        CleanrlDog = "cleanrl-dog",
        Sb3Myoleg = "sb3-myoleg",
        Quick = "quick",
    }
}

geometry::named_enum! {
    /// How a time-limit truncation enters GAE.
    pub enum Truncation: "truncation" {
        /// CleanRL: `done = terminated || truncated`; nothing is bootstrapped through a truncation.
        Cleanrl = "cleanrl",
        /// SB3: the reward of a timeout step gets `+ gamma * V(terminal observation)`.
        Sb3 = "sb3",
    }
}

geometry::named_enum! {
    /// Which tanh map a tanh head applies.
    pub enum Squash: "squash" {
        /// `tanh01` when the task's box is [0, 1] in every dimension, else `tanh11` (+ affine map).
        Auto = "auto",
        Tanh01 = "tanh01",
        Tanh11 = "tanh11",
    }
}

geometry::named_enum! {
    /// Parameter initialisation. Both are orthogonal with gains sqrt 2 (hidden), 0.01 (actor output),
    /// 1 (critic output), zero biases, log-std 0: CleanRL's `layer_init`, and SB3's `ActorCriticPolicy`
    /// (`ortho_init=True`: `mlp_extractor` sqrt 2, `action_net` 0.01, `value_net` 1, `init_weights`
    /// zeroes biases; `log_std_init=0`), read from both sources. They differ only in the order torch
    /// draws the random matrices, which a Rust reimplementation cannot reproduce anyway.
    pub enum InitScheme: "initialisation" {
        Cleanrl = "cleanrl",
        Sb3 = "sb3",
    }
}

geometry::named_enum! {
    /// Network precision (everything outside the networks is f64).
    pub enum Precision: "precision" {
        F32 = "f32",
        F64 = "f64",
    }
}

/// A thread count: `"auto"` (what the machine allows, resolved when the run starts) or a number.
/// Results never depend on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(untagged)]
pub enum Threads {
    Count(usize),
    Auto(AutoThreads),
}

geometry::named_enum! {
    /// The one word a [`Threads`] setting takes besides a number.
    pub enum AutoThreads: "thread count" {
        Auto = "auto",
    }
}

impl Threads {
    pub const AUTO: Threads = Threads::Auto(AutoThreads::Auto);

    /// The count to use, at most `useful` (e.g. the number of environments): an explicit count as
    /// given, `auto` as [`available_cores`] capped at `useful`.
    pub fn resolve(self, useful: usize) -> usize {
        match self {
            Threads::Count(n) => n,
            Threads::Auto(_) => available_cores().min(useful).max(1),
        }
    }
}

impl<'de> Deserialize<'de> for Threads {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Int(i64),
            Text(String),
        }
        let text = match Raw::deserialize(d)? {
            Raw::Int(n) if n > 0 => return Ok(Threads::Count(n as usize)),
            Raw::Int(n) => n.to_string(),
            Raw::Text(t) => t,
        };
        text.parse().map_err(serde::de::Error::custom)
    }
}

impl std::str::FromStr for Threads {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.parse::<usize>() {
            Ok(0) => Err("thread count 0: expected a number >= 1 or \"auto\"".into()),
            Ok(n) => Ok(Threads::Count(n)),
            Err(_) => s
                .parse::<AutoThreads>()
                .map(Threads::Auto)
                .map_err(|_| format!("thread count {s:?}: expected a number >= 1 or \"auto\"")),
        }
    }
}

impl std::fmt::Display for Threads {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Threads::Count(n) => write!(f, "{n}"),
            Threads::Auto(a) => write!(f, "{a}"),
        }
    }
}

/// Set by a study's local executor for each job it starts: that job's share of the cores.
pub const CORES_ENV: &str = "BPPO_CORES";

/// Cores this process may use: the scheduler's view (affinity masks such as `taskset`, and cgroup
/// CPU quotas, through `std::thread::available_parallelism`), further limited by Slurm's
/// `SLURM_CPUS_PER_TASK` and by [`CORES_ENV`] when they are set.
pub fn available_cores() -> usize {
    let machine = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let limit = |var: &str| std::env::var(var).ok().and_then(|v| v.trim().parse::<usize>().ok()).filter(|&n| n > 0);
    [limit("SLURM_CPUS_PER_TASK"), limit(CORES_ENV)].into_iter().flatten().fold(machine, usize::min)
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkConfig {
    pub actor_hidden: Vec<usize>,
    pub critic_hidden: Vec<usize>,
    pub activation: Activation,
    pub init: InitScheme,
    /// The initial log sigma (shared vector) or the log sigma a per-state head starts at.
    pub log_std_init: f64,
    /// Shared log sigma vector (the paper's) or per state from the actor ([`LogStdKind`]).
    #[serde(default = "parameter_log_std", skip_serializing_if = "is_parameter_log_std")]
    pub log_std: LogStdKind,
    /// A per-state log sigma's range `[min, max]`; unset: the kind's default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_std_range: Option<[f64; 2]>,
}

fn parameter_log_std() -> LogStdKind {
    LogStdKind::Parameter
}

fn is_parameter_log_std(k: &LogStdKind) -> bool {
    *k == LogStdKind::Parameter
}

impl TrainConfig {
    /// The gSDE head of this configuration for `action_dim` action dimensions, if it explores so.
    pub fn gsde_head(&self, action_dim: usize) -> Option<Gsde> {
        (self.exploration == Exploration::Gsde).then(|| Gsde {
            features: self.network.actor_hidden.last().copied().unwrap_or(0),
            action_dim,
            full_std: self.gsde.full_std,
            use_expln: self.gsde.use_expln,
            sample_freq: self.gsde.sample_freq,
        })
    }
}

impl NetworkConfig {
    /// The per-state log sigma this network has, if any (see [`StateLogStd`]).
    pub fn state_log_std(&self) -> Result<Option<StateLogStd>> {
        StateLogStd::new(self.log_std, self.log_std_range)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The preset this configuration started from (informational).
    pub preset: Preset,
    pub condition: Condition,
    pub head: HeadKind,
    pub seed: u64,
    /// Environment steps (all environments together) to train for; rounded down to whole rollouts.
    pub total_steps: u64,
    pub num_envs: usize,
    /// Rollout length per environment.
    pub num_steps: usize,
    pub minibatch_size: usize,
    pub update_epochs: usize,
    pub learning_rate: f64,
    /// CleanRL: `lr * (1 - (iteration - 1) / num_iterations)`, updated once per rollout.
    pub anneal_lr: bool,
    pub gamma: f64,
    pub gae_lambda: f64,
    pub clip_coef: f64,
    pub clip_vloss: bool,
    pub vf_clip_coef: f64,
    pub vf_coef: f64,
    /// 0.5 (CleanRL's `0.5 * mean`) or 1.0 (SB3's `F.mse_loss`).
    pub value_loss_scale: f64,
    pub norm_adv: bool,
    pub max_grad_norm: f64,
    pub adam_eps: f64,
    /// Entropy coefficient c_ent (used by `latent` and `executed`).
    pub ent_coef: f64,
    /// K of the executed-entropy estimator (even).
    pub executed_samples: usize,
    /// Penalty coefficient; absent = matched to `ent_coef` (0.0105263158 / 0.0012226438 at 1e-3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub penalty_coef: Option<f64>,
    pub squash: Squash,
    /// SB3 latent interface box half-width (absent = unbounded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latent_box: Option<f64>,
    pub truncation: Truncation,
    pub normalize_obs: bool,
    pub normalize_reward: bool,
    pub obs_clip: f64,
    pub reward_clip: f64,
    pub precision: Precision,
    /// Threads stepping the environments: `"auto"` uses the available cores, at most one per
    /// environment (results do not depend on it).
    pub env_threads: Threads,
    /// 1, or 2 to run actor and critic on separate threads in the update; `"auto"` is 2 when two
    /// cores are available (results do not depend on it).
    pub update_threads: Threads,
    /// Environment-step counts at which to checkpoint (the first rollout boundary at or after each).
    pub checkpoint_steps: Vec<u64>,
    /// Also checkpoint every this many environment steps (0 = never).
    pub checkpoint_every: u64,
    /// Write the resume state every this many rollouts.
    pub resume_every: usize,
    pub tensorboard: bool,
    /// Independent Gaussian noise per step (the paper's) or gSDE ([`crate::gsde`]).
    #[serde(default = "gaussian_exploration", skip_serializing_if = "is_gaussian_exploration")]
    pub exploration: Exploration,
    pub task: TaskSpec,
    pub network: NetworkConfig,
    /// gSDE's options (read when `exploration = "gsde"`).
    #[serde(default, skip_serializing_if = "GsdeConfig::is_default")]
    pub gsde: GsdeConfig,
}

fn gaussian_exploration() -> Exploration {
    Exploration::Gaussian
}

fn is_gaussian_exploration(e: &Exploration) -> bool {
    *e == Exploration::Gaussian
}

/// SB3's gSDE options, with SB3's defaults.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GsdeConfig {
    /// Steps between new exploration matrices (`sde_sample_freq`); -1: one per rollout.
    pub sample_freq: i64,
    /// One standard deviation per feature and action dimension (else per feature).
    pub full_std: bool,
    /// SB3's `expln` instead of `exp` for the standard deviations.
    pub use_expln: bool,
}

impl Default for GsdeConfig {
    fn default() -> Self {
        Self { sample_freq: -1, full_std: true, use_expln: false }
    }
}

impl GsdeConfig {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

impl TrainConfig {
    /// Environment-stepping threads for this machine.
    pub fn env_threads(&self) -> usize {
        self.env_threads.resolve(self.num_envs)
    }

    /// Update threads for this machine (1 or 2).
    pub fn update_threads(&self) -> usize {
        self.update_threads.resolve(2)
    }

    pub fn batch_size(&self) -> usize {
        self.num_envs * self.num_steps
    }

    pub fn num_iterations(&self) -> u64 {
        self.total_steps / self.batch_size() as u64
    }

    /// The condition resolved for the head: entropy term, bonus and penalty ([`Objective::resolve`]).
    pub fn objective(&self) -> Result<Objective> {
        Ok(Objective::resolve(self.condition, self.head, self.ent_coef, self.executed_samples, self.penalty_coef)?)
    }

    pub fn loss_settings(&self) -> Result<LossSettings> {
        Ok(LossSettings {
            clip_coef: self.clip_coef,
            clip_vloss: self.clip_vloss,
            vf_clip_coef: self.vf_clip_coef,
            vf_coef: self.vf_coef,
            value_loss_scale: self.value_loss_scale,
            norm_adv: self.norm_adv,
            objective: self.objective()?,
            fast_math: self.precision == Precision::F32,
        })
    }

    /// The squash map for a task box.
    pub fn squash_for(&self, low: &[f64], high: &[f64]) -> SquashMap {
        match self.squash {
            Squash::Tanh01 => SquashMap::Tanh01,
            Squash::Tanh11 => SquashMap::Tanh11,
            Squash::Auto => {
                if low.iter().all(|&l| l == 0.0) && high.iter().all(|&h| h == 1.0) {
                    SquashMap::Tanh01
                } else {
                    SquashMap::Tanh11
                }
            }
        }
    }

    pub fn to_toml(&self) -> Result<String> {
        Ok(toml::to_string(self)?)
    }

    pub fn from_toml(text: &str) -> Result<Self> {
        Ok(toml::from_str(text)?)
    }
}

mod presets;
mod resolve;
mod validate;

pub use resolve::{Flags, resolve};

#[cfg(test)]
mod tests;
