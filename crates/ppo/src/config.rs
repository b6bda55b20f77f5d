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
use crate::mlp::Activation;
use crate::objective::{Condition, Objective};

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
    /// The configuration of a preset.
    pub fn preset(preset: Preset) -> Self {
        match preset {
            Preset::CleanrlDog => Self::cleanrl_dog(),
            Preset::Sb3Myoleg => Self::sb3_myoleg(),
            Preset::Quick => Self::quick(),
        }
    }

    /// Dog-Stand / CleanRL PPO column of `tab:hyperparams` and `tab:networks`.
    pub fn cleanrl_dog() -> Self {
        Self {
            preset: Preset::CleanrlDog,
            condition: Condition::Latent,
            head: HeadKind::Tanh,
            seed: 0,
            total_steps: 3_000_320,
            num_envs: 1,
            num_steps: 2048,
            minibatch_size: 64,
            update_epochs: 10,
            learning_rate: 3e-4,
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_coef: 0.2,
            clip_vloss: true,
            vf_clip_coef: 0.2,
            vf_coef: 0.5,
            value_loss_scale: 0.5,
            norm_adv: true,
            max_grad_norm: 0.5,
            adam_eps: 1e-5,
            ent_coef: 1e-3,
            executed_samples: 4,
            penalty_coef: None,
            squash: Squash::Tanh11,
            latent_box: None,
            truncation: Truncation::Cleanrl,
            normalize_obs: true,
            normalize_reward: true,
            obs_clip: 10.0,
            reward_clip: 10.0,
            precision: Precision::F32,
            env_threads: Threads::AUTO,
            update_threads: Threads::AUTO,
            checkpoint_steps: vec![2_015_232, 2_519_040, 3_000_320],
            checkpoint_every: 0,
            resume_every: 1,
            tensorboard: true,
            exploration: Exploration::Gaussian,
            gsde: GsdeConfig::default(),
            task: TaskSpec::new("dog-stand"),
            network: NetworkConfig {
                actor_hidden: vec![64, 64],
                critic_hidden: vec![64, 64],
                activation: Activation::Tanh,
                init: InitScheme::Cleanrl,
                log_std_init: 0.0,
                log_std: LogStdKind::Parameter,
                log_std_range: None,
            },
        }
    }

    /// MyoLeg / Stable-Baselines3 PPO column of `tab:hyperparams` and `tab:networks`.
    pub fn sb3_myoleg() -> Self {
        Self {
            preset: Preset::Sb3Myoleg,
            total_steps: 145_022_976,
            num_envs: 12,
            num_steps: 2048,
            minibatch_size: 128,
            learning_rate: 1e-4,
            anneal_lr: false,
            gae_lambda: 0.99,
            clip_vloss: false,
            value_loss_scale: 1.0,
            squash: Squash::Tanh01,
            latent_box: Some(10.0),
            truncation: Truncation::Sb3,
            normalize_obs: false,
            normalize_reward: false,
            env_threads: Threads::AUTO,
            update_threads: Threads::AUTO,
            checkpoint_steps: vec![],
            checkpoint_every: 10_027_008,
            task: TaskSpec::new("myoleg-walk"),
            network: NetworkConfig {
                actor_hidden: vec![512, 512],
                critic_hidden: vec![512, 512],
                activation: Activation::Relu,
                init: InitScheme::Sb3,
                log_std_init: 0.0,
                log_std: LogStdKind::Parameter,
                log_std_range: None,
            },
            ..Self::cleanrl_dog()
        }
    }

    /// CleanRL-style PPO sized for `bounded-reach` (learns in well under a minute on one core).
    pub fn quick() -> Self {
        Self {
            preset: Preset::Quick,
            total_steps: 409_600,
            num_envs: 8,
            num_steps: 256,
            minibatch_size: 256,
            squash: Squash::Auto,
            checkpoint_steps: vec![],
            checkpoint_every: 0,
            tensorboard: true,
            task: TaskSpec::new(envs::BoundedReach::NAME),
            ..Self::cleanrl_dog()
        }
    }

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

    /// Checks every field that can be checked without the task; errors name the field and value.
    pub fn validate(&self) -> Result<()> {
        let positive = |name: &str, v: usize| {
            if v == 0 { Err(PpoError::Config(format!("{name} = 0: expected at least 1"))) } else { Ok(()) }
        };
        positive("num_envs", self.num_envs)?;
        positive("num_steps", self.num_steps)?;
        positive("update_epochs", self.update_epochs)?;
        if self.env_threads == Threads::Count(0) {
            return Err(PpoError::Config("env_threads = 0: expected at least 1, or \"auto\"".into()));
        }
        positive("resume_every", self.resume_every)?;
        let batch = self.batch_size();
        if self.minibatch_size == 0 || self.minibatch_size > batch {
            return Err(PpoError::Config(format!(
                "minibatch_size = {} with a rollout batch of num_envs * num_steps = {batch}: expected 1..={batch}",
                self.minibatch_size
            )));
        }
        if !batch.is_multiple_of(self.minibatch_size) {
            return Err(PpoError::Config(format!(
                "minibatch_size = {} does not divide the rollout batch num_envs * num_steps = {batch}",
                self.minibatch_size
            )));
        }
        if self.norm_adv && self.minibatch_size < 2 {
            return Err(PpoError::Config(
                "minibatch_size = 1 with norm_adv = true: advantage normalisation needs at least 2 samples".into(),
            ));
        }
        if self.total_steps < batch as u64 {
            return Err(PpoError::Config(format!(
                "total_steps = {} is less than one rollout (num_envs * num_steps = {batch})",
                self.total_steps
            )));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return Err(PpoError::Config(format!(
                "learning_rate = {}: expected a finite value > 0",
                self.learning_rate
            )));
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return Err(PpoError::Config(format!("gamma = {}: expected a value in (0, 1]", self.gamma)));
        }
        if !(0.0..=1.0).contains(&self.gae_lambda) {
            return Err(PpoError::Config(format!("gae_lambda = {}: expected a value in [0, 1]", self.gae_lambda)));
        }
        for (name, v) in [
            ("clip_coef", self.clip_coef),
            ("vf_clip_coef", self.vf_clip_coef),
            ("max_grad_norm", self.max_grad_norm),
            ("adam_eps", self.adam_eps),
            ("obs_clip", self.obs_clip),
            ("reward_clip", self.reward_clip),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(PpoError::Config(format!("{name} = {v}: expected a finite value > 0")));
            }
        }
        for (name, v) in
            [("vf_coef", self.vf_coef), ("value_loss_scale", self.value_loss_scale), ("ent_coef", self.ent_coef)]
        {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(PpoError::Config(format!("{name} = {v}: expected a finite value >= 0")));
            }
        }
        if let Some(l) = self.penalty_coef
            && !(l >= 0.0 && l.is_finite())
        {
            return Err(PpoError::Config(format!("penalty_coef = {l}: expected a finite value >= 0")));
        }
        if let Threads::Count(n) = self.update_threads
            && !(1..=2).contains(&n)
        {
            return Err(PpoError::Config(format!(
                "update_threads = {n}: expected 1 or 2 (actor and critic), or \"auto\""
            )));
        }
        self.objective()?;
        if let Some(b) = self.latent_box {
            if !self.head.has_latent_gaussian() {
                return Err(PpoError::Config(format!(
                    "latent_box = {b} with head \"beta\": the latent box applies to Gaussian heads only"
                )));
            }
            if b.is_nan() || b <= 0.0 {
                return Err(PpoError::Config(format!("latent_box = {b}: expected a half-width > 0")));
            }
        }
        if self.network.actor_hidden.contains(&0) || self.network.critic_hidden.contains(&0) {
            return Err(PpoError::Config(format!(
                "network hidden widths {:?} / {:?}: every width must be at least 1",
                self.network.actor_hidden, self.network.critic_hidden
            )));
        }
        if self.exploration == Exploration::Gsde {
            if self.network.log_std != LogStdKind::Parameter || !self.head.has_latent_gaussian() {
                return Err(PpoError::Config(format!(
                    "exploration = gsde: needs a tanh or clip head with network.log_std = parameter, not {} / {}",
                    self.head, self.network.log_std
                )));
            }
            if self.network.actor_hidden.is_empty() {
                return Err(PpoError::Config(
                    "exploration = gsde: the actor needs a hidden layer (its features drive the noise)".into(),
                ));
            }
            if !(self.gsde.sample_freq == -1 || self.gsde.sample_freq > 0) {
                return Err(PpoError::Config(format!(
                    "gsde.sample_freq = {}: expected -1 (once per rollout) or a positive step count",
                    self.gsde.sample_freq
                )));
            }
        } else if !self.gsde.is_default() {
            return Err(PpoError::Config("gsde options are set but exploration is not \"gsde\"".into()));
        }
        if let Some(state) = self.network.state_log_std()? {
            if !self.head.has_latent_gaussian() {
                return Err(PpoError::Config(format!(
                    "network.log_std = {}: a per-state log sigma needs a Gaussian head (tanh or clip), not {}",
                    self.network.log_std, self.head
                )));
            }
            state.output_for(self.network.log_std_init)?;
        }
        if !self.network.log_std_init.is_finite() {
            return Err(PpoError::Config(format!(
                "network.log_std_init = {}: expected a finite value",
                self.network.log_std_init
            )));
        }
        if self.task.name.is_empty() {
            return Err(PpoError::Config("task.name is empty".into()));
        }
        Ok(())
    }

    pub fn to_toml(&self) -> Result<String> {
        Ok(toml::to_string(self)?)
    }

    pub fn from_toml(text: &str) -> Result<Self> {
        Ok(toml::from_str(text)?)
    }
}

