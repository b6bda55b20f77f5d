//! `bppo env list|info|replay|bench`: the task registry from the command line.
//!
//! Task options are generic: any `--KEY VALUE` (or `--KEY=VALUE`) after the subcommand's own
//! arguments becomes `TaskSpec.options[KEY] = VALUE`, and the task itself rejects keys it does not
//! know (e.g. `bppo env info --task myoleg-walk --actuation motor`). [`task_spec`] is the shared
//! parser for other subcommands that take a task.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use envs::vec_env::VecStep;
use envs::{Env, EnvFactory, TaskSpec, VecEnv};
use mujoco_tasks::{DogStand, TaskRegistry};
use ndarray::{Array1, Array2};
use ndarray_npy::{NpzReader, ReadNpyExt, WriteNpyExt};
use rand::{RngExt, SeedableRng};

#[derive(Args)]
pub struct EnvArgs {
    #[command(subcommand)]
    command: EnvCommand,
}

#[derive(Subcommand)]
enum EnvCommand {
    /// Every task name with a one-line description.
    List,
    /// Spaces, timesteps and model sizes of a task.
    Info(InfoArgs),
    /// Replays an action sequence from a seed or a captured state; writes obs/reward/qpos/qvel/act .npy.
    Replay(ReplayArgs),
    /// Control steps per second: native task vs raw mj_step ceiling vs dm_control (Python), 1 and 2 envs.
    Bench(BenchArgs),
}

#[derive(Args)]
struct InfoArgs {
    /// Task name (see `bppo env list`).
    #[arg(long)]
    task: String,
    /// Task options: `--KEY VALUE` pairs passed to the task.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, value_name = "--KEY VALUE")]
    options: Vec<String>,
}

#[derive(Args)]
struct ReplayArgs {
    #[arg(long)]
    task: String,
    /// Reset with this seed (the task's own reset distribution).
    #[arg(long, conflicts_with = "init", required_unless_present = "init")]
    seed: Option<u64>,
    /// Start from a captured state: an .npz with arrays `qpos`, `qvel`, `act` (MuJoCo tasks).
    #[arg(long)]
    init: Option<PathBuf>,
    /// Executed actions, an .npy of shape [T, action_dim] (float64 or float32).
    #[arg(long)]
    actions: PathBuf,
    /// Output directory (created; must not exist or be empty).
    #[arg(long)]
    out: PathBuf,
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, value_name = "--KEY VALUE")]
    options: Vec<String>,
}

#[derive(Args)]
struct BenchArgs {
    #[arg(long, default_value = "dog-stand")]
    task: String,
    /// Control steps per measurement.
    #[arg(long, default_value_t = 3000)]
    steps: usize,
    /// Measurements per variant (the median is reported).
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Python interpreter with dm_control (default: BPPO_PYTHON, then .venv/bin/python).
    #[arg(long)]
    python: Option<PathBuf>,
    /// Skip the dm_control measurement.
    #[arg(long)]
    no_python: bool,
}

pub fn run_env(args: EnvArgs) -> anyhow::Result<ExitCode> {
    match args.command {
        EnvCommand::List => {
            for t in mujoco_tasks::task_list() {
                println!("{:<14} {}", t.name, t.description);
            }
            Ok(ExitCode::SUCCESS)
        }
        EnvCommand::Info(a) => info(a),
        EnvCommand::Replay(a) => replay(a),
        EnvCommand::Bench(a) => bench(a),
    }
}

/// `TaskSpec` from a task name and trailing `--KEY VALUE` / `--KEY=VALUE` arguments.
pub fn task_spec(task: &str, options: &[String]) -> anyhow::Result<TaskSpec> {
    let mut spec = TaskSpec::new(task);
    let mut it = options.iter();
    while let Some(arg) = it.next() {
        let Some(key) = arg.strip_prefix("--").filter(|k| !k.is_empty()) else {
            bail!("unexpected argument {arg:?}; task options are written --KEY VALUE");
        };
        let (key, value) = match key.split_once('=') {
            Some((k, v)) => (k.to_string(), v.to_string()),
            None => {
                let value = it.next().with_context(|| format!("task option --{key} needs a value"))?;
                (key.to_string(), value.clone())
            }
        };
        if spec.options.insert(key.clone(), value).is_some() {
            bail!("task option --{key} given twice");
        }
    }
    Ok(spec)
}

