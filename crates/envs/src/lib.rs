//! The environment interface every bppo task implements.
//!
//! Design rules (the trainer and the canonical evaluator depend on them):
//! - **Reset is a pure function of its seed.** `reset(seed)` puts the task in a state that depends on
//!   `seed` only, never on the history of the instance. This is what lets the evaluator pair reset
//!   states across policies (episode *i* of evaluation seed *s* sees the same state for every policy).
//! - **Actions are executed actions**, already inside the task's action box
//!   ([`EnvSpec::action_low`], [`EnvSpec::action_high`]). The policy head owns the map from the latent
//!   Gaussian sample to the box; the task never sees latent values.
//! - **Observations are raw** (no normalisation); normalisers live in `ppo` and are stored with
//!   checkpoints.
//! - **Instability is an outcome, not a panic**: a task whose physics diverges ends the episode with
//!   [`StepOutcome::unstable`] set. `reset` and `step` return `Err` only when the environment
//!   itself fails (an exception in a bridged Python environment, a dead worker process); native
//!   tasks never do, and also offer the same methods infallibly on their own types.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

pub mod bounded_reach;
pub mod crew;
pub mod error;
mod sync;
pub mod vec_env;

pub use bounded_reach::BoundedReach;
pub use error::{EnvError, Result};
pub use vec_env::VecEnv;

/// Static description of a task instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Registry name, e.g. `dog-stand`.
    pub name: String,
    pub obs_dim: usize,
    pub action_dim: usize,
    /// Lower bound of the executed action box, one entry per dimension.
    pub action_low: Vec<f64>,
    /// Upper bound of the executed action box, one entry per dimension.
    pub action_high: Vec<f64>,
    /// Seconds of simulated time per `step` (the control period), used for temporal metrics in Hz.
    pub control_dt: f64,
    /// Episodes are truncated after this many steps.
    pub max_episode_steps: usize,
}

/// What one control step produced.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepOutcome {
    pub reward: f64,
    /// The MDP ended (e.g. the walker fell). Never bootstrap through a termination.
    pub terminated: bool,
    /// The time limit was hit (`max_episode_steps`).
    pub truncated: bool,
    /// Physics became unstable (MuJoCo warning or non-finite state); the episode is over and
    /// `terminated` is also set.
    pub unstable: bool,
}

impl StepOutcome {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// A bounded continuous-control task.
pub trait Env: Send {
    fn spec(&self) -> &EnvSpec;

    /// Resets to a state that is a pure function of `seed` and writes the first observation.
    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> Result<()>;

    /// Applies an executed action (inside the action box) for one control period and writes the
    /// next observation. After a step with `done()`, the caller must `reset` before stepping again.
    ///
    /// An `Err` is a failure of the environment itself (a bridged Python environment raised, its
    /// worker died), never an outcome of the task: physics that diverges is `unstable`.
    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Result<StepOutcome>;
}

/// `impl Env for T` for a native task whose `spec` field and inherent `reset(seed, obs)` and
/// `step(action, obs) -> StepOutcome` cannot fail: the trait methods wrap them in `Ok`.
#[macro_export]
macro_rules! impl_infallible_env {
    ($ty:ty) => {
        impl $crate::Env for $ty {
            fn spec(&self) -> &$crate::EnvSpec {
                &self.spec
            }

            fn reset(&mut self, seed: u64, obs: &mut [f64]) -> $crate::Result<()> {
                <$ty>::reset(self, seed, obs);
                Ok(())
            }

            fn step(&mut self, action: &[f64], obs: &mut [f64]) -> $crate::Result<$crate::StepOutcome> {
                Ok(<$ty>::step(self, action, obs))
            }
        }
    };
}

/// A task by name plus its options (`action-dim = "16"`, `actuation = "motor"`, ...), as written in
/// configs and run directories. The registry that turns it into an [`Env`] lives above this crate
/// (MuJoCo tasks need the `mujoco-tasks` crate), so it is passed around as an [`EnvFactory`].
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TaskSpec {
    pub name: String,
    #[serde(default)]
    pub options: BTreeMap<String, String>,
}

impl TaskSpec {
    pub fn new(name: impl Into<String>) -> Self {
        Self { name: name.into(), options: BTreeMap::new() }
    }

    pub fn with(mut self, key: &str, value: impl ToString) -> Self {
        self.options.insert(key.to_string(), value.to_string());
        self
    }
}

/// `name`, then the options in key order: `bounded-reach (action-dim = 8, bound-dims = 4)`.
impl std::fmt::Display for TaskSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name)?;
        if !self.options.is_empty() {
            let opts: Vec<String> = self.options.iter().map(|(k, v)| format!("{k} = {v}")).collect();
            write!(f, " ({})", opts.join(", "))?;
        }
        Ok(())
    }
}

/// Builds fresh task instances; shared by the trainer, the evaluator and the audits.
pub trait EnvFactory: Send + Sync {
    fn make(&self, task: &TaskSpec) -> Result<Box<dyn Env>>;
}

/// The factory for the tasks this crate owns (`bounded-reach`).
pub struct BuiltinFactory;

impl EnvFactory for BuiltinFactory {
    fn make(&self, task: &TaskSpec) -> Result<Box<dyn Env>> {
        match task.name.as_str() {
            BoundedReach::NAME => Ok(Box::new(BoundedReach::from_options(&task.options)?)),
            other => Err(EnvError::UnknownTask {
                name: other.into(),
                known: format!("built-in tasks: {}", BoundedReach::NAME),
            }),
        }
    }
}
