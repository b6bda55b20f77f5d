//! Throughput of dog-stand, measured in one run against baselines (`bppo env bench`,
//! `cargo bench -p mujoco-tasks`): the raw-physics ceiling (a bare `mj_step` loop on the same
//! model), the native task through [`envs::Env`], `envs::VecEnv` with 1 and 2 instances, and
//! dm_control's Python environment through Gymnasium + Shimmy (the paper's external replication).
//!
//! Rates are control steps (3 physics steps each) per wall-clock second and per CPU second of the
//! measuring process; the CPU-time rate is what other processes' load on a shared machine does
//! not distort. Variants are interleaved and every one simulates the same reset states and actions
//! (except the second instance of the 2-env vector, and dm_control, whose reset stream is numpy's).

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use envs::vec_env::{VecStep, episode_seed};
use envs::{TaskSpec, VecEnv};
use rand::{RngExt, SeedableRng};

use mujoco_tasks::{DogStand, TaskRegistry};

pub struct BenchSettings {
    /// Control steps per measurement.
    pub steps: usize,
    /// Measurements per variant; medians are reported.
    pub repeats: usize,
    /// Interpreter with dm_control; `None` skips the Python baseline.
    pub python: Option<PathBuf>,
}

/// Wall-clock and CPU time of one measurement.
#[derive(Clone, Copy, Debug)]
pub struct Timing {
    pub steps: usize,
    pub wall_s: f64,
    pub cpu_s: f64,
}

impl Timing {
    pub fn measure(steps: usize, run: impl FnOnce() -> anyhow::Result<()>) -> anyhow::Result<Self> {
        let (wall, cpu) = (Instant::now(), process_cpu_seconds());
        run()?;
        Ok(Self { steps, wall_s: wall.elapsed().as_secs_f64(), cpu_s: process_cpu_seconds() - cpu })
    }
}

/// CPU seconds (user + system) used so far by this process, every thread it has had included.
pub fn process_cpu_seconds() -> f64 {
    // getrusage counts every thread the process has had, including pools that have already
    // exited (a training run's env-stepping and update threads end with the run).
    let mut usage = std::mem::MaybeUninit::<libc::rusage>::zeroed();
    // SAFETY: `usage` is a valid, writable rusage; RUSAGE_SELF needs nothing else.
    let usage = unsafe {
        if libc::getrusage(libc::RUSAGE_SELF, usage.as_mut_ptr()) != 0 {
            return 0.0;
        }
        usage.assume_init()
    };
    let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    seconds(usage.ru_utime) + seconds(usage.ru_stime)
}

/// The upper median (the middle value, the higher of the two middle ones for an even count).
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The measured variants, in report order.
pub struct BenchReport {
    pub settings_steps: usize,
    pub repeats: usize,
    pub variants: Vec<(&'static str, Vec<Timing>)>,
}

impl BenchReport {
    pub fn wall_rate(&self, i: usize) -> f64 {
        median(self.variants[i].1.iter().map(|t| t.steps as f64 / t.wall_s).collect())
    }

    pub fn cpu_rate(&self, i: usize) -> f64 {
        median(self.variants[i].1.iter().map(|t| t.steps as f64 / t.cpu_s).collect())
    }
}

impl fmt::Display for BenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "dog-stand control steps (3 physics steps each), {} steps x {} repeats, medians; per wall second and per CPU second:",
            self.settings_steps, self.repeats
        )?;
        writeln!(f, "{:<42} {:>10} {:>8} {:>10} {:>8}", "variant", "wall st/s", "/ceil", "CPU st/s", "/ceil")?;
        let (w0, c0) = (self.wall_rate(0), self.cpu_rate(0));
        for (i, (name, _)) in self.variants.iter().enumerate() {
            let (w, c) = (self.wall_rate(i), self.cpu_rate(i));
            writeln!(f, "{name:<42} {w:>10.1} {:>8.3} {c:>10.1} {:>8.3}", w / w0, c / c0)?;
        }
        Ok(())
    }
}

/// Episode `k`'s reset seed for the single-instance variants: the one `VecEnv` (base seed 0) gives
/// its instance 0, so raw, native and 1-env runs simulate the same states.
fn vec_seed(episode: u64) -> u64 {
    episode_seed(0, 0, episode)
}

