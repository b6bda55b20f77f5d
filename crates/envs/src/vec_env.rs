//! A vector of `N` task instances, stepped in one of two ways on `T` threads, the caller among them:
//!
//! * [`VecEnv::step`]: all instances in lock-step, one step at a time ([`crate::crew::Crew::share`]):
//!   each thread takes the next instance not yet taken, so a thread that another job has preempted
//!   holds up no instance but the one it is stepping.
//! * [`VecEnv::run_groups`]: the instances in `T` contiguous groups, and each thread runs a whole
//!   group for as long as its task says (a rollout: many steps with the policy in between), the
//!   threads meeting only when every group is done. This is for callers whose instances do not
//!   depend on each other between steps; a preempted thread then delays only its own group, and a
//!   thread that never starts leaves its group to the others.
//!
//! **Auto-reset, same step.** When instance `i` ends an episode (`terminated` or `truncated`), the
//! observation it ended in is copied to [`VecStep::terminal_obs`] row `i`, the instance is reset at
//! once, and [`VecEnv::obs`] row `i` holds the first observation of the next episode. This is the
//! convention of Gymnasium 0.29's `SyncVectorEnv` (CleanRL; `final_observation` in `info`) and of SB3's
//! `DummyVecEnv` (`terminal_observation` in `info`), so the trainer can implement both:
//! CleanRL treats `terminated || truncated` as done and ignores the terminal observation; SB3 adds
//! `gamma * V(terminal_obs)` to the reward of a truncated (timeout) step.
//!
//! **Determinism.** Each instance only ever touches its own state and its own output row, and
//! episode seeds are a pure function of `(base_seed, env_index, episode_index)`
//! ([`episode_seed`], documented in `docs/seeds.md`); results are bit-identical for any thread count.
//!
//! **Snapshots without serialising physics.** Because `reset` is a pure function of its seed and
//! tasks are deterministic, the state of every instance is determined by its current episode seed and
//! the executed actions applied since that reset. [`VecEnv::snapshot`] stores exactly that (plus
//! episode return and length) and [`VecEnv::restore`] replays it; checkpoints use this to resume a
//! run bit-identically.

use serde::{Deserialize, Serialize};

use crate::crew::Crew;
use crate::error::{EnvError, Result};
use crate::{Env, EnvFactory, EnvSpec, StepOutcome, TaskSpec};

/// The SplitMix64 finaliser (Steele, Lea and Flood 2014), used to derive independent seeds.
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Domain tag of episode-reset seeds ("envreset" in ASCII), so that they never coincide with
/// seeds derived for other streams from the same base seed.
pub const EPISODE_SEED_DOMAIN: u64 = 0x656e_7672_6573_6574;

/// Seed of episode `episode` (0-based) of instance `env_index` in a vector built with `base_seed`:
/// `h0 = splitmix64(base_seed ^ EPISODE_SEED_DOMAIN)`, `h1 = splitmix64(h0 ^ env_index)`,
/// `seed = splitmix64(h1 ^ episode)`.
pub fn episode_seed(base_seed: u64, env_index: usize, episode: u64) -> u64 {
    let h0 = splitmix64(base_seed ^ EPISODE_SEED_DOMAIN);
    let h1 = splitmix64(h0 ^ env_index as u64);
    splitmix64(h1 ^ episode)
}

/// One finished episode, reported by the step that ended it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    pub env_index: usize,
    /// 0-based episode counter of that instance.
    pub episode: u64,
    pub seed: u64,
    /// Undiscounted sum of raw rewards.
    pub episode_return: f64,
    pub length: usize,
    pub terminated: bool,
    pub truncated: bool,
    pub unstable: bool,
}

/// Outputs of one [`VecEnv::step`]; one entry (or row of `obs_dim` values) per instance.
#[derive(Clone, Debug, Default)]
pub struct VecStep {
    pub reward: Vec<f64>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub unstable: Vec<bool>,
    /// Row `i` is the observation episode `i` ended in; valid only where `done(i)`, zeros elsewhere.
    pub terminal_obs: Vec<f64>,
    /// Episodes that ended in this step, in instance order.
    pub finished: Vec<EpisodeSummary>,
}

