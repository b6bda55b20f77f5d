//! The raw-physics ceiling of a training run's own trajectories: every dog-stand instance the
//! trainer builds through [`RecordingFactory`] logs its physics state at the start of a slice,
//! its resets and its actions, and [`DogTrajectories::replay_steps_per_second`] then simulates
//! exactly those steps again through a bare `mj_step` loop on a separate `MjData`.
//!
//! A ceiling measured with uniform random actions simulates other states than the policy visits,
//! and the cost of a MuJoCo step depends on the state (contacts, solver iterations), so it can
//! misstate what physics alone costs a training run in either direction. Replaying the run's own
//! steps compares the training iteration with the same physics work and nothing else.

use std::sync::{Arc, Mutex, PoisonError};

use envs::{Env, EnvFactory, EnvSpec, StepOutcome, TaskSpec};
use mujoco_rs::prelude::*;
use mujoco_tasks::{DogStand, TaskRegistry};

use crate::tasks::Timing;

/// The physics state a replay starts from: `mjSTATE_INTEGRATION` (positions, velocities,
/// activations, the solver's warm start, time, ...), so the replay's first step is the training's.
const STATE: u32 = MjtState::mjSTATE_INTEGRATION as u32;

/// What one instance simulated since its log was last taken.
#[derive(Debug, Default)]
struct Trajectory {
    /// The state before the first logged step, when that step continues an episode.
    start: Option<Vec<f64>>,
    /// `(step index, seed)` of each reset, in order.
    resets: Vec<(usize, u64)>,
    /// The executed actions, `ACTION_DIM` per step.
    actions: Vec<f64>,
    steps: usize,
}

