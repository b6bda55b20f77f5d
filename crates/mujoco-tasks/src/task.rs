//! [`MujocoTask`]: what `bppo env info` and `bppo env replay` need from any MuJoCo task, so that
//! the command line never branches on task names.

use envs::{Env, EnvError, TaskSpec};

use crate::error::Result;
use crate::{DogStand, MyoLegWalk};

/// A MuJoCo-backed [`Env`] whose simulator state can be read and restored.
pub trait MujocoTask: Env {
    /// `(label, value)` lines describing the model and the task's fixed choices, for `env info`.
    fn describe(&self) -> Vec<(String, String)>;
    fn qpos(&self) -> &[f64];
    fn qvel(&self) -> &[f64];
    fn act(&self) -> &[f64];
    /// Starts an episode from a captured `(qpos, qvel, act)` instead of a seed, writing the first
    /// observation. Tasks whose reset also draws other state (a reference phase) refuse.
    fn reset_to_state(&mut self, qpos: &[f64], qvel: &[f64], act: &[f64], obs: &mut [f64]) -> Result<()>;
    /// Checks a replayed action sequence `[T, action_dim]` (row-major) beyond its shape.
    fn check_actions(&self, actions: &[f64]) -> Result<()> {
        let _ = actions;
        Ok(())
    }
}

/// The MuJoCo task of `spec`, or an error naming the MuJoCo tasks when it is not one.
pub fn make_mujoco_task(spec: &TaskSpec) -> Result<Box<dyn MujocoTask>> {
    match spec.name.as_str() {
        DogStand::NAME => Ok(Box::new(DogStand::from_options(&spec.options)?)),
        MyoLegWalk::NAME => Ok(Box::new(MyoLegWalk::from_options(&spec.options)?)),
        other => Err(EnvError::UnknownTask {
            name: other.into(),
            known: format!(
                "it is not a MuJoCo task; expected {} or {} (their MuJoCo state is recorded)",
                DogStand::NAME,
                MyoLegWalk::NAME
            ),
        }
        .into()),
    }
}