impl VecStep {
    pub fn done(&self, i: usize) -> bool {
        self.terminated[i] || self.truncated[i]
    }
}

/// What [`VecEnv::restore`] needs to rebuild every instance exactly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VecEnvState {
    pub base_seed: u64,
    /// Current episode index of every instance.
    pub episode: Vec<u64>,
    /// Executed actions since the last reset, per instance, flattened (`length * action_dim`).
    pub actions: Vec<Vec<f64>>,
    pub episode_return: Vec<f64>,
    pub episode_length: Vec<usize>,
}

/// An instance as the threads of one step share it, with the result of its step.
type SlotCell<'a> = std::sync::Mutex<(&'a mut Slot, Option<Result<()>>)>;

struct Slot {
    env: Box<dyn Env>,
    obs: Vec<f64>,
    terminal_obs: Vec<f64>,
    outcome: StepOutcome,
    episode: u64,
    episode_return: f64,
    episode_length: usize,
    /// Executed actions since the last reset (for [`VecEnv::snapshot`]).
    actions: Vec<f64>,
    finished: Option<EpisodeSummary>,
}

impl Slot {
    fn step(&mut self, index: usize, base_seed: u64, action: &[f64]) -> Result<()> {
        self.actions.extend_from_slice(action);
        let out = self.env.step(action, &mut self.obs)?;
        self.outcome = out;
        self.episode_return += out.reward;
        self.episode_length += 1;
        self.finished = None;
        if out.done() {
            self.terminal_obs.copy_from_slice(&self.obs);
            self.finished = Some(EpisodeSummary {
                env_index: index,
                episode: self.episode,
                seed: episode_seed(base_seed, index, self.episode),
                episode_return: self.episode_return,
                length: self.episode_length,
                terminated: out.terminated,
                truncated: out.truncated,
                unstable: out.unstable,
            });
            self.episode += 1;
            self.reset(index, base_seed)?;
        }
        Ok(())
    }

    fn reset(&mut self, index: usize, base_seed: u64) -> Result<()> {
        self.env.reset(episode_seed(base_seed, index, self.episode), &mut self.obs)?;
        self.episode_return = 0.0;
        self.episode_length = 0;
        self.actions.clear();
        Ok(())
    }
}

pub struct VecEnv {
    slots: Vec<Slot>,
    spec: EnvSpec,
    base_seed: u64,
    obs: Vec<f64>,
    crew: Crew,
}

impl VecEnv {
    /// Builds `num_envs` instances of `task` and resets each to episode 0. `threads <= 1` steps them
    /// serially on the calling thread; otherwise on `threads` threads in all, the caller included
    /// (never more than one per instance).
    pub fn new(
        factory: &dyn EnvFactory,
        task: &TaskSpec,
        num_envs: usize,
        base_seed: u64,
        threads: usize,
    ) -> Result<Self> {
        if num_envs == 0 {
            return Err(EnvError::Vector("number of environments = 0: expected at least 1".into()));
        }
        let envs = (0..num_envs).map(|_| factory.make(task)).collect::<Result<Vec<_>>>()?;
        Self::from_envs(envs, base_seed, threads)
    }

