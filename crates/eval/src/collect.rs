//! Episodes of a frozen policy under the paired seed convention.
//!
//! Episodes are independent (each builds its own task instance and draws from its own noise
//! stream), so they run in parallel on the rayon pool and are gathered in episode order: the
//! result does not depend on the thread count. An episode record keeps only the arrays its caller
//! asks for ([`Record`]): on Dog-Stand a full record is about 2.7 kB per step, most of it the raw
//! observation, and the canonical evaluator needs none of that.

use crate::error::{EvalError, Result};
use envs::{Env, EnvFactory, EnvSpec, TaskSpec};
use ppo::head::ClipCounts;
use ppo::policy::PolicyEval;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::sync::Mutex;

use crate::protocol::{Stream, noise_rng, reset_seed};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Latent samples `u = mu + sigma * eps` (or Beta draws) from the episode's noise stream.
    Stochastic,
    /// The deterministic action `f(mu)` (Beta: the mean).
    Deterministic,
}

/// Which per-step arrays an episode record keeps; the others stay empty.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Record {
    pub raw_obs: bool,
    pub actor_out: bool,
    pub samples: bool,
    pub y: bool,
}

impl Record {
    /// Everything (tests of the seed convention compare every array).
    pub const ALL: Record = Record { raw_obs: true, actor_out: true, samples: true, y: true };
    /// What the canonical evaluator reads off stochastic episodes: the actor outputs (four cells,
    /// exact |mu| quantiles) and the executed actions (occupancy, temporal metrics).
    pub const CANONICAL_STOCHASTIC: Record = Record { raw_obs: false, actor_out: true, samples: false, y: true };
    /// What it reads off deterministic episodes.
    pub const ACTIONS: Record = Record { raw_obs: false, actor_out: false, samples: false, y: true };
    /// What a common-state donor gives: its raw observations.
    pub const DONOR: Record = Record { raw_obs: true, actor_out: false, samples: false, y: false };
}

/// One episode's record; arrays its [`Record`] did not ask for are empty.
#[derive(Clone, Debug, Default)]
pub struct Episode {
    /// Raw observations at which actions were taken, `T x obs_dim`.
    pub raw_obs: Vec<f64>,
    /// Actor outputs at those observations, `T x actor_outputs`.
    pub actor_out: Vec<f64>,
    /// Stored samples (latent `u`, or Beta `x`), `T x d`; empty in deterministic episodes. Kept so
    /// that the pairing of noise draws across policies is checkable (`(u - mu) / sigma`).
    pub samples: Vec<f64>,
    /// Executed actions in the normalized coordinate y = 2 (a - lo) / (hi - lo) - 1, `T x d`.
    pub y: Vec<f64>,
    pub ret: f64,
    pub len: usize,
    pub clip: ClipCounts,
    pub unstable: bool,
}

/// Several episodes with the same policy, seed and stream, in episode order.
#[derive(Clone, Debug, Default)]
pub struct Collected {
    pub episodes: Vec<Episode>,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub actor_width: usize,
}

impl Collected {
    pub fn n_states(&self) -> usize {
        self.episodes.iter().map(|e| e.len).sum()
    }
    pub fn actor_out(&self) -> Vec<f64> {
        self.episodes.iter().flat_map(|e| e.actor_out.iter().copied()).collect()
    }
    pub fn raw_obs(&self) -> Vec<f64> {
        self.episodes.iter().flat_map(|e| e.raw_obs.iter().copied()).collect()
    }
    /// The actor outputs of every episode in order, freeing each episode's copy as it is moved.
    pub fn take_actor_out(&mut self) -> Vec<f64> {
        concat_taking(&mut self.episodes, |e| &mut e.actor_out)
    }
    /// The raw observations of every episode in order, freeing each episode's copy as it is moved.
    pub fn take_raw_obs(&mut self) -> Vec<f64> {
        concat_taking(&mut self.episodes, |e| &mut e.raw_obs)
    }
    pub fn returns(&self) -> Vec<f64> {
        self.episodes.iter().map(|e| e.ret).collect()
    }
    pub fn clip(&self) -> ClipCounts {
        let mut c = ClipCounts::default();
        for e in &self.episodes {
            c.latent_components += e.clip.latent_components;
            c.latent_steps += e.clip.latent_steps;
            c.beta_edge_clamps += e.clip.beta_edge_clamps;
        }
        c
    }
}