/// Uniform actions in [-1, 1] from a fixed seed, shared by every variant.
fn bench_actions(steps: usize) -> Vec<f64> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xBE4C);
    (0..steps * DogStand::ACTION_DIM).map(|_| rng.random::<f64>() * 2.0 - 1.0).collect()
}

fn bench_raw(steps: usize, actions: &[f64]) -> anyhow::Result<Timing> {
    use mujoco_rs::prelude::*;
    let mut dog = DogStand::new()?;
    let mut data = MjData::new(Box::new(mujoco_tasks::dog_stand::dog_stand_model()?.clone()));
    let mut obs = vec![0.0; DogStand::OBS_DIM];
    Timing::measure(steps, || {
        let mut episode = 0u64;
        for t in 0..steps {
            if t % DogStand::MAX_EPISODE_STEPS == 0 {
                dog.reset(vec_seed(episode), &mut obs);
                episode += 1;
                data.reset();
                data.qpos_mut().copy_from_slice(dog.qpos());
                data.qvel_mut().copy_from_slice(dog.qvel());
                data.act_mut().copy_from_slice(dog.act());
                data.forward();
            }
            data.ctrl_mut().copy_from_slice(&actions[t * DogStand::ACTION_DIM..(t + 1) * DogStand::ACTION_DIM]);
            for _ in 0..DogStand::SUBSTEPS {
                data.step();
            }
        }
        Ok(())
    })
}

fn bench_native(steps: usize, actions: &[f64]) -> anyhow::Result<Timing> {
    let mut env = DogStand::new()?;
    let mut obs = vec![0.0; DogStand::OBS_DIM];
    Timing::measure(steps, || {
        let mut episode = 0u64;
        env.reset(vec_seed(episode), &mut obs);
        for t in 0..steps {
            let out = env.step(&actions[t * DogStand::ACTION_DIM..(t + 1) * DogStand::ACTION_DIM], &mut obs);
            if out.done() {
                episode += 1;
                env.reset(vec_seed(episode), &mut obs);
            }
        }
        Ok(())
    })
}

/// Environment steps (all instances together) through `envs::VecEnv`.
fn bench_vec(steps: usize, actions: &[f64], num_envs: usize, threads: usize) -> anyhow::Result<Timing> {
    let a = DogStand::ACTION_DIM;
    let mut venv = VecEnv::new(&TaskRegistry, &TaskSpec::new(DogStand::NAME), num_envs, 0, threads)?;
    let mut out = VecStep::default();
    let per_env = steps / num_envs;
    let mut batch = vec![0.0; num_envs * a];
    Timing::measure(per_env * num_envs, || {
        for t in 0..per_env {
            for i in 0..num_envs {
                let src = ((t * num_envs + i) % steps) * a;
                batch[i * a..(i + 1) * a].copy_from_slice(&actions[src..src + a]);
            }
            venv.step(&batch, &mut out)?;
        }
        Ok(())
    })
}

/// The Python sides of the baselines, embedded so that an installed `bppo` runs them too.
const DM_CONTROL_DUMP: &str = include_str!("../python/dm_control_dump.py");
const SB3_VEC_BENCH: &str = include_str!("../python/sb3_vec_bench.py");

fn bench_dm_control(python: &Path, steps: usize) -> anyhow::Result<Timing> {
    let out = std::process::Command::new(python)
        .args(["-c", DM_CONTROL_DUMP])
        .args(["bench", "--steps", &steps.to_string()])
        .env("MUJOCO_GL", "disable")
        // One thread, like the Rust variants (and like the paper's pinned CleanRL peers).
        .env("OPENBLAS_NUM_THREADS", "1")
        .env("OMP_NUM_THREADS", "1")
        .output()
        .with_context(|| format!("cannot run {} (skip the dm_control baseline with --no-python)", python.display()))?;
    if !out.status.success() {
        bail!("dm_control benchmark failed: {}", String::from_utf8_lossy(&out.stderr).lines().last().unwrap_or(""));
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).context("dm_control benchmark output")?;
    let field = |k: &str| v[k].as_f64().with_context(|| format!("dm_control benchmark printed no {k}"));
    Ok(Timing { steps, wall_s: field("seconds")?, cpu_s: field("cpu_seconds")? })
}