    /// Wraps existing instances (all with the same spec) and resets each to episode 0.
    pub fn from_envs(envs: Vec<Box<dyn Env>>, base_seed: u64, threads: usize) -> Result<Self> {
        let spec = envs
            .first()
            .ok_or_else(|| EnvError::Vector("a vector environment needs at least one instance".into()))?
            .spec()
            .clone();
        for e in &envs {
            if e.spec() != &spec {
                return Err(EnvError::Vector(format!(
                    "instances of a vector environment differ in spec: {:?} vs {:?}",
                    e.spec().name,
                    spec.name
                )));
            }
        }
        let crew = Crew::new(threads.clamp(1, envs.len())).map_err(|e| EnvError::Threads(e.to_string()))?;
        let slots = envs
            .into_iter()
            .map(|env| Slot {
                env,
                obs: vec![0.0; spec.obs_dim],
                terminal_obs: vec![0.0; spec.obs_dim],
                outcome: StepOutcome::default(),
                episode: 0,
                episode_return: 0.0,
                episode_length: 0,
                actions: Vec::new(),
                finished: None,
            })
            .collect();
        let mut v = Self { obs: vec![0.0; 0], slots, spec, base_seed, crew };
        for (i, s) in v.slots.iter_mut().enumerate() {
            s.reset(i, base_seed)?;
        }
        v.gather_obs();
        Ok(v)
    }

    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    pub fn num_envs(&self) -> usize {
        self.slots.len()
    }

    pub fn base_seed(&self) -> u64 {
        self.base_seed
    }

    /// Current observations, `num_envs * obs_dim`, row-major.
    pub fn obs(&self) -> &[f64] {
        &self.obs
    }

    fn gather_obs(&mut self) {
        self.obs.clear();
        for s in &self.slots {
            self.obs.extend_from_slice(&s.obs);
        }
    }

    /// Threads in all, the caller included.
    pub fn threads(&self) -> usize {
        self.crew.threads()
    }