fn concat_taking(episodes: &mut [Episode], field: impl Fn(&mut Episode) -> &mut Vec<f64>) -> Vec<f64> {
    let total = episodes.iter_mut().map(|e| field(e).len()).sum();
    let mut out = Vec::with_capacity(total);
    for e in episodes {
        out.extend_from_slice(&std::mem::take(field(e)));
    }
    out
}

/// Runs `episodes` episodes (indices `0..episodes` of `stream`) of `policy` on `task`, keeping
/// the arrays `record` names.
///
/// Each rayon worker takes a task instance from a shared pool (building one when the pool is
/// empty) and returns it after its episode (building a MuJoCo task costs about as much as a few
/// hundred control steps). This cannot change any number: `Env::reset(seed)` puts the task in a
/// state that is a pure function of the seed (the contract the trainer's resume relies on too),
/// and the tests check that results do not depend on the thread count, i.e. on which episodes
/// shared an instance.
#[allow(clippy::too_many_arguments)]
pub fn collect(
    policy: &dyn PolicyEval,
    factory: &dyn EnvFactory,
    task: &TaskSpec,
    eval_seed: u64,
    stream: Stream,
    episodes: usize,
    mode: Mode,
    record: Record,
) -> Result<Collected> {
    collect_folding(policy, factory, task, eval_seed, stream, episodes, mode, record, &mut |_| Ok(()))
}

/// [`collect`], handing each episode's record to `fold` in episode order as soon as its chunk of
/// episodes has run (a few per thread at a time); what `fold` leaves in a record is kept. A fold
/// that takes an array out of each record keeps the memory for it bounded by one chunk, whatever
/// the episode count.
#[allow(clippy::too_many_arguments)]
pub fn collect_folding(
    policy: &dyn PolicyEval,
    factory: &dyn EnvFactory,
    task: &TaskSpec,
    eval_seed: u64,
    stream: Stream,
    episodes: usize,
    mode: Mode,
    record: Record,
    fold: &mut dyn FnMut(&mut Episode) -> Result<()>,
) -> Result<Collected> {
    if episodes == 0 {
        return Err(EvalError::Input("episodes = 0: expected at least one episode".into()));
    }
    let chunk = 4 * rayon::current_num_threads().max(1);
    let pool: Mutex<Vec<Box<dyn Env>>> = Mutex::new(Vec::new());
    let mut eps = Vec::with_capacity(episodes);
    for start in (0..episodes).step_by(chunk) {
        let end = (start + chunk).min(episodes);
        let ran: Vec<Episode> = (start as u64..end as u64)
            .into_par_iter()
            .map(|i| {
                let taken = pool.lock().expect("no thread panics holding the pool").pop();
                let mut env = match taken {
                    Some(env) => env,
                    None => factory.make(task)?,
                };
                let episode = run_episode_on(env.as_mut(), policy, eval_seed, stream, i, mode, record);
                pool.lock().expect("no thread panics holding the pool").push(env);
                episode
            })
            .collect::<Result<_>>()?;
        for mut e in ran {
            fold(&mut e)?;
            eps.push(e);
        }
    }
    Ok(Collected {
        episodes: eps,
        obs_dim: policy.obs_dim(),
        action_dim: policy.action_dim(),
        actor_width: policy.head().actor_outputs(),
    })
}

/// Episode `index` on a fresh task instance.
pub fn run_episode(
    policy: &dyn PolicyEval,
    factory: &dyn EnvFactory,
    task: &TaskSpec,
    eval_seed: u64,
    stream: Stream,
    index: u64,
    mode: Mode,
    record: Record,
) -> Result<Episode> {
    let mut env = factory.make(task)?;
    run_episode_on(env.as_mut(), policy, eval_seed, stream, index, mode, record)
}

/// An executed action component `a` of the box `[lo, hi]` in the normalized coordinate
/// y = 2 (a - lo) / (hi - lo) - 1, where every near-boundary threshold is read.
pub fn normalized_action(a: f64, lo: f64, hi: f64) -> f64 {
    2.0 * (a - lo) / (hi - lo) - 1.0
}

