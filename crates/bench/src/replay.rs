//! The raw-physics ceiling of a training run's own trajectories: every dog-stand and myoleg-walk
//! instance the trainer builds through [`RecordingFactory`] logs its physics state at the start of
//! a slice, its resets and the controls it simulated, and
//! [`OwnTrajectories::replay_steps_per_second`] then simulates exactly those steps again through a
//! bare `mj_step` loop on separate `MjData`, on as many threads as the rollout stepped them.
//!
//! A ceiling measured with uniform random actions simulates other states than the policy visits,
//! and the cost of a MuJoCo step depends on the state (contacts, solver iterations), so it can
//! misstate what physics alone costs a training run in either direction. Replaying the run's own
//! steps compares the training iteration with the same physics work and nothing else.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;

use envs::{Env, EnvFactory, EnvSpec, StepOutcome, TaskSpec};
use mujoco_rs::prelude::*;
use mujoco_tasks::myoleg::{Actuation, MuscleDynamics, MyoLegOptions, NUM_MUSCLES};
use mujoco_tasks::{DogStand, MyoLegWalk, TaskRegistry};

/// The physics state a replay starts from: `mjSTATE_INTEGRATION` (positions, velocities,
/// activations, the solver's warm start, time, ...), so the replay's first step is the training's.
const STATE: u32 = MjtState::mjSTATE_INTEGRATION as u32;

/// Which task an instance is, and so how its resets and steps are replayed.
#[derive(Clone, Debug)]
pub(crate) enum Recorded {
    Dog,
    MyoLeg(MyoLegOptions),
}

/// What one instance simulated since its log was last taken.
#[derive(Debug)]
struct Trajectory {
    task: Recorded,
    /// The state before the first logged step, when that step continues an episode.
    start: Option<Vec<f64>>,
    /// `(step index, seed)` of each reset, in order.
    resets: Vec<(usize, u64)>,
    /// The model's `ctrl` of each step, as the task wrote it (`nu` values per step).
    ctrl: Vec<f64>,
    steps: usize,
}

impl Trajectory {
    fn new(task: Recorded) -> Self {
        Self { task, start: None, resets: Vec::new(), ctrl: Vec::new(), steps: 0 }
    }

    fn take(&mut self) -> Self {
        std::mem::replace(self, Self::new(self.task.clone()))
    }
}

/// The logs of every dog-stand and myoleg-walk instance a [`RecordingFactory`] has built, in the
/// order they were built (the vector environment's order).
#[derive(Debug, Default)]
pub struct OwnTrajectories {
    instances: Mutex<Vec<Arc<Mutex<Trajectory>>>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl OwnTrajectories {
    /// Control steps logged since the last replay, over all instances.
    pub fn logged_steps(&self) -> usize {
        lock(&self.instances).iter().map(|t| lock(t).steps).sum()
    }

    /// Replays every instance's logged steps through a bare `mj_step` loop, resets included as
    /// [`crate::tasks`]'s raw ceiling does them, clears the logs, and returns control steps per
    /// wall second; `None` when nothing was logged. The instances are split into `threads`
    /// contiguous groups as the rollout splits its environments (`envs::VecEnv::run_groups`), each
    /// group replayed on a thread of its own.
    pub fn replay_steps_per_second(&self, threads: usize) -> anyhow::Result<Option<f64>> {
        let taken: Vec<Trajectory> = lock(&self.instances).iter().map(|t| lock(t).take()).collect();
        let steps: usize = taken.iter().map(|t| t.steps).sum();
        if steps == 0 {
            return Ok(None);
        }
        let (n, groups) = (taken.len(), threads.clamp(1, taken.len()));
        let mut rest: &[Trajectory] = &taken;
        let mut work = Vec::with_capacity(groups);
        for g in 0..groups {
            let (head, tail) = rest.split_at(n / groups + usize::from(g < n % groups));
            // Built before the clock starts: model and data allocation are not the steps' physics.
            let replayers =
                head.iter().map(|t| Replayer::new(&t.task).map(|r| (r, t))).collect::<anyhow::Result<Vec<_>>>()?;
            work.push(replayers);
            rest = tail;
        }
        let start = Instant::now();
        std::thread::scope(|scope| {
            let handles: Vec<_> = work
                .into_iter()
                .map(|group| {
                    scope.spawn(move || {
                        for (mut r, t) in group {
                            r.replay(t)?;
                        }
                        anyhow::Ok(())
                    })
                })
                .collect();
            handles.into_iter().try_for_each(|h| h.join().map_err(|_| anyhow::anyhow!("a replay thread panicked"))?)
        })?;
        Ok(Some(steps as f64 / start.elapsed().as_secs_f64()))
    }
}

/// A task instance for the resets and a bare `MjData` for the steps.
enum Replayer {
    Dog { dog: Box<DogStand>, data: MjData<Box<MjModel>>, obs: Vec<f64> },
    MyoLeg { walk: Box<MyoLegWalk>, data: MjData<Box<MjModel>>, obs: Vec<f64>, override_act: bool },
}

impl Replayer {
    fn new(task: &Recorded) -> anyhow::Result<Self> {
        Ok(match task {
            Recorded::Dog => Self::Dog {
                dog: Box::new(DogStand::new()?),
                data: MjData::new(Box::new(mujoco_tasks::dog_stand::dog_stand_model()?.clone())),
                obs: vec![0.0; DogStand::OBS_DIM],
            },
            Recorded::MyoLeg(options) => {
                let walk = MyoLegWalk::new(options.clone())?;
                let data = MjData::new(Box::new(walk.model().clone()));
                // As the task steps it: an overridden muscle's activation is its command.
                let override_act =
                    options.actuation == Actuation::Muscle && options.muscle_dynamics == MuscleDynamics::Override;
                Self::MyoLeg { walk: Box::new(walk), data, obs: vec![0.0; mujoco_tasks::myoleg::OBS_DIM], override_act }
            }
        })
    }

