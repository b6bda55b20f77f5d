//! The errors of this crate: task construction and options, vector environments, snapshots.

/// What can go wrong building or restoring environments.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// A task name no factory knows.
    #[error("unknown task {name:?}; {known}")]
    UnknownTask { name: String, known: String },
    /// An option key the task does not take.
    #[error("unknown option {key:?} for task {task}; expected one of {expected:?}")]
    UnknownOption { task: String, key: String, expected: Vec<String> },
    /// An option value outside what the task accepts.
    #[error("option {key} = {value} of task {task}: expected {expected}")]
    BadOption { task: String, key: String, value: String, expected: String },
    /// A vector environment built from an inconsistent or empty set of instances.
    #[error("{0}")]
    Vector(String),
    /// An environment snapshot that does not replay onto this vector.
    #[error("environment snapshot{0}")]
    Snapshot(String),
    /// The threads of a vector environment could not start.
    #[error("starting the environment threads: {0}")]
    Threads(String),
    /// An error of a task implemented in another crate (MuJoCo tasks, bridges).
    #[error(transparent)]
    Task(Box<dyn std::error::Error + Send + Sync>),
}

impl EnvError {
    pub fn bad_option(task: &str, key: &str, value: impl std::fmt::Display, expected: impl Into<String>) -> Self {
        EnvError::BadOption { task: task.into(), key: key.into(), value: value.to_string(), expected: expected.into() }
    }

    pub fn unknown_option(task: &str, key: &str, expected: &[&str]) -> Self {
        EnvError::UnknownOption {
            task: task.into(),
            key: key.into(),
            expected: expected.iter().map(|s| s.to_string()).collect(),
        }
    }

    /// Wraps the error of a task implemented elsewhere.
    pub fn task(e: impl std::error::Error + Send + Sync + 'static) -> Self {
        EnvError::Task(Box::new(e))
    }
}

pub type Result<T, E = EnvError> = std::result::Result<T, E>;