/// The most steps an episode's arrays are reserved for up front (Dog-Stand's 1000; longer
/// episodes grow them).
const RESERVE_STEPS: usize = 1000;

/// Episode `index` on `env` (whatever it did before: the reset determines the episode).
pub fn run_episode_on(
    env: &mut dyn Env,
    policy: &dyn PolicyEval,
    eval_seed: u64,
    stream: Stream,
    index: u64,
    mode: Mode,
    record: Record,
) -> Result<Episode> {
    let mut run = EpisodeRun::start(env, policy, eval_seed, stream, index, mode, record)?;
    loop {
        let out = policy.actor_outputs_raw(run.obs(), 1);
        if run.step(env, &out)? {
            return Ok(run.finish());
        }
    }
}

/// One episode in progress: its reset, noise stream and record. [`EpisodeRun::step`] takes the
/// policy's actor outputs at [`EpisodeRun::obs`], so one episode at a time ([`run_episode_on`])
/// and many side by side ([`collect_side_by_side`]) run the same steps.
pub struct EpisodeRun<'p> {
    policy: &'p dyn PolicyEval,
    spec: EnvSpec,
    mode: Mode,
    record: Record,
    keep_samples: bool,
    gsde: bool,
    obs: Vec<f64>,
    norm: Vec<f64>,
    noise: Vec<f64>,
    sample: Vec<f64>,
    action: Vec<f64>,
    rng: ChaCha8Rng,
    t: usize,
    ep: Episode,
    done: bool,
}

impl<'p> EpisodeRun<'p> {
    /// Resets `env` for episode `index` of `stream`.
    pub fn start(
        env: &mut dyn Env,
        policy: &'p dyn PolicyEval,
        eval_seed: u64,
        stream: Stream,
        index: u64,
        mode: Mode,
        record: Record,
    ) -> Result<Self> {
        let spec = env.spec().clone();
        if spec.obs_dim != policy.obs_dim() || spec.action_dim != policy.action_dim() {
            return Err(EvalError::Input(format!(
                "task {} has obs/action dims {}/{} but the policy expects {}/{}",
                spec.name,
                spec.obs_dim,
                spec.action_dim,
                policy.obs_dim(),
                policy.action_dim()
            )));
        }
        let d = spec.action_dim;
        let mut obs = vec![0.0; spec.obs_dim];
        env.reset(reset_seed(eval_seed, stream, index), &mut obs)?;
        let mut ep = Episode::default();
        // Full-length episodes are the common case; reserving avoids regrowing (and re-faulting)
        // the arrays, which otherwise shows up as ~10% kernel time on Dog-Stand. A task without a
        // time limit (`usize::MAX`, e.g. dm_control through Shimmy, which truncates by itself)
        // reserves for the longest native episode only.
        let t = spec.max_episode_steps.clamp(1, RESERVE_STEPS);
        let keep_samples = record.samples && mode == Mode::Stochastic;
        if record.raw_obs {
            ep.raw_obs.reserve_exact(t * spec.obs_dim);
        }
        if record.actor_out {
            ep.actor_out.reserve_exact(t * policy.head().actor_outputs());
        }
        if record.y {
            ep.y.reserve_exact(t * d);
        }
        if keep_samples {
            ep.samples.reserve_exact(t * d);
        }
        Ok(Self {
            policy,
            mode,
            record,
            keep_samples,
            gsde: policy.head().gsde.is_some(),
            norm: vec![0.0; spec.obs_dim],
            obs,
            noise: Vec::new(),
            sample: vec![0.0; d],
            action: vec![0.0; d],
            rng: noise_rng(eval_seed, stream, index),
            t: 0,
            ep,
            done: false,
            spec,
        })
    }

    /// The raw observation the next action is taken at.
    pub fn obs(&self) -> &[f64] {
        &self.obs
    }

    pub fn is_done(&self) -> bool {
        self.done
    }