    /// Simulates one trajectory.
    fn replay(&mut self, t: &Trajectory) -> anyhow::Result<()> {
        let data = match self {
            Self::Dog { data, .. } | Self::MyoLeg { data, .. } => data,
        };
        if let Some(start) = &t.start {
            data.set_state(start, STATE)?;
        }
        let mut resets = t.resets.iter().peekable();
        let nu = data.ctrl().len();
        for (k, ctrl) in t.ctrl.chunks_exact(nu).enumerate() {
            while let Some(&(_, seed)) = resets.next_if(|r| r.0 == k) {
                self.reset(seed)?;
            }
            self.step(ctrl);
        }
        Ok(())
    }

    fn reset(&mut self, seed: u64) -> anyhow::Result<()> {
        match self {
            Self::Dog { dog, data, obs } => {
                dog.reset(seed, obs);
                data.reset();
                data.qpos_mut().copy_from_slice(dog.qpos());
                data.qvel_mut().copy_from_slice(dog.qvel());
                data.act_mut().copy_from_slice(dog.act());
                data.forward();
            }
            Self::MyoLeg { walk, data, obs, .. } => {
                walk.reset(seed, obs);
                data.set_state(&walk.data().state(STATE), STATE)?;
            }
        }
        Ok(())
    }

    fn step(&mut self, ctrl: &[f64]) {
        match self {
            Self::Dog { data, .. } => {
                data.ctrl_mut().copy_from_slice(ctrl);
                for _ in 0..DogStand::SUBSTEPS {
                    data.step();
                }
            }
            Self::MyoLeg { data, override_act, .. } => {
                data.ctrl_mut().copy_from_slice(ctrl);
                for _ in 0..mujoco_tasks::myoleg::FRAME_SKIP {
                    if *override_act {
                        let cmd: [f64; NUM_MUSCLES] = std::array::from_fn(|i| ctrl[i]);
                        data.act_mut()[..NUM_MUSCLES].copy_from_slice(&cmd);
                    }
                    data.step();
                }
            }
        }
    }
}

/// [`TaskRegistry`] whose dog-stand and myoleg-walk instances log what they simulate into one
/// [`OwnTrajectories`]; every other task is built unchanged.
pub struct RecordingFactory {
    pub log: Arc<OwnTrajectories>,
}

impl EnvFactory for RecordingFactory {
    fn make(&self, task: &TaskSpec) -> envs::Result<Box<dyn Env>> {
        Ok(match task.name.as_str() {
            DogStand::NAME => self.log.record(DogStand::from_options(&task.options)?),
            MyoLegWalk::NAME => self.log.record(MyoLegWalk::from_options(&task.options)?),
            _ => TaskRegistry.make(task)?,
        })
    }
}

impl OwnTrajectories {
    /// `env`, logging what it simulates into these trajectories as the next instance.
    pub(crate) fn record(&self, env: impl RecordedTask + 'static) -> Box<dyn Env> {
        let log = Arc::new(Mutex::new(Trajectory::new(env.recorded())));
        lock(&self.instances).push(log.clone());
        Box::new(Recording { env: Box::new(env), log })
    }
}

/// What the recorder reads from a task beside its [`Env`] methods.
pub(crate) trait RecordedTask: Env {
    fn recorded(&self) -> Recorded;
    fn physics(&self) -> &MjData<&'static MjModel>;
}

impl RecordedTask for DogStand {
    fn recorded(&self) -> Recorded {
        Recorded::Dog
    }
    fn physics(&self) -> &MjData<&'static MjModel> {
        self.data()
    }
}

impl RecordedTask for MyoLegWalk {
    fn recorded(&self) -> Recorded {
        Recorded::MyoLeg(self.options().clone())
    }
    fn physics(&self) -> &MjData<&'static MjModel> {
        self.data()
    }
}

struct Recording {
    env: Box<dyn RecordedTask>,
    log: Arc<Mutex<Trajectory>>,
}

