//! bppo tasks on the MuJoCo C library (through `mujoco-rs`, linked against the pinned
//! `mujoco==3.17.0` wheel's libmujoco), and [`TaskRegistry`], the [`envs::EnvFactory`] that knows
//! every task name.
//!
//! Models are read from the installed Python wheels ([`assets`]), never from files in this
//! repository.

pub mod assets;
pub mod dog_stand;
pub mod error;
pub mod model_cache;
pub mod myoleg;
mod physics;
pub mod registry;
pub mod task;
pub mod tolerance;

pub use dog_stand::DogStand;
pub use error::TaskError;
pub use myoleg::MyoLegWalk;
pub use registry::{TaskInfo, TaskRegistry, task_list};
pub use task::{MujocoTask, make_mujoco_task};