fn info(a: InfoArgs) -> anyhow::Result<ExitCode> {
    let spec = task_spec(&a.task, &a.options)?;
    let env = TaskRegistry.make(&spec)?;
    let s = env.spec();
    println!("task               {}", s.name);
    if !spec.options.is_empty() {
        println!("options            {:?}", spec.options);
    }
    println!("observation        {} values (float64, unbounded)", s.obs_dim);
    let box_desc = if s.action_low.windows(2).all(|w| w[0] == w[1]) && s.action_high.windows(2).all(|w| w[0] == w[1]) {
        format!("[{}, {}]^{}", s.action_low[0], s.action_high[0], s.action_dim)
    } else {
        format!("box of {} dimensions (per-dimension bounds)", s.action_dim)
    };
    println!("action             {} values in {box_desc}", s.action_dim);
    println!("control timestep   {} s", s.control_dt);
    println!("episode            {} steps, then truncation", s.max_episode_steps);
    if s.name == DogStand::NAME {
        let dog = DogStand::from_options(&spec.options)?;
        let m = dog.model().ffi();
        println!("physics timestep   {} s ({} substeps, dm_control legacy step order)", m.opt.timestep, DogStand::SUBSTEPS);
        println!(
            "model              nq {} nv {} nu {} na {} nbody {} njnt {} ngeom {} nsensor {}",
            m.nq, m.nv, m.nu, m.na, m.nbody, m.njnt, m.ngeom, m.nsensor
        );
        let keys: Vec<String> =
            mujoco_tasks::dog_stand::OBSERVATION_KEYS.iter().map(|(k, n)| format!("{k} {n}")).collect();
        println!("observation order  {}", keys.join(", "));
        println!("stand heights      {:?} (0.9 x torso, pelvis z at the default pose)", dog.stand_height());
        println!("body weight        {} N", dog.body_weight());
    }
    Ok(ExitCode::SUCCESS)
}

fn read_actions(path: &Path, action_dim: usize) -> anyhow::Result<Array2<f64>> {
    let open = || std::fs::File::open(path).with_context(|| format!("cannot open actions file {}", path.display()));
    let actions = match Array2::<f64>::read_npy(open()?) {
        Ok(a) => a,
        Err(_) => Array2::<f32>::read_npy(open()?)
            .map(|a| a.mapv(f64::from))
            .map_err(|e| anyhow::anyhow!("{}: expected a 2-D float64 or float32 .npy of shape [T, {action_dim}] ({e})", path.display()))?,
    };
    if actions.ncols() != action_dim || actions.nrows() == 0 {
        bail!("{}: actions have shape {:?}, expected [T >= 1, {action_dim}]", path.display(), actions.shape());
    }
    if let Some(v) = actions.iter().find(|v| !v.is_finite()) {
        bail!("{}: actions contain a non-finite value ({v})", path.display());
    }
    Ok(actions)
}

fn read_init_state(path: &Path) -> anyhow::Result<[Vec<f64>; 3]> {
    let file = std::fs::File::open(path).with_context(|| format!("cannot open initial state {}", path.display()))?;
    let mut npz = NpzReader::new(file).with_context(|| format!("{} is not an .npz archive", path.display()))?;
    let names = npz.names().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let mut get = |name: &str| -> anyhow::Result<Vec<f64>> {
        let entry = names
            .iter()
            .find(|n| n.as_str() == name || n.as_str() == format!("{name}.npy"))
            .with_context(|| format!("{}: no array {name:?} (has {names:?}); expected qpos, qvel, act", path.display()))?
            .clone();
        let a: Array1<f64> =
            npz.by_name(&entry).map_err(|e| anyhow::anyhow!("{}: array {name:?} is not a 1-D float64 array ({e})", path.display()))?;
        Ok(a.to_vec())
    };
    Ok([get("qpos")?, get("qvel")?, get("act")?])
}

/// Creates `dir` if needed and refuses a non-empty one.
fn prepare_out_dir(dir: &Path) -> anyhow::Result<()> {
    if dir.exists() {
        if !dir.is_dir() {
            bail!("--out {} exists and is not a directory", dir.display());
        }
        if std::fs::read_dir(dir)?.next().is_some() {
            bail!("--out {} is not empty; refusing to overwrite (choose a new directory)", dir.display());
        }
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))
}