    /// One step on `env` (the environment the episode was started on) with the policy's actor
    /// outputs `out` at [`EpisodeRun::obs`]; true when the episode is over (the task ended it, or
    /// its step limit was reached).
    pub fn step(&mut self, env: &mut dyn Env, out: &[f64]) -> Result<bool> {
        let (policy, ep, d) = (self.policy, &mut self.ep, self.spec.action_dim);
        if self.record.raw_obs {
            ep.raw_obs.extend_from_slice(&self.obs);
        }
        if self.record.actor_out {
            ep.actor_out.extend_from_slice(out);
        }
        match self.mode {
            Mode::Stochastic => {
                if self.gsde {
                    policy.normalize_obs(&self.obs, &mut self.norm);
                }
                policy.sample_step(
                    &self.norm,
                    out,
                    self.t,
                    &mut self.noise,
                    &mut self.rng,
                    &mut self.sample,
                    &mut ep.clip,
                )?;
                policy.execute(&self.sample, &mut self.action, &mut ep.clip);
                if self.keep_samples {
                    ep.samples.extend_from_slice(&self.sample);
                }
            }
            Mode::Deterministic => policy.deterministic_action(out, &mut self.action)?,
        }
        if self.record.y {
            for i in 0..d {
                ep.y.push(normalized_action(self.action[i], self.spec.action_low[i], self.spec.action_high[i]));
            }
        }
        let o = env.step(&self.action, &mut self.obs)?;
        ep.ret += o.reward;
        ep.len += 1;
        if o.unstable {
            ep.unstable = true;
        }
        self.t += 1;
        self.done = o.done() || self.t >= self.spec.max_episode_steps.max(1);
        Ok(self.done)
    }

    /// The episode's record.
    pub fn finish(mut self) -> Episode {
        // Episodes that end early give back what was reserved for a full-length one.
        for v in [&mut self.ep.raw_obs, &mut self.ep.actor_out, &mut self.ep.y, &mut self.ep.samples] {
            v.shrink_to_fit();
        }
        self.ep
    }
}

/// Episodes `0..episodes` of `stream` for each `(mode, record)` group, all side by side on their
/// own task instances: the policy is called once per step on the observations of every episode
/// still running (one row each, groups in order, episodes in order within a group), and the
/// instances step in parallel on the rayon pool. Each episode is the one [`run_episode_on`] runs
/// (the same reset, noise stream and steps), so the records equal [`collect`]'s wherever the
/// policy gives a state the same outputs in a batch as alone. Returns one [`Collected`] per
/// group.
pub fn collect_side_by_side(
    policy: &dyn PolicyEval,
    factory: &dyn EnvFactory,
    task: &TaskSpec,
    eval_seed: u64,
    stream: Stream,
    episodes: usize,
    groups: &[(Mode, Record)],
) -> Result<Vec<Collected>> {
    if episodes == 0 {
        return Err(EvalError::Input("episodes = 0: expected at least one episode".into()));
    }
    let mut lanes = Vec::with_capacity(groups.len() * episodes);
    for &(mode, record) in groups {
        for i in 0..episodes as u64 {
            let mut env = factory.make(task)?;
            let run = EpisodeRun::start(env.as_mut(), policy, eval_seed, stream, i, mode, record)?;
            lanes.push((run, env));
        }
    }
    let w = policy.head().actor_outputs();
    let mut obs = Vec::new();
    let mut row = vec![0; lanes.len()];
    loop {
        obs.clear();
        let mut k = 0;
        for (l, (run, _)) in lanes.iter().enumerate() {
            if !run.is_done() {
                obs.extend_from_slice(run.obs());
                row[l] = k;
                k += 1;
            }
        }
        if k == 0 {
            break;
        }
        let out = policy.actor_outputs_raw(&obs, k);
        lanes
            .par_iter_mut()
            .enumerate()
            .filter(|(_, (run, _))| !run.is_done())
            .try_for_each(|(l, (run, env))| run.step(env.as_mut(), &out[row[l] * w..(row[l] + 1) * w]).map(|_| ()))?;
    }
    let mut lanes = lanes.into_iter();
    Ok(groups
        .iter()
        .map(|_| Collected {
            episodes: lanes.by_ref().take(episodes).map(|(run, _)| run.finish()).collect(),
            obs_dim: policy.obs_dim(),
            action_dim: policy.action_dim(),
            actor_width: w,
        })
        .collect())
}
