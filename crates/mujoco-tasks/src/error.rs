//! The errors of the MuJoCo tasks: model files from the installed wheels, model structure,
//! the gait reference, and states or actions handed in from outside.

use std::path::PathBuf;

/// What can go wrong building or driving a MuJoCo task.
#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    /// The installed Python packages that hold the model files are missing or incomplete.
    #[error("{0}")]
    Assets(String),
    /// A file of an installed package could not be read.
    #[error("reading {}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    /// A model without the structure the task is written for, or one MuJoCo refused.
    #[error("{0}")]
    Model(String),
    /// The gait reference table of the MyoLeg task.
    #[error("{0}")]
    Reference(String),
    /// A state or action sequence from outside (replay, parity checks) that does not fit the task.
    #[error("{0}")]
    Input(String),
    /// Task names and options.
    #[error(transparent)]
    Env(#[from] envs::EnvError),
}

impl From<mujoco_rs::error::MjEditError> for TaskError {
    fn from(e: mujoco_rs::error::MjEditError) -> Self {
        TaskError::Model(format!("editing the model specification: {e}"))
    }
}

impl TaskError {
    pub(crate) fn io(path: impl Into<PathBuf>, error: std::io::Error) -> Self {
        TaskError::Io { path: path.into(), error }
    }
}

impl From<TaskError> for envs::EnvError {
    fn from(e: TaskError) -> Self {
        match e {
            TaskError::Env(e) => e,
            other => envs::EnvError::task(other),
        }
    }
}

pub type Result<T, E = TaskError> = std::result::Result<T, E>;
