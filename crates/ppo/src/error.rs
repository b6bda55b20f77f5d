//! The errors of the trainer: configurations, the objective, policy heads, checkpoints, run
//! directories, and the environments and files underneath.

/// What can go wrong configuring, training, saving or loading a policy.
#[derive(Debug, thiserror::Error)]
pub enum PpoError {
    /// A configuration value, override or file that is not valid (names the key and what was expected).
    #[error("{0}")]
    Config(String),
    /// A condition that does not combine with the head.
    #[error(transparent)]
    Objective(#[from] ObjectiveError),
    /// A network value that is not valid (an activation name, the SIMD level).
    #[error(transparent)]
    Nn(#[from] nn::NnError),
    /// A policy head asked for something its actor outputs cannot give.
    #[error("{0}")]
    Head(String),
    /// A checkpoint file that is not one this trainer wrote or can read.
    #[error("{0}")]
    Checkpoint(String),
    /// A run directory in a state that does not allow the operation.
    #[error("{0}")]
    RunDir(String),
    /// A file operation, with the file it was about.
    #[error("{action}: {error}")]
    Io { action: String, error: std::io::Error },
    /// A worker thread of the update could not start.
    #[error("cannot start the update thread: {0}")]
    Thread(String),
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("TOML: {0}")]
    TomlRead(#[from] toml::de::Error),
    #[error("TOML: {0}")]
    TomlWrite(#[from] toml::ser::Error),
    #[error("safetensors: {0}")]
    SafeTensors(#[from] safetensors::SafeTensorError),
    #[error(transparent)]
    Env(#[from] envs::EnvError),
    #[error(transparent)]
    Artifact(#[from] artifacts::ArtifactError),
    /// Training stopped early on request ([`crate::run_dir::request_stop`], e.g. a signal), after an
    /// iteration and with the resume state written.
    #[error("stopped at step {step} on request, with the resume state written; `bppo train --resume {}` continues", dir.display())]
    Interrupted { dir: std::path::PathBuf, step: u64 },
}

impl PpoError {
    /// An I/O error while `action` ("reading /path/x", ...).
    pub(crate) fn io(action: impl Into<String>) -> impl FnOnce(std::io::Error) -> PpoError {
        let action = action.into();
        move |error| PpoError::Io { action, error }
    }
}

pub type Result<T, E = PpoError> = std::result::Result<T, E>;

/// Errors of combining a condition with a head.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObjectiveError {
    #[error(
        "condition \"executed\" with head \"clip\": clipping is not invertible and H(a) is not defined; use head \"tanh\""
    )]
    ExecutedEntropyOfClip,
    #[error(
        "condition {0:?} with head \"beta\": the mean penalties act on a Gaussian mean; use head \"tanh\" or \"clip\""
    )]
    PenaltyOnBeta(&'static str),
    #[error("executed_samples = {0}: the antithetic estimator needs an even K >= 2")]
    OddSamples(usize),
}