    /// Splits the instances into [`VecEnv::threads`] contiguous groups (sizes differing by at most
    /// one, the larger first) and calls `task` once for each group, on whichever thread takes it;
    /// returns when every group is done. Each instance belongs to one group and is touched only by
    /// the call that has it, so what the task computes from its group's instances does not depend
    /// on the thread count, provided that it does not depend on how the instances are grouped. A
    /// panic in any call is re-raised here.
    pub fn run_groups(&mut self, task: &(dyn Fn(&mut EnvGroup<'_>) + Sync)) {
        let (n, groups) = (self.slots.len(), self.crew.threads());
        let (spec, base_seed) = (&self.spec, self.base_seed);
        let mut rest = &mut self.slots[..];
        let mut cells = Vec::with_capacity(groups);
        let mut first = 0;
        for g in 0..groups {
            let len = n / groups + usize::from(g < n % groups);
            let (head, tail) = rest.split_at_mut(len);
            cells.push(std::sync::Mutex::new(EnvGroup { first, slots: head, spec, base_seed }));
            rest = tail;
            first += len;
        }
        let next = std::sync::atomic::AtomicUsize::new(0);
        self.crew.share(&|_| {
            loop {
                let g = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(cell) = cells.get(g) else { break };
                task(&mut cell.lock().unwrap_or_else(|e| e.into_inner()));
            }
        });
        drop(cells);
        self.gather_obs();
    }

    /// Steps every instance with its row of `actions` (`num_envs * action_dim` executed actions,
    /// inside the box) and auto-resets the ones that finished. `out` is overwritten. An error of
    /// an instance (the lowest-numbered one, whatever the thread count) leaves the vector unusable.
    pub fn step(&mut self, actions: &[f64], out: &mut VecStep) -> Result<()> {
        let (n, a_dim, o_dim) = (self.slots.len(), self.spec.action_dim, self.spec.obs_dim);
        assert_eq!(actions.len(), n * a_dim, "actions must be num_envs * action_dim");
        let base_seed = self.base_seed;
        let threads = self.crew.threads();
        let results: Vec<Result<()>> = if threads == 1 {
            self.slots
                .iter_mut()
                .enumerate()
                .map(|(i, s)| s.step(i, base_seed, &actions[i * a_dim..(i + 1) * a_dim]))
                .collect()
        } else {
            // Whichever thread is there takes the next instance: a helper that another job has
            // preempted leaves its instances to the others instead of holding up the step. Each
            // instance sits behind its own lock, taken once per step (never contended), so the
            // shared task can hand out disjoint mutable access.
            let next = std::sync::atomic::AtomicUsize::new(0);
            let cells: Vec<SlotCell<'_>> = self.slots.iter_mut().map(|s| std::sync::Mutex::new((s, None))).collect();
            self.crew.share(&|_| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(cell) = cells.get(i) else { break };
                    let mut guard = cell.lock().unwrap_or_else(|e| e.into_inner());
                    let (slot, result) = &mut *guard;
                    *result = Some(slot.step(i, base_seed, &actions[i * a_dim..(i + 1) * a_dim]));
                }
            });
            cells
                .into_iter()
                .map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner()).1.expect("every instance was stepped"))
                .collect()
        };
        results.into_iter().collect::<Result<()>>()?;
        collect_outcomes(&mut self.slots, o_dim, out);
        self.gather_obs();
        Ok(())
    }

    /// Everything needed to rebuild the current state of every instance (see the module docs).
    pub fn snapshot(&self) -> VecEnvState {
        VecEnvState {
            base_seed: self.base_seed,
            episode: self.slots.iter().map(|s| s.episode).collect(),
            actions: self.slots.iter().map(|s| s.actions.clone()).collect(),
            episode_return: self.slots.iter().map(|s| s.episode_return).collect(),
            episode_length: self.slots.iter().map(|s| s.episode_length).collect(),
        }
    }

    /// Rebuilds the state of [`VecEnv::snapshot`] by resetting each instance with its episode seed and
    /// replaying its actions. Fails if the snapshot does not fit this vector.
    pub fn restore(&mut self, state: &VecEnvState) -> Result<()> {
        let n = self.slots.len();
        let a_dim = self.spec.action_dim;
        if state.episode.len() != n
            || state.actions.len() != n
            || state.episode_return.len() != n
            || state.episode_length.len() != n
        {
            return Err(EnvError::Snapshot(format!(" holds {} instances; this vector has {n}", state.episode.len())));
        }
        for i in 0..n {
            if state.actions[i].len() != state.episode_length[i] * a_dim {
                return Err(EnvError::Snapshot(format!(
                    " of instance {i}: {} action values for {} steps of {a_dim} dimensions",
                    state.actions[i].len(),
                    state.episode_length[i]
                )));
            }
        }
        self.base_seed = state.base_seed;
        let base_seed = self.base_seed;
        for (i, s) in self.slots.iter_mut().enumerate() {
            s.episode = state.episode[i];
            s.reset(i, base_seed)?;
            let mut ret = 0.0;
            for a in state.actions[i].chunks(a_dim) {
                let out = s.env.step(a, &mut s.obs)?;
                ret += out.reward;
                if out.done() {
                    return Err(EnvError::Snapshot(format!(
                        " of instance {i}: the replayed episode ended early (is the task deterministic?)",
                    )));
                }
            }
            s.actions.clone_from(&state.actions[i]);
            s.episode_length = state.episode_length[i];
            s.episode_return = state.episode_return[i];
            if ret.to_bits() != state.episode_return[i].to_bits() {
                return Err(EnvError::Snapshot(format!(
                    " of instance {i}: replayed return {ret} differs from the recorded {} (is the task deterministic?)",
                    state.episode_return[i]
                )));
            }
        }
        self.gather_obs();
        Ok(())
    }
}

/// Writes the outcomes of the last step of `slots` into `out` (row `i` for `slots[i]`).
fn collect_outcomes(slots: &mut [Slot], o_dim: usize, out: &mut VecStep) {
    out.reward.clear();
    out.terminated.clear();
    out.truncated.clear();
    out.unstable.clear();
    out.finished.clear();
    out.terminal_obs.clear();
    out.terminal_obs.resize(slots.len() * o_dim, 0.0);
    for (i, s) in slots.iter_mut().enumerate() {
        out.reward.push(s.outcome.reward);
        out.terminated.push(s.outcome.terminated);
        out.truncated.push(s.outcome.truncated);
        out.unstable.push(s.outcome.unstable);
        if let Some(f) = s.finished.take() {
            out.terminal_obs[i * o_dim..(i + 1) * o_dim].copy_from_slice(&s.terminal_obs);
            out.finished.push(f);
        }
    }
}