/// Runs every variant `repeats` times, interleaved.
pub fn run(settings: &BenchSettings) -> anyhow::Result<BenchReport> {
    if settings.steps < 2 || settings.repeats == 0 {
        bail!("steps must be at least 2 and repeats at least 1 (got {} and {})", settings.steps, settings.repeats);
    }
    let steps = settings.steps;
    let actions = bench_actions(steps);
    bench_native(200.min(steps), &actions)?; // warm-up: model compile, caches
    let mut variants: Vec<(&'static str, Vec<Timing>)> = vec![
        ("raw mj_step x3 (ceiling)", vec![]),
        ("native DogStand (Env::step)", vec![]),
        ("VecEnv, 1 env", vec![]),
        ("VecEnv, 2 envs, 1 thread", vec![]),
        ("VecEnv, 2 envs, 2 threads", vec![]),
    ];
    if settings.python.is_some() {
        variants.push(("dm_control, Gymnasium+Shimmy (Python)", vec![]));
    }
    for _ in 0..settings.repeats {
        variants[0].1.push(bench_raw(steps, &actions)?);
        variants[1].1.push(bench_native(steps, &actions)?);
        variants[2].1.push(bench_vec(steps, &actions, 1, 1)?);
        variants[3].1.push(bench_vec(steps, &actions, 2, 1)?);
        variants[4].1.push(bench_vec(steps, &actions, 2, 2)?);
        if let Some(python) = &settings.python {
            variants[5].1.push(bench_dm_control(python, steps)?);
        }
    }
    Ok(BenchReport { settings_steps: steps, repeats: settings.repeats, variants })
}

/// The raw-physics ceiling of a task in control steps per wall second (`steps` control steps of
/// uniform random actions through a bare `mj_step` loop), for the MuJoCo tasks; `None` otherwise.
pub fn ceiling_steps_per_second(task: &TaskSpec, steps: usize) -> anyhow::Result<Option<f64>> {
    match task.name.as_str() {
        DogStand::NAME => {
            let actions = bench_actions(steps);
            bench_raw(200.min(steps), &actions)?;
            let t = bench_raw(steps, &actions)?;
            Ok(Some(t.steps as f64 / t.wall_s))
        }
        mujoco_tasks::MyoLegWalk::NAME => {
            use mujoco_tasks::myoleg::MyoLegOptions;
            let options = MyoLegOptions::from_options(&task.options)?;
            let dim = options.action_dim();
            let lo = if dim == mujoco_tasks::myoleg::NUM_MOTORS { -1.0 } else { 0.0 };
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xBE4C);
            let actions: Vec<f64> = (0..steps * dim).map(|_| lo + (1.0 - lo) * rng.random::<f64>()).collect();
            Ok(Some(myoleg_task_and_raw_steps_per_second(&options, steps, &actions)?.1))
        }
        _ => Ok(None),
    }
}

/// The benchmark of a task by name, as the text `bppo env bench` prints.
pub fn run_task(task: &str, settings: &BenchSettings) -> anyhow::Result<String> {
    match task {
        mujoco_tasks::DogStand::NAME => Ok(run(settings)?.to_string()),
        mujoco_tasks::MyoLegWalk::NAME => run_myoleg(settings.steps, settings.repeats),
        gym if gym.starts_with(gym_bridge::PREFIX) => run_gym(gym, settings),
        other => {
            bail!(
                "env bench supports --task {}, {} or gym:ENV_ID (got {other:?})",
                mujoco_tasks::DogStand::NAME,
                mujoco_tasks::MyoLegWalk::NAME
            )
        }
    }
}