/// The logs of every dog-stand instance a [`RecordingFactory`] has built.
#[derive(Debug, Default)]
pub struct DogTrajectories {
    instances: Mutex<Vec<Arc<Mutex<Trajectory>>>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl DogTrajectories {
    /// Control steps logged since the last replay, over all instances.
    pub fn logged_steps(&self) -> usize {
        lock(&self.instances).iter().map(|t| lock(t).steps).sum()
    }

    /// Replays every instance's logged steps (one instance after another, on this thread) through
    /// a bare `mj_step` loop, resets included as [`crate::tasks`]'s raw ceiling does them, clears
    /// the logs, and returns control steps per wall second; `None` when nothing was logged.
    pub fn replay_steps_per_second(&self) -> anyhow::Result<Option<f64>> {
        let taken: Vec<Trajectory> = lock(&self.instances).iter().map(|t| std::mem::take(&mut *lock(t))).collect();
        let steps: usize = taken.iter().map(|t| t.steps).sum();
        if steps == 0 {
            return Ok(None);
        }
        let mut dog = DogStand::new()?;
        let mut data = MjData::new(Box::new(mujoco_tasks::dog_stand::dog_stand_model()?.clone()));
        let mut obs = vec![0.0; DogStand::OBS_DIM];
        let timing = Timing::measure(steps, || {
            for t in &taken {
                replay(t, &mut dog, &mut data, &mut obs)?;
            }
            Ok(())
        })?;
        Ok(Some(timing.steps as f64 / timing.wall_s))
    }
}

/// Simulates one trajectory on `data`.
fn replay(t: &Trajectory, dog: &mut DogStand, data: &mut MjData<Box<MjModel>>, obs: &mut [f64]) -> anyhow::Result<()> {
    if let Some(start) = &t.start {
        data.set_state(start, STATE)?;
    }
    let mut resets = t.resets.iter().peekable();
    let dim = DogStand::ACTION_DIM;
    for (k, action) in t.actions.chunks_exact(dim).enumerate() {
        while let Some(&(_, seed)) = resets.next_if(|r| r.0 == k) {
            dog.reset(seed, obs);
            data.reset();
            data.qpos_mut().copy_from_slice(dog.qpos());
            data.qvel_mut().copy_from_slice(dog.qvel());
            data.act_mut().copy_from_slice(dog.act());
            data.forward();
        }
        data.ctrl_mut().copy_from_slice(action);
        for _ in 0..DogStand::SUBSTEPS {
            data.step();
        }
    }
    Ok(())
}

/// [`TaskRegistry`] whose dog-stand instances log what they simulate into one
/// [`DogTrajectories`]; every other task is built unchanged.
pub struct RecordingFactory {
    pub log: Arc<DogTrajectories>,
}

impl EnvFactory for RecordingFactory {
    fn make(&self, task: &TaskSpec) -> envs::Result<Box<dyn Env>> {
        if task.name != DogStand::NAME {
            return TaskRegistry.make(task);
        }
        let env = DogStand::from_options(&task.options)?;
        let log = Arc::new(Mutex::new(Trajectory::default()));
        lock(&self.log.instances).push(log.clone());
        Ok(Box::new(RecordingDog { env, log }))
    }
}

struct RecordingDog {
    env: DogStand,
    log: Arc<Mutex<Trajectory>>,
}

impl Env for RecordingDog {
    fn spec(&self) -> &EnvSpec {
        Env::spec(&self.env)
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> envs::Result<()> {
        let mut log = lock(&self.log);
        let at = log.steps;
        log.resets.push((at, seed));
        drop(log);
        self.env.reset(seed, obs);
        Ok(())
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> envs::Result<StepOutcome> {
        let mut log = lock(&self.log);
        if log.steps == 0 && log.resets.first().is_none_or(|r| r.0 != 0) {
            log.start = Some(self.env.data().state(STATE).into_vec());
        }
        log.actions.extend_from_slice(action);
        log.steps += 1;
        drop(log);
        Ok(self.env.step(action, obs))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// The replay simulates the states the recorded environment simulated, bit for bit, across
    /// slices that start mid-episode and slices that contain resets.
    #[test]
    fn the_replay_ends_in_the_state_the_environment_reached() {
        let log = Arc::new(DogTrajectories::default());
        let factory = RecordingFactory { log: log.clone() };
        let task = TaskSpec { name: DogStand::NAME.into(), options: Default::default() };
        let mut env = factory.make(&task).unwrap();
        let mut obs = vec![0.0; DogStand::OBS_DIM];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut action = vec![0.0; DogStand::ACTION_DIM];
        let mut dog = DogStand::new().unwrap();
        let mut data = MjData::new(Box::new(mujoco_tasks::dog_stand::dog_stand_model().unwrap().clone()));
        env.reset(11, &mut obs).unwrap();
        // Slice 1 starts with a reset; slice 2 continues that episode, then resets mid-slice.
        for (slice, steps) in [(0, 30), (1, 25)] {
            for k in 0..steps {
                if slice == 1 && k == 10 {
                    env.reset(12, &mut obs).unwrap();
                }
                action.iter_mut().for_each(|a| *a = rng.random::<f64>() * 2.0 - 1.0);
                env.step(&action, &mut obs).unwrap();
            }
            let taken = std::mem::take(&mut *lock(&lock(&log.instances)[0]));
            assert_eq!(taken.steps, steps);
            assert_eq!(taken.start.is_some(), slice == 1);
            replay(&taken, &mut dog, &mut data, &mut obs).unwrap();
            let end = data.state(STATE);
            // The environment's own state, read through a second recording slice's snapshot.
            env.step(&action, &mut obs).unwrap();
            let snapshot = std::mem::take(&mut *lock(&lock(&log.instances)[0])).start.unwrap();
            assert_eq!(end.len(), snapshot.len());
            for (i, (a, b)) in end.iter().zip(&snapshot).enumerate() {
                assert_eq!(a.to_bits(), b.to_bits(), "state component {i} after slice {slice}");
            }
            // That extra step is replayed too, so both sides stay in step.
            data.ctrl_mut().copy_from_slice(&action);
            for _ in 0..DogStand::SUBSTEPS {
                data.step();
            }
        }
    }

    #[test]
    fn other_tasks_are_built_unchanged_and_log_nothing() {
        let log = Arc::new(DogTrajectories::default());
        let factory = RecordingFactory { log: log.clone() };
        let task = TaskSpec { name: envs::BoundedReach::NAME.into(), options: Default::default() };
        let env = factory.make(&task).unwrap();
        assert_eq!(env.spec().obs_dim, TaskRegistry.make(&task).unwrap().spec().obs_dim);
        assert_eq!(log.logged_steps(), 0);
        assert!(log.replay_steps_per_second().unwrap().is_none());
    }
}