/// The instances `first..first + len` of a vector, for one thread ([`VecEnv::run_groups`]).
pub struct EnvGroup<'a> {
    first: usize,
    slots: &'a mut [Slot],
    spec: &'a EnvSpec,
    base_seed: u64,
}

impl EnvGroup<'_> {
    /// The vector's indices of this group's instances.
    pub fn indices(&self) -> std::ops::Range<usize> {
        self.first..self.first + self.slots.len()
    }

    pub fn len(&self) -> usize {
        self.slots.len()
    }

    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Current observation of the group's instance `j` (the vector's `first + j`).
    pub fn obs(&self, j: usize) -> &[f64] {
        &self.slots[j].obs
    }

    /// [`VecEnv::step`] for this group alone, on the calling thread: `actions` and `out` have a row
    /// per instance of the group, and [`EpisodeSummary::env_index`] is the vector's index.
    pub fn step(&mut self, actions: &[f64], out: &mut VecStep) -> Result<()> {
        let (a_dim, o_dim) = (self.spec.action_dim, self.spec.obs_dim);
        assert_eq!(actions.len(), self.slots.len() * a_dim, "actions must be group size * action_dim");
        for (j, s) in self.slots.iter_mut().enumerate() {
            s.step(self.first + j, self.base_seed, &actions[j * a_dim..(j + 1) * a_dim])?;
        }
        collect_outcomes(self.slots, o_dim, out);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{BoundedReach, BuiltinFactory};

    #[test]
    fn groups_step_like_the_whole_vector_for_any_thread_count() {
        let task = TaskSpec::new(BoundedReach::NAME).with("max-steps", 7).with("action-dim", 3);
        let act = |t: usize, i: usize, k: usize| ((t * 15 + i * 3 + k) as f64 * 0.37).sin();
        let mut whole = VecEnv::new(&BuiltinFactory, &task, 5, 11, 1).unwrap();
        let mut out = VecStep::default();
        let mut want = Vec::new();
        for t in 0..30 {
            let actions: Vec<f64> = (0..5).flat_map(|i| (0..3).map(move |k| act(t, i, k))).collect();
            whole.step(&actions, &mut out).unwrap();
            want.push((out.reward.clone(), out.finished.clone()));
        }
        for threads in [1, 2, 3, 8] {
            let mut v = VecEnv::new(&BuiltinFactory, &task, 5, 11, threads).unwrap();
            // Per instance: (step, row in its group, reward, the episode that step ended).
            type Seen = Vec<(usize, usize, f64, Option<EpisodeSummary>)>;
            let got: Vec<std::sync::Mutex<Seen>> = (0..5).map(|_| Default::default()).collect();
            v.run_groups(&|g| {
                let mut out = VecStep::default();
                let idx = g.indices();
                for t in 0..30 {
                    let actions: Vec<f64> = idx.clone().flat_map(|i| (0..3).map(move |k| act(t, i, k))).collect();
                    g.step(&actions, &mut out).unwrap();
                    for (j, i) in idx.clone().enumerate() {
                        let f = out.finished.iter().find(|f| f.env_index == i).cloned();
                        got[i].lock().unwrap().push((t, j, out.reward[j], f));
                    }
                }
            });
            for i in 0..5 {
                for (t, _, r, f) in got[i].lock().unwrap().iter() {
                    assert_eq!(r.to_bits(), want[*t].0[i].to_bits(), "{threads} threads, env {i}, step {t}");
                    assert_eq!(f.as_ref(), want[*t].1.iter().find(|w| w.env_index == i), "{threads} threads");
                }
                assert_eq!(got[i].lock().unwrap().len(), 30);
            }
            assert_eq!(v.obs(), whole.obs(), "{threads} threads: observations after the groups");
        }
    }

    fn run(threads: usize, steps: usize) -> (Vec<f64>, Vec<f64>, Vec<EpisodeSummary>) {
        let task = TaskSpec::new(BoundedReach::NAME).with("max-steps", 7).with("action-dim", 3);
        let mut v = VecEnv::new(&BuiltinFactory, &task, 5, 11, threads).unwrap();
        let mut out = VecStep::default();
        let (mut rewards, mut finished) = (Vec::new(), Vec::new());
        for t in 0..steps {
            let actions: Vec<f64> = (0..15).map(|k| ((t * 15 + k) as f64 * 0.37).sin()).collect();
            v.step(&actions, &mut out).unwrap();
            rewards.extend_from_slice(&out.reward);
            finished.extend(out.finished.iter().cloned());
        }
        (rewards, v.obs().to_vec(), finished)
    }

    #[test]
    fn thread_count_does_not_change_results() {
        let serial = run(1, 30);
        for threads in [2, 3, 8] {
            let par = run(threads, 30);
            assert_eq!(
                serial.0.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                par.0.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
            assert_eq!(serial.1, par.1);
            assert_eq!(serial.2, par.2);
        }
        // 30 steps of 7-step episodes: 4 finished episodes per instance.
        assert_eq!(serial.2.len(), 20);
    }

    #[test]
    fn terminal_observation_is_handed_back_before_reset() {
        let task = TaskSpec::new(BoundedReach::NAME).with("max-steps", 3).with("action-dim", 2);
        let mut v = VecEnv::new(&BuiltinFactory, &task, 2, 5, 1).unwrap();
        let mut reference = BoundedReach::from_options(&task.options).unwrap();
        let mut obs = vec![0.0; 5];
        reference.reset(episode_seed(5, 1, 0), &mut obs);
        assert_eq!(&v.obs()[5..], &obs[..]);
        let mut out = VecStep::default();
        for t in 0..3 {
            v.step(&[0.5, -0.5, 0.5, -0.5], &mut out).unwrap();
            reference.step(&[0.5, -0.5], &mut obs);
            assert_eq!(out.done(1), t == 2);
        }
        assert!(out.truncated[1] && !out.terminated[1]);
        assert_eq!(&out.terminal_obs[5..], &obs[..], "terminal observation");
        reference.reset(episode_seed(5, 1, 1), &mut obs);
        assert_eq!(&v.obs()[5..], &obs[..], "first observation of the next episode");
        assert_eq!(out.finished.len(), 2);
        assert_eq!(out.finished[1].seed, episode_seed(5, 1, 0));
        assert_eq!(out.finished[1].length, 3);
    }

    #[test]
    fn snapshot_and_restore_continue_identically() {
        let task = TaskSpec::new(BoundedReach::NAME).with("max-steps", 9).with("action-dim", 3);
        let mut a = VecEnv::new(&BuiltinFactory, &task, 3, 2, 1).unwrap();
        let mut out = VecStep::default();
        let act = |t: usize| -> Vec<f64> { (0..9).map(|k| ((t * 9 + k) as f64 * 0.71).cos()).collect() };
        for t in 0..13 {
            a.step(&act(t), &mut out).unwrap();
        }
        let snap = a.snapshot();
        let mut b = VecEnv::new(&BuiltinFactory, &task, 3, 99, 2).unwrap();
        b.restore(&snap).unwrap();
        assert_eq!(a.obs(), b.obs());
        let mut out_b = VecStep::default();
        for t in 13..40 {
            a.step(&act(t), &mut out).unwrap();
            b.step(&act(t), &mut out_b).unwrap();
            assert_eq!(out.reward, out_b.reward);
            assert_eq!(out.finished, out_b.finished);
        }
        assert_eq!(a.obs(), b.obs());
        let mut bad = snap.clone();
        bad.actions[0].pop();
        assert!(b.restore(&bad).is_err());
    }
}