/// Control steps/s of `myoleg-walk` (both actuations) against the raw `mj_step` x4 ceiling on the
/// same trajectories, and through `VecEnv` with 1 and 2 environments.
pub fn run_myoleg(steps: usize, repeats: usize) -> anyhow::Result<String> {
    use std::fmt::Write as _;

    use mujoco_tasks::myoleg::{Actuation, MyoLegOptions};

    if steps < 2 || repeats == 0 {
        bail!("--steps must be at least 2 and --repeats at least 1 (got {steps} and {repeats})");
    }
    let mut report = String::new();
    for actuation in [Actuation::Muscle, Actuation::Motor] {
        let options = MyoLegOptions { actuation, ..MyoLegOptions::default() };
        let name = if actuation == Actuation::Muscle { "muscle" } else { "motor" };
        let task = TaskSpec::new(mujoco_tasks::MyoLegWalk::NAME).with("actuation", name);
        let (dim, lo, hi) = (options.action_dim(), if name == "muscle" { 0.0 } else { -1.0 }, 1.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xBE4C);
        let actions: Vec<f64> = (0..steps * dim).map(|_| lo + (hi - lo) * rng.random::<f64>()).collect();
        let vec_rate = |num_envs: usize, threads: usize| -> anyhow::Result<f64> {
            let mut venv = VecEnv::new(&mujoco_tasks::TaskRegistry, &task, num_envs, 0, threads)?;
            let mut out = VecStep::default();
            let per_env = steps / num_envs;
            let mut batch = vec![0.0; num_envs * dim];
            let start = Instant::now();
            for t in 0..per_env {
                for i in 0..num_envs {
                    let src = ((t * num_envs + i) % steps) * dim;
                    batch[i * dim..(i + 1) * dim].copy_from_slice(&actions[src..src + dim]);
                }
                venv.step(&batch, &mut out)?;
            }
            Ok((per_env * num_envs) as f64 / start.elapsed().as_secs_f64())
        };
        myoleg_task_and_raw_steps_per_second(&options, steps.min(200), &actions[..steps.min(200) * dim])?;
        let mut results: Vec<(&str, Vec<f64>)> = vec![
            ("raw mj_step x4 (ceiling, same trajectories)", vec![]),
            ("native MyoLegWalk (Env::step)", vec![]),
            ("VecEnv, 1 env", vec![]),
            ("VecEnv, 2 envs, 1 thread", vec![]),
            ("VecEnv, 2 envs, 2 threads", vec![]),
        ];
        for _ in 0..repeats {
            let (task_rate, raw_rate) = myoleg_task_and_raw_steps_per_second(&options, steps, &actions)?;
            results[0].1.push(raw_rate);
            results[1].1.push(task_rate);
            results[2].1.push(vec_rate(1, 1)?);
            results[3].1.push(vec_rate(2, 1)?);
            results[4].1.push(vec_rate(2, 2)?);
        }
        let ceiling = median(results[0].1.clone());
        writeln!(
            report,
            "myoleg-walk --actuation {name}: control steps/s (4 physics steps each), {steps} steps x {repeats} repeats, median, uniform random actions:"
        )?;
        writeln!(report, "{:<46} {:>12} {:>10}", "variant", "steps/s", "/ ceiling")?;
        for (label, v) in &results {
            let m = median(v.clone());
            writeln!(report, "{label:<46} {m:>12.1} {:>10.3}", m / ceiling)?;
        }
    }
    Ok(report)
}

/// The raw `mj_step` ceiling for the benchmark (`bppo env bench --task myoleg-walk`): the same
/// physics workload as `steps` control steps of `myoleg-walk` under `actions` (row-major,
/// `steps x action_dim`), episodes reset with seeds 0, 1, ... as they end. The task's own steps are
/// recorded and replayed by [`crate::replay`] (the same episode starts and `ctrl`, and nothing
/// besides `mujoco_tasks::myoleg::FRAME_SKIP` x `mj_step` per control step: no observation,
/// reward or checks). Returns (task control steps/s, raw control steps/s), both on one thread.
pub fn myoleg_task_and_raw_steps_per_second(
    options: &mujoco_tasks::myoleg::MyoLegOptions,
    steps: usize,
    actions: &[f64],
) -> anyhow::Result<(f64, f64)> {
    let dim = options.action_dim();
    if actions.len() != steps * dim {
        bail!("{} action values for {steps} steps of {dim}", actions.len());
    }
    let log = crate::replay::OwnTrajectories::default();
    let mut env = log.record(mujoco_tasks::myoleg::MyoLegWalk::new(options.clone())?);
    let mut obs = vec![0.0; env.spec().obs_dim];
    let mut episode = 0u64;
    let start = Instant::now();
    env.reset(episode, &mut obs)?;
    for action in actions.chunks_exact(dim) {
        if env.step(action, &mut obs)?.done() {
            episode += 1;
            env.reset(episode, &mut obs)?;
        }
    }
    let task_rate = steps as f64 / start.elapsed().as_secs_f64();
    let raw_rate = log.replay_steps_per_second(1)?.context("no myoleg-walk steps were logged")?;
    Ok((task_rate, raw_rate))
}

