//! The errors of the canonical evaluator and the audits.

/// What can go wrong evaluating or auditing runs.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// An argument outside what the evaluator or an audit accepts (names it and what was expected).
    #[error("{0}")]
    Input(String),
    /// A run directory or checkpoint that cannot be evaluated (missing, unlisted, altered).
    #[error("{0}")]
    Run(String),
    /// An audit that refuses its input rather than report a misleading number.
    #[error("{0}")]
    Refused(String),
    /// A results file of another schema or layout.
    #[error("{0}")]
    Results(String),
    /// A file operation, with the file it was about.
    #[error("{action}: {error}")]
    Io { action: String, error: std::io::Error },
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error(transparent)]
    Ppo(#[from] ppo::PpoError),
    #[error(transparent)]
    Env(#[from] envs::EnvError),
    #[error(transparent)]
    Geometry(#[from] geometry::GeometryError),
}

impl EvalError {
    /// An I/O error while `action` ("reading /path/x", ...).
    pub(crate) fn io(action: impl Into<String>) -> impl FnOnce(std::io::Error) -> EvalError {
        let action = action.into();
        move |error| EvalError::Io { action, error }
    }
}

pub type Result<T, E = EvalError> = std::result::Result<T, E>;
