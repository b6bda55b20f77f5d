//! [`TaskRegistry`]: every bppo task by name, as an [`envs::EnvFactory`].

use envs::{BoundedReach, BuiltinFactory, Env, EnvError, EnvFactory, TaskSpec};

use crate::{DogStand, MyoLegWalk};

/// One line per task for `bppo env list`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TaskInfo {
    pub name: &'static str,
    pub description: &'static str,
    /// Options the task accepts (`--KEY VALUE` on the command line), with their meaning.
    pub options: &'static [(&'static str, &'static str)],
}

/// Every task name bppo knows.
pub fn task_list() -> Vec<TaskInfo> {
    vec![
        TaskInfo {
            name: BoundedReach::NAME,
            description: "pure-Rust bounded reaching task (tests and fast experiments)",
            options: &[],
        },
        TaskInfo { name: DogStand::NAME, description: DogStand::DESCRIPTION, options: &[] },
        TaskInfo { name: MyoLegWalk::NAME, description: MyoLegWalk::DESCRIPTION, options: MyoLegWalk::OPTIONS },
    ]
}

/// The factory for every task: MuJoCo tasks here, pure-Rust ones delegated to
/// [`envs::BuiltinFactory`].
#[derive(Clone, Copy, Debug, Default)]
pub struct TaskRegistry;

impl TaskRegistry {
    pub fn new() -> Self {
        Self
    }
}

impl EnvFactory for TaskRegistry {
    fn make(&self, task: &TaskSpec) -> envs::Result<Box<dyn Env>> {
        match task.name.as_str() {
            DogStand::NAME => Ok(Box::new(DogStand::from_options(&task.options)?)),
            MyoLegWalk::NAME => Ok(Box::new(MyoLegWalk::from_options(&task.options)?)),
            BoundedReach::NAME => BuiltinFactory.make(task),
            name if name.starts_with(gym_bridge::PREFIX) => {
                Ok(Box::new(gym_bridge::GymEnv::new(&name[gym_bridge::PREFIX.len()..], &task.options)?))
            }
            other => {
                let names: Vec<_> = task_list().iter().map(|t| t.name).collect();
                Err(EnvError::UnknownTask {
                    name: other.into(),
                    known: format!("expected one of: {}", names.join(", ")),
                })
            }
        }
    }
}