impl Env for Recording {
    fn spec(&self) -> &EnvSpec {
        self.env.spec()
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> envs::Result<()> {
        let mut log = lock(&self.log);
        let at = log.steps;
        log.resets.push((at, seed));
        drop(log);
        self.env.reset(seed, obs)
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> envs::Result<StepOutcome> {
        let mut log = lock(&self.log);
        if log.steps == 0 && log.resets.first().is_none_or(|r| r.0 != 0) {
            log.start = Some(self.env.physics().state(STATE).into_vec());
        }
        let out = self.env.step(action, obs);
        log.ctrl.extend_from_slice(self.env.physics().ctrl());
        log.steps += 1;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// The replay simulates the states the recorded environment simulated, bit for bit, across
    /// slices that start mid-episode and slices that contain resets.
    fn replay_ends_in_the_state_the_environment_reached(task: TaskSpec, low: f64) {
        let log = Arc::new(OwnTrajectories::default());
        let factory = RecordingFactory { log: log.clone() };
        let mut env = factory.make(&task).unwrap();
        let (obs_dim, dim) = (env.spec().obs_dim, env.spec().action_dim);
        let mut obs = vec![0.0; obs_dim];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut action = vec![0.0; dim];
        let recorded = lock(&lock(&log.instances)[0]).task.clone();
        let mut replayer = Replayer::new(&recorded).unwrap();
        let take = || lock(&lock(&log.instances)[0]).take();
        env.reset(11, &mut obs).unwrap();
        // Slice 1 starts with a reset; slice 2 continues that episode, then resets mid-slice.
        for (slice, steps) in [(0, 30), (1, 25)] {
            for k in 0..steps {
                if slice == 1 && k == 10 {
                    env.reset(12, &mut obs).unwrap();
                }
                action.iter_mut().for_each(|a| *a = low + (1.0 - low) * rng.random::<f64>());
                env.step(&action, &mut obs).unwrap();
            }
            let taken = take();
            assert_eq!(taken.steps, steps);
            assert_eq!(taken.start.is_some(), slice == 1);
            replayer.replay(&taken).unwrap();
            let end = match &replayer {
                Replayer::Dog { data, .. } | Replayer::MyoLeg { data, .. } => data.state(STATE),
            };
            // The environment's own state, read through a second recording slice's snapshot.
            env.step(&action, &mut obs).unwrap();
            let extra = take();
            let snapshot = extra.start.as_ref().unwrap();
            assert_eq!(end.len(), snapshot.len());
            for (i, (a, b)) in end.iter().zip(snapshot).enumerate() {
                assert_eq!(a.to_bits(), b.to_bits(), "{}: state component {i} after slice {slice}", task.name);
            }
            // That extra step is replayed too, so both sides stay in step.
            replayer.replay(&extra).unwrap();
        }
    }

    #[test]
    fn a_dog_stand_replay_ends_in_the_state_the_environment_reached() {
        replay_ends_in_the_state_the_environment_reached(TaskSpec::new(DogStand::NAME), -1.0);
    }

    #[test]
    fn a_myoleg_replay_ends_in_the_state_the_environment_reached() {
        replay_ends_in_the_state_the_environment_reached(TaskSpec::new(MyoLegWalk::NAME), 0.0);
        replay_ends_in_the_state_the_environment_reached(
            TaskSpec::new(MyoLegWalk::NAME).with("muscle-dynamics", "override"),
            0.0,
        );
        replay_ends_in_the_state_the_environment_reached(
            TaskSpec::new(MyoLegWalk::NAME).with("actuation", "motor"),
            -1.0,
        );
    }

    /// Every logged step is replayed once, whatever the number of threads.
    #[test]
    fn each_thread_count_replays_every_logged_step() {
        for threads in [1, 2, 3, 8] {
            let log = Arc::new(OwnTrajectories::default());
            let factory = RecordingFactory { log: log.clone() };
            let task = TaskSpec::new(DogStand::NAME);
            let mut envs: Vec<_> = (0..3).map(|_| factory.make(&task).unwrap()).collect();
            let mut obs = vec![0.0; DogStand::OBS_DIM];
            for (i, env) in envs.iter_mut().enumerate() {
                env.reset(i as u64, &mut obs).unwrap();
                for _ in 0..5 + i {
                    env.step(&[0.1; DogStand::ACTION_DIM], &mut obs).unwrap();
                }
            }
            assert_eq!(log.logged_steps(), 18);
            assert!(log.replay_steps_per_second(threads).unwrap().is_some());
            assert_eq!(log.logged_steps(), 0, "the replay takes the logs ({threads} threads)");
        }
    }

    #[test]
    fn other_tasks_are_built_unchanged_and_log_nothing() {
        let log = Arc::new(OwnTrajectories::default());
        let factory = RecordingFactory { log: log.clone() };
        let task = TaskSpec { name: envs::BoundedReach::NAME.into(), options: Default::default() };
        let env = factory.make(&task).unwrap();
        assert_eq!(env.spec().obs_dim, TaskRegistry.make(&task).unwrap().spec().obs_dim);
        assert_eq!(log.logged_steps(), 0);
        assert!(log.replay_steps_per_second(2).unwrap().is_none());
    }
}