/// Control steps/s of a `gym:` task through bppo's vector environment (one worker process per
/// instance, stepped from `N` threads) for N = 1 and N = the cores this process may use, next to
/// SB3's `DummyVecEnv` (N = 1) and `SubprocVecEnv` (N > 1) on the same environment, measured in
/// the same run by `python/sb3_vec_bench.py` (embedded).
pub fn run_gym(task: &str, settings: &BenchSettings) -> anyhow::Result<String> {
    use std::fmt::Write as _;

    let spec = TaskSpec::new(task);
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let counts: Vec<usize> = if cores > 1 { vec![1, cores] } else { vec![1] };
    let mut ours = Vec::new();
    for &n in &counts {
        let mut venv = VecEnv::new(&TaskRegistry, &spec, n, 0, n)?;
        let (d, lo, hi) = (venv.spec().action_dim, venv.spec().action_low.clone(), venv.spec().action_high.clone());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let actions: Vec<f64> = (0..512 * n * d).map(|k| rng.random_range(lo[k % d]..=hi[k % d])).collect();
        let mut out = VecStep::default();
        let per_env = settings.steps / n;
        let mut rates = Vec::new();
        for _ in 0..settings.repeats.max(1) {
            let t = Timing::measure(per_env * n, || {
                for t in 0..per_env {
                    let row = (t % 512) * n * d;
                    venv.step(&actions[row..row + n * d], &mut out)?;
                }
                Ok(())
            })?;
            rates.push(t.steps as f64 / t.wall_s);
        }
        rates.sort_by(f64::total_cmp);
        ours.push((n, rates[rates.len() / 2]));
    }
    let mut baseline: Option<serde_json::Value> = None;
    if let Some(python) = &settings.python {
        let list = counts.iter().map(|n| n.to_string()).collect::<Vec<_>>().join(",");
        let out = std::process::Command::new(python)
            .args(["-c", SB3_VEC_BENCH])
            .arg(&task[gym_bridge::PREFIX.len()..])
            .args(["--steps", &settings.steps.to_string(), "--repeats", &settings.repeats.to_string()])
            .args(["--num-envs", &list])
            .output()
            .with_context(|| format!("running the SB3 baseline with {}", python.display()))?;
        if !out.status.success() {
            bail!("the SB3 baseline failed: {}", String::from_utf8_lossy(&out.stderr).trim());
        }
        baseline = Some(serde_json::from_slice(&out.stdout).context("parsing the SB3 baseline's JSON")?);
    }
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{task}: control steps/s, {} steps per measurement, median of {}",
        settings.steps, settings.repeats
    );
    for (n, rate) in &ours {
        let key = if *n == 1 { "dummy_1".to_string() } else { format!("subproc_{n}") };
        let base = baseline.as_ref().and_then(|b| b[&key].as_f64());
        let label = if *n == 1 { "DummyVecEnv" } else { "SubprocVecEnv" };
        match base {
            Some(b) => {
                let _ = writeln!(s, "  N = {n}: bppo {rate:>9.1}   SB3 {label} {b:>9.1}   ratio {:.2}x", rate / b);
            }
            None => {
                let _ = writeln!(s, "  N = {n}: bppo {rate:>9.1}");
            }
        }
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mujoco_tasks::myoleg::{Actuation, MuscleDynamics, MyoLegOptions};

    /// The MyoLeg ceiling runs through the recording and its replay for both actuations and both
    /// muscle dynamics (the replay's bits are checked in `replay`'s tests), and a wrong number of
    /// actions is refused before the task is built.
    #[test]
    fn the_myoleg_ceiling_replays_the_tasks_own_steps() {
        let steps = 12;
        for (actuation, muscle_dynamics) in [
            (Actuation::Muscle, MuscleDynamics::Filter),
            (Actuation::Muscle, MuscleDynamics::Override),
            (Actuation::Motor, MuscleDynamics::Filter),
        ] {
            let options = MyoLegOptions { actuation, muscle_dynamics, ..MyoLegOptions::default() };
            let actions = vec![0.5; steps * options.action_dim()];
            let (task, raw) = myoleg_task_and_raw_steps_per_second(&options, steps, &actions).unwrap();
            assert!(task.is_finite() && task > 0.0 && raw.is_finite() && raw > 0.0, "{task} {raw}");
            let err = myoleg_task_and_raw_steps_per_second(&options, steps + 1, &actions).unwrap_err();
            assert!(err.to_string().contains(&format!("for {} steps", steps + 1)), "{err}");
        }
    }
}