/// Settings given as typed values (the command line's flags); they override every other layer.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Flags {
    pub condition: Option<Condition>,
    pub head: Option<HeadKind>,
    pub seed: Option<u64>,
    pub total_steps: Option<u64>,
    pub num_envs: Option<usize>,
    pub precision: Option<Precision>,
}

impl Flags {
    fn apply(&self, cfg: &mut TrainConfig) {
        if let Some(c) = self.condition {
            cfg.condition = c;
        }
        if let Some(h) = self.head {
            cfg.head = h;
        }
        if let Some(s) = self.seed {
            cfg.seed = s;
        }
        if let Some(s) = self.total_steps {
            cfg.total_steps = s;
        }
        if let Some(n) = self.num_envs {
            cfg.num_envs = n;
        }
        if let Some(p) = self.precision {
            cfg.precision = p;
        }
    }
}

/// Builds a configuration from a preset, an optional TOML file (a partial table over the preset),
/// `key=value` overrides with dotted keys and TOML values (`learning_rate=1e-3`,
/// `network.activation="relu"`, `task.options.action-dim="8"`), then the typed `flags`. Unknown
/// keys are errors.
pub fn resolve(preset: Preset, file: Option<&str>, overrides: &[String], flags: &Flags) -> Result<TrainConfig> {
    let base = TrainConfig::preset(preset);
    let mut value = toml::Value::try_from(&base)?;
    if let Some(text) = file {
        let patch: toml::Value =
            toml::from_str(text).map_err(|e| PpoError::Config(format!("config file is not valid TOML: {e}")))?;
        merge(&mut value, patch);
    }
    for o in overrides {
        let (key, raw) =
            o.split_once('=').ok_or_else(|| PpoError::Config(format!("override {o:?}: expected KEY=VALUE")))?;
        let parsed: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
            Ok(mut t) => t.remove("v").unwrap(),
            // Bare words (relu, latent) are taken as strings.
            Err(_) => toml::Value::String(raw.to_string()),
        };
        set_path(&mut value, key.trim(), parsed).map_err(|e| PpoError::Config(format!("override {o:?}: {e}")))?;
    }
    let mut cfg: TrainConfig = value
        .try_into()
        .map_err(|e: toml::de::Error| PpoError::Config(format!("invalid configuration: {}", e.message())))?;
    flags.apply(&mut cfg);
    // SB3's latent interface box belongs to the Gaussian heads: a Beta head samples inside the
    // action box and has no latent sample to clip. A box that comes from the preset is therefore
    // dropped for Beta (the resolved config.toml records it as absent); asking for a box and a Beta
    // head explicitly stays an error (`validate`).
    let explicit_box = overrides.iter().any(|o| o.split_once('=').is_some_and(|(k, _)| k.trim() == "latent_box"))
        || file.is_some_and(|t| toml::from_str::<toml::Table>(t).is_ok_and(|t| t.contains_key("latent_box")));
    if !cfg.head.has_latent_gaussian() && !explicit_box {
        cfg.latent_box = None;
    }
    cfg.validate()?;
    Ok(cfg)
}