/// Writes an array as `NAME.npy` via `NAME.npy.tmp` + fsync + rename.
fn write_npy_atomic<T: WriteNpyExt>(dir: &Path, name: &str, array: &T) -> anyhow::Result<()> {
    let path = dir.join(format!("{name}.npy"));
    let tmp = dir.join(format!("{name}.npy.tmp"));
    let mut file = std::fs::File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    array.write_npy(&mut file).with_context(|| format!("cannot write {}", tmp.display()))?;
    file.flush()?;
    file.sync_all()?;
    std::fs::rename(&tmp, &path).with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))
}

fn rows(data: Vec<f64>, width: usize) -> Array2<f64> {
    let n = data.len() / width;
    Array2::from_shape_vec((n, width), data).expect("row-major buffer")
}

fn replay(a: ReplayArgs) -> anyhow::Result<ExitCode> {
    let spec = task_spec(&a.task, &a.options)?;
    if spec.name != DogStand::NAME {
        bail!("env replay supports --task {} (got {:?}): it records MuJoCo state", DogStand::NAME, spec.name);
    }
    let mut env = DogStand::from_options(&spec.options)?;
    let actions = read_actions(&a.actions, DogStand::ACTION_DIM)?;
    if actions.nrows() > DogStand::MAX_EPISODE_STEPS {
        bail!(
            "{}: {} actions, but a {} episode ends after {} steps",
            a.actions.display(),
            actions.nrows(),
            DogStand::NAME,
            DogStand::MAX_EPISODE_STEPS
        );
    }
    let init = a.init.as_deref().map(read_init_state).transpose()?;
    prepare_out_dir(&a.out)?;

    let mut obs = vec![0.0; DogStand::OBS_DIM];
    match (&init, a.seed) {
        (Some([qpos, qvel, act]), _) => env
            .reset_to_state(qpos, qvel, act, &mut obs)
            .with_context(|| format!("--init {}", a.init.as_ref().unwrap().display()))?,
        (None, Some(seed)) => env.reset(seed, &mut obs),
        (None, None) => unreachable!("clap requires --seed or --init"),
    }
    let (nq, nv, na) = (env.qpos().len(), env.qvel().len(), env.act().len());
    let (mut all_obs, mut rewards) = (obs.clone(), Vec::new());
    let (mut qpos, mut qvel, mut act) = (env.qpos().to_vec(), env.qvel().to_vec(), env.act().to_vec());
    let mut unstable_at = None;
    for (t, row) in actions.rows().into_iter().enumerate() {
        let action = row.to_vec();
        let out = env.step(&action, &mut obs);
        all_obs.extend_from_slice(&obs);
        rewards.push(out.reward);
        qpos.extend_from_slice(env.qpos());
        qvel.extend_from_slice(env.qvel());
        act.extend_from_slice(env.act());
        if out.unstable {
            unstable_at = Some(t);
            break;
        }
    }
    write_npy_atomic(&a.out, "obs", &rows(all_obs, DogStand::OBS_DIM))?;
    write_npy_atomic(&a.out, "reward", &Array1::from(rewards.clone()))?;
    write_npy_atomic(&a.out, "qpos", &rows(qpos, nq))?;
    write_npy_atomic(&a.out, "qvel", &rows(qvel, nv))?;
    write_npy_atomic(&a.out, "act", &rows(act, na))?;
    let total: f64 = rewards.iter().sum();
    match unstable_at {
        Some(t) => {
            eprintln!("physics became unstable at step {t}; wrote {} steps to {}", t + 1, a.out.display());
            Ok(ExitCode::from(1))
        }
        None => {
            println!("replayed {} steps of {} (return {total:.6}) into {}", rewards.len(), spec.name, a.out.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}

// ------------------------------------------------------------------------------------------------
// Benchmark

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Same action sequence for every variant: uniform in [-1, 1] from a fixed seed.
fn bench_actions(steps: usize, dim: usize) -> Vec<f64> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xBE4C);
    (0..steps * dim).map(|_| rng.random::<f64>() * 2.0 - 1.0).collect()
}

fn bench_native(steps: usize, actions: &[f64]) -> anyhow::Result<f64> {
    let mut env = DogStand::new()?;
    let mut obs = vec![0.0; DogStand::OBS_DIM];
    let mut episode = 0u64;
    let start = Instant::now();
    env.reset(episode, &mut obs);
    for t in 0..steps {
        let out = env.step(&actions[t * 38..(t + 1) * 38], &mut obs);
        if out.done() {
            episode += 1;
            env.reset(episode, &mut obs);
        }
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

/// Environment steps per second (all instances together) through `envs::VecEnv`.
fn bench_vec(steps: usize, actions: &[f64], num_envs: usize, threads: usize) -> anyhow::Result<f64> {
    let mut venv = VecEnv::new(&TaskRegistry, &TaskSpec::new(DogStand::NAME), num_envs, 0, threads)?;
    let mut out = VecStep::default();
    let per_env = steps / num_envs;
    let mut batch = vec![0.0; num_envs * 38];
    let start = Instant::now();
    for t in 0..per_env {
        for i in 0..num_envs {
            let src = ((t * num_envs + i) % steps) * 38;
            batch[i * 38..(i + 1) * 38].copy_from_slice(&actions[src..src + 38]);
        }
        venv.step(&batch, &mut out);
    }
    Ok((per_env * num_envs) as f64 / start.elapsed().as_secs_f64())
}

fn default_python() -> PathBuf {
    std::env::var_os("BPPO_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python"))
}

fn bench_dm_control(python: &Path, steps: usize) -> anyhow::Result<f64> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/dm_control_dump.py");
    let out = std::process::Command::new(python)
        .arg(&script)
        .args(["bench", "--steps", &steps.to_string()])
        .env("MUJOCO_GL", "disable")
        .output()
        .with_context(|| format!("cannot run {} (use --no-python to skip dm_control)", python.display()))?;
    if !out.status.success() {
        bail!("dm_control benchmark failed: {}", String::from_utf8_lossy(&out.stderr).lines().last().unwrap_or(""));
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).context("dm_control benchmark output")?;
    v["steps_per_s"].as_f64().context("dm_control benchmark printed no steps_per_s")
}

fn bench(a: BenchArgs) -> anyhow::Result<ExitCode> {
    if a.task != DogStand::NAME {
        bail!("env bench supports --task {} (got {:?})", DogStand::NAME, a.task);
    }
    if a.steps < 2 || a.repeats == 0 {
        bail!("--steps must be at least 2 and --repeats at least 1 (got {} and {})", a.steps, a.repeats);
    }
    let actions = bench_actions(a.steps, DogStand::ACTION_DIM);
    let python = a.python.clone().unwrap_or_else(default_python);
    // Warm-up (model compile, caches), not timed.
    bench_native(200, &actions)?;
    let mut results: Vec<(&str, Vec<f64>)> = vec![
        ("raw mj_step x3 (ceiling)", vec![]),
        ("native DogStand (Env::step)", vec![]),
        ("VecEnv, 1 env", vec![]),
        ("VecEnv, 2 envs, 1 thread", vec![]),
        ("VecEnv, 2 envs, 2 threads", vec![]),
    ];
    if !a.no_python {
        results.push(("dm_control via Gymnasium+Shimmy (Python)", vec![]));
    }
    // Interleave variants so that background load affects them alike.
    for _ in 0..a.repeats {
        results[0].1.push(mujoco_tasks::dog_stand::raw_physics_steps_per_second(a.steps, &actions)?);
        results[1].1.push(bench_native(a.steps, &actions)?);
        results[2].1.push(bench_vec(a.steps, &actions, 1, 1)?);
        results[3].1.push(bench_vec(a.steps, &actions, 2, 1)?);
        results[4].1.push(bench_vec(a.steps, &actions, 2, 2)?);
        if !a.no_python {
            results[5].1.push(bench_dm_control(&python, a.steps)?);
        }
    }
    let ceiling = median(results[0].1.clone());
    println!("dog-stand control steps/s (3 physics steps each), {} steps x {} repeats, median:", a.steps, a.repeats);
    println!("{:<44} {:>12} {:>10}", "variant", "steps/s", "/ ceiling");
    for (name, v) in &results {
        let m = median(v.clone());
        println!("{name:<44} {m:>12.1} {:>10.3}", m / ceiling);
    }
    Ok(ExitCode::SUCCESS)
}
