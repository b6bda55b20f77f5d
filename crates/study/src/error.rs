//! The errors of studies: specs and plans, study directories, executors, reports.

/// What can go wrong planning, running or reporting a study.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// A study spec or plan that is not valid (names the field and what was expected).
    #[error("{0}")]
    Spec(String),
    /// A study directory in a state that does not allow the operation.
    #[error("{0}")]
    Dir(String),
    /// A job that failed, did not finish, or whose recorded outputs changed.
    #[error("{0}")]
    Job(String),
    /// A training job that stopped on request (a signal) with its resume state written; it
    /// continues when run again.
    #[error("{0}")]
    Interrupted(String),
    /// The Slurm executor (sbatch, job lists).
    #[error("{0}")]
    Slurm(String),
    /// Reading results or drawing the report.
    #[error("{0}")]
    Report(String),
    /// A file operation, with the file it was about.
    #[error("{action}: {error}")]
    Io { action: String, error: std::io::Error },
    /// Writing into an in-memory report buffer.
    #[error("formatting: {0}")]
    Fmt(#[from] std::fmt::Error),
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("TOML: {0}")]
    TomlRead(#[from] toml::de::Error),
    #[error("TOML: {0}")]
    TomlWrite(#[from] toml::ser::Error),
    #[error(transparent)]
    Ppo(#[from] ppo::PpoError),
    #[error(transparent)]
    Eval(#[from] eval::EvalError),
    #[error(transparent)]
    Env(#[from] envs::EnvError),
    #[error(transparent)]
    Artifact(#[from] artifacts::ArtifactError),
}

impl StudyError {
    /// An I/O error while `action` ("reading /path/x", ...).
    pub(crate) fn io(action: impl Into<String>) -> impl FnOnce(std::io::Error) -> StudyError {
        let action = action.into();
        move |error| StudyError::Io { action, error }
    }
}

pub type Result<T, E = StudyError> = std::result::Result<T, E>;