fn merge(base: &mut toml::Value, patch: toml::Value) {
    match (base, patch) {
        (toml::Value::Table(b), toml::Value::Table(p)) => {
            for (k, v) in p {
                match b.get_mut(&k) {
                    Some(slot) if slot.is_table() && v.is_table() && k != "options" => merge(slot, v),
                    _ => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, p) => *b = p,
    }
}

fn set_path(root: &mut toml::Value, key: &str, v: toml::Value) -> Result<()> {
    let parts: Vec<&str> = key.split('.').collect();
    let mut cur = root;
    for (i, p) in parts.iter().enumerate() {
        let table =
            cur.as_table_mut().ok_or_else(|| PpoError::Config(format!("{} is not a table", parts[..i].join("."))))?;
        if i + 1 == parts.len() {
            // task.options values are strings.
            let v = if i > 0 && parts[i - 1] == "options" && !v.is_str() {
                toml::Value::String(v.to_string().trim_matches('"').to_string())
            } else {
                v
            };
            table.insert(p.to_string(), v);
            return Ok(());
        }
        if !table.contains_key(*p) {
            // Tables that a default configuration leaves out of its TOML.
            if *p == "options" || (i == 0 && *p == "gsde") {
                table.insert(p.to_string(), toml::Value::Table(Default::default()));
            } else {
                return Err(PpoError::Config(format!("unknown configuration key {key:?}")));
            }
        }
        cur = table.get_mut(*p).unwrap();
    }
    Ok(())
}

#[cfg(test)]
mod tests {

    use super::*;

    #[test]
    fn beta_drops_the_presets_latent_box_but_not_an_explicit_one() {
        let cfg = super::resolve(Preset::Sb3Myoleg, None, &["head=beta".to_string()], &Flags::default()).unwrap();
        let flagged = Flags { head: Some(HeadKind::Beta), ..Flags::default() };
        assert_eq!(super::resolve(Preset::Sb3Myoleg, None, &[], &flagged).unwrap().latent_box, None);
        assert_eq!(cfg.latent_box, None);
        let gauss = super::resolve(Preset::Sb3Myoleg, None, &["head=clip".to_string()], &Flags::default()).unwrap();
        assert_eq!(gauss.latent_box, Some(10.0));
        let err = super::resolve(
            Preset::Sb3Myoleg,
            None,
            &["head=beta".to_string(), "latent_box=10.0".to_string()],
            &Flags::default(),
        )
        .unwrap_err();
        assert!(format!("{err:#}").contains("latent_box"), "{err:#}");
    }

    #[test]
    fn presets_reproduce_the_appendix_table() {
        let d = TrainConfig::cleanrl_dog();
        assert_eq!(
            (d.num_envs, d.num_steps, d.batch_size(), d.minibatch_size, d.batch_size() / d.minibatch_size),
            (1, 2048, 2048, 64, 32)
        );
        assert_eq!(
            (d.update_epochs, d.learning_rate, d.anneal_lr, d.gamma, d.gae_lambda),
            (10, 3e-4, true, 0.99, 0.95)
        );
        assert_eq!(
            (d.clip_coef, d.vf_coef, d.clip_vloss, d.vf_clip_coef, d.max_grad_norm, d.adam_eps),
            (0.2, 0.5, true, 0.2, 0.5, 1e-5)
        );
        assert!(
            d.normalize_obs
                && d.normalize_reward
                && d.obs_clip == 10.0
                && d.reward_clip == 10.0
                && d.latent_box.is_none()
        );
        assert_eq!((d.total_steps, d.num_iterations()), (3_000_320, 1465));
        assert_eq!(d.checkpoint_steps, vec![2_015_232, 2_519_040, 3_000_320]);
        assert_eq!(d.network.actor_hidden, vec![64, 64]);
        assert_eq!(d.network.activation, Activation::Tanh);
        let m = TrainConfig::sb3_myoleg();
        assert_eq!(
            (m.num_envs, m.num_steps, m.batch_size(), m.minibatch_size, m.update_epochs),
            (12, 2048, 24_576, 128, 10)
        );
        assert_eq!(
            (m.learning_rate, m.anneal_lr, m.gamma, m.gae_lambda, m.clip_coef, m.vf_coef),
            (1e-4, false, 0.99, 0.99, 0.2, 0.5)
        );
        assert!(!m.clip_vloss && !m.normalize_obs && !m.normalize_reward && m.norm_adv);
        assert_eq!(
            (m.latent_box, m.squash, m.truncation, m.max_grad_norm),
            (Some(10.0), Squash::Tanh01, Truncation::Sb3, 0.5)
        );
        assert_eq!(
            (m.total_steps, m.network.activation, m.network.actor_hidden.clone()),
            (145_022_976, Activation::Relu, vec![512, 512])
        );
        for c in [d, m, TrainConfig::quick()] {
            c.validate().unwrap();
            assert_eq!(TrainConfig::from_toml(&c.to_toml().unwrap()).unwrap(), c);
        }
    }

    #[test]
    fn thread_counts_are_a_number_or_auto() {
        let c = resolve(
            Preset::Sb3Myoleg,
            None,
            &["env_threads=3".into(), "update_threads=auto".into()],
            &Flags::default(),
        )
        .unwrap();
        assert_eq!((c.env_threads, c.update_threads), (Threads::Count(3), Threads::AUTO));
        assert!(c.to_toml().unwrap().contains("update_threads = \"auto\""));
        assert_eq!(TrainConfig::from_toml(&c.to_toml().unwrap()).unwrap(), c);
        // auto: never more than the useful count, never more than the machine has.
        assert_eq!(Threads::AUTO.resolve(1), 1);
        assert!(Threads::AUTO.resolve(64) <= available_cores());
        assert_eq!(Threads::Count(3).resolve(1), 3);
        assert!(resolve(Preset::Quick, None, &["env_threads=0".into()], &Flags::default()).is_err());
        assert!(resolve(Preset::Quick, None, &["update_threads=3".into()], &Flags::default()).is_err());
        assert!(resolve(Preset::Quick, None, &["env_threads=\"many\"".into()], &Flags::default()).is_err());
        assert_eq!("auto".parse::<Threads>(), Ok(Threads::AUTO));
        assert_eq!("4".parse::<Threads>(), Ok(Threads::Count(4)));
        assert!("0".parse::<Threads>().is_err());
    }

    #[test]
    fn a_per_state_log_std_is_named_and_checked() {
        let set = |extra: &[&str]| {
            let over: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
            resolve(Preset::Quick, None, &over, &Flags::default())
        };
        let c = set(&["network.log_std=\"state-tanh\""]).unwrap();
        let state = c.network.state_log_std().unwrap().unwrap();
        assert_eq!((state.kind, state.min, state.max), (LogStdKind::StateTanh, -5.0, 2.0));
        assert!((state.log_std(state.output_for(-0.7).unwrap()) + 0.7).abs() < 1e-12);
        let toml = c.to_toml().unwrap();
        assert!(toml.contains("log_std = \"state-tanh\"") && !toml.contains("log_std_range"));
        assert_eq!(TrainConfig::from_toml(&toml).unwrap(), c);
        // The paper's default writes nothing new into config.toml.
        assert!(!TrainConfig::quick().to_toml().unwrap().contains("log_std ="));
        let clamp = set(&["network.log_std=\"state-clamp\"", "network.log_std_range=[-3.0, 1.0]"]).unwrap();
        let s = clamp.network.state_log_std().unwrap().unwrap();
        assert_eq!((s.log_std(-9.0), s.log_std(0.5), s.derivative(-9.0), s.derivative(0.5)), (-3.0, 0.5, 0.0, 1.0));
        for bad in [
            &["network.log_std=\"state-tanh\"", "head=\"beta\""][..],
            &["network.log_std_range=[-1.0, 1.0]"],
            &["network.log_std=\"state-clamp\"", "network.log_std_range=[1.0, -1.0]"],
            &["network.log_std=\"state-tanh\"", "network.log_std_init=2.0"],
            &["network.log_std=\"state\""],
        ] {
            assert!(set(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn matched_penalty_coefficients() {
        let mut c = TrainConfig::quick();
        c.condition = Condition::Tanh2Penalty;
        assert!((c.objective().unwrap().penalty.unwrap().1 - 0.0105263158).abs() < 1e-9);
        c.condition = Condition::L2Penalty;
        assert!((c.objective().unwrap().penalty.unwrap().1 - 0.0012226438).abs() < 1e-9);
        c.penalty_coef = Some(0.5);
        assert_eq!(c.objective().unwrap().penalty.unwrap().1, 0.5);
    }

    #[test]
    fn overrides_and_bad_input() {
        let c = resolve(
            Preset::Quick,
            Some("learning_rate = 1e-3\n[network]\nactivation = \"relu\"\n"),
            &["condition=executed".into(), "task.options.action-dim=4".into(), "network.actor_hidden=[8]".into()],
            &Flags::default(),
        )
        .unwrap();
        assert_eq!(c.learning_rate, 1e-3);
        assert_eq!(c.network.activation, Activation::Relu);
        assert_eq!(c.network.critic_hidden, vec![64, 64]);
        assert_eq!(c.condition, Condition::Executed);
        assert_eq!(c.task.options["action-dim"], "4");
        assert_eq!(c.network.actor_hidden, vec![8]);
        let err = |r: Result<TrainConfig>| format!("{:#}", r.unwrap_err());
        assert!("nope".parse::<Preset>().unwrap_err().to_string().contains("unknown preset \"nope\""));
        assert!(
            err(resolve(Preset::Quick, None, &["condition=entropic".into()], &Flags::default())).contains("entropic")
        );
        assert!(
            err(resolve(Preset::Quick, None, &["minibatch_size=4096".into()], &Flags::default()))
                .contains("minibatch_size = 4096")
        );
        assert!(
            err(resolve(Preset::Quick, None, &["lerning_rate=1".into()], &Flags::default())).contains("lerning_rate")
        );
        assert!(
            err(resolve(Preset::Quick, None, &["head=clip".into(), "condition=executed".into()], &Flags::default()))
                .contains("not invertible")
        );
        assert!("bogus".parse::<Condition>().is_err());
    }
}
