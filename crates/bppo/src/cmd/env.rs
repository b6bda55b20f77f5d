//! `bppo env list|info|replay|bench`: the task registry from the command line.
//!
//! Task options are generic: any `--KEY VALUE` (or `--KEY=VALUE`) after the subcommand's own
//! arguments becomes `TaskSpec.options[KEY] = VALUE`, and the task itself rejects keys it does not
//! know (e.g. `bppo env info --task myoleg-walk --actuation motor`). [`task_spec`] is the shared
//! parser for other subcommands that take a task.

use crate::ExitCode;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use envs::{EnvFactory, TaskSpec};
use mujoco_tasks::{TaskRegistry, make_mujoco_task};
use ndarray::{Array1, Array2};
use ndarray_npy::{NpzReader, ReadNpyExt, WriteNpyExt};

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
    /// Task options: `--KEY VALUE` pairs passed to the task, after this command's own flags or mixed
    /// with them (a name that is one of this command's flags is read as that flag).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, value_name = "--KEY VALUE")]
    options: Vec<String>,
}

#[derive(Args)]
struct ReplayArgs {
    #[arg(long)]
    task: String,
    /// Reset with this seed (the task's own reset distribution).
    #[arg(long)]
    seed: Option<u64>,
    /// Start from a captured state: an .npz with arrays `qpos`, `qvel`, `act` (MuJoCo tasks).
    #[arg(long)]
    init: Option<PathBuf>,
    /// Executed actions, an .npy of shape [T, action_dim] (float64 or float32).
    #[arg(long)]
    actions: Option<PathBuf>,
    /// Output directory (created; must not exist or be empty).
    #[arg(long)]
    out: Option<PathBuf>,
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
    /// Python interpreter with dm_control (default: the one bppo works with: BPPO_PYTHON, the
    /// interpreter that installed this bppo, the checkout's .venv, python3).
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
            println!(
                "{:<14} any registered Gymnasium environment with a 1-D Box action space (one Python worker per \
                 instance; --KEY VALUE options become gymnasium.make keyword arguments)",
                "gym:ENV_ID"
            );
            let ids = gym_bridge::mujoco_ids();
            if ids.is_empty() {
                println!(
                    "               (no Gymnasium MuJoCo ids found in {})",
                    gym_bridge::python::interpreter().display()
                );
            } else {
                println!("               Gymnasium MuJoCo ids present: {}", ids.join(", "));
            }
            Ok(ExitCode::SUCCESS)
        }
        EnvCommand::Info(a) => info(a),
        EnvCommand::Replay(a) => replay(a),
        EnvCommand::Bench(a) => bench(a),
    }
}

/// Removes `--KEY VALUE` / `--KEY=VALUE` from trailing arguments and returns the value. clap's
/// trailing capture begins at the first flag it does not know (a task option), so a subcommand's
/// own flags written after a task option arrive here and are taken back with this.
fn take_flag(rest: &mut Vec<String>, key: &str) -> anyhow::Result<Option<String>> {
    let flag = format!("--{key}");
    let prefix = format!("--{key}=");
    let Some(i) = rest.iter().position(|a| *a == flag || a.starts_with(&prefix)) else {
        return Ok(None);
    };
    let arg = rest.remove(i);
    let value = match arg.strip_prefix(&prefix) {
        Some(v) => v.to_string(),
        None => {
            if i >= rest.len() {
                bail!("{flag} needs a value");
            }
            rest.remove(i)
        }
    };
    if rest.iter().any(|a| *a == flag || a.starts_with(&prefix)) {
        bail!("{flag} given twice");
    }
    Ok(Some(value))
}

/// A subcommand flag given either where clap parsed it or among the trailing arguments.
fn flag_or_trailing<T: std::str::FromStr>(
    parsed: Option<T>,
    rest: &mut Vec<String>,
    key: &str,
) -> anyhow::Result<Option<T>>
where
    T::Err: std::fmt::Display,
{
    let trailing = take_flag(rest, key)?;
    match (parsed, trailing) {
        (Some(_), Some(_)) => bail!("--{key} given twice"),
        (Some(v), None) => Ok(Some(v)),
        (None, Some(text)) => {
            text.parse().map(Some).map_err(|e| anyhow::anyhow!("invalid value {text:?} for --{key}: {e}"))
        }
        (None, None) => Ok(None),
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
    if s.max_episode_steps == usize::MAX {
        println!("episode            no step limit");
    } else {
        println!("episode            {} steps, then truncation", s.max_episode_steps);
    }
    if let Some(id) = spec.name.strip_prefix(gym_bridge::PREFIX) {
        let mut g = gym_bridge::GymEnv::new(id, &spec.options)?;
        let honoured = g.seeds_honoured()?;
        println!(
            "reset seeds        {}",
            if honoured {
                "honoured (same seed, same first observation)"
            } else {
                "IGNORED: evaluations are not paired"
            }
        );
    }
    if let Ok(task) = make_mujoco_task(&spec) {
        for (label, value) in task.describe() {
            println!("{label:<18} {value}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn read_actions(path: &Path, action_dim: usize) -> anyhow::Result<Array2<f64>> {
    let open = || std::fs::File::open(path).with_context(|| format!("cannot open actions file {}", path.display()));
    let actions = match Array2::<f64>::read_npy(open()?) {
        Ok(a) => a,
        Err(_) => Array2::<f32>::read_npy(open()?).map(|a| a.mapv(f64::from)).map_err(|e| {
            anyhow::anyhow!(
                "{}: expected a 2-D float64 or float32 .npy of shape [T, {action_dim}] ({e})",
                path.display()
            )
        })?,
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
            .with_context(|| {
                format!("{}: no array {name:?} (has {names:?}); expected qpos, qvel, act", path.display())
            })?
            .clone();
        let a: Array1<f64> = npz
            .by_name(&entry)
            .map_err(|e| anyhow::anyhow!("{}: array {name:?} is not a 1-D float64 array ({e})", path.display()))?;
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

/// Writes an array as `NAME.npy` atomically.
fn write_npy_atomic<T: WriteNpyExt>(dir: &Path, name: &str, array: &T) -> anyhow::Result<()> {
    let mut bytes = Vec::new();
    array.write_npy(&mut bytes).with_context(|| format!("encoding {name}.npy"))?;
    Ok(artifacts::write_atomic(&dir.join(format!("{name}.npy")), &bytes)?)
}

fn rows(data: Vec<f64>, width: usize) -> Array2<f64> {
    let n = data.len() / width;
    Array2::from_shape_vec((n, width), data).expect("row-major buffer")
}

fn replay(mut a: ReplayArgs) -> anyhow::Result<ExitCode> {
    let seed = flag_or_trailing(a.seed, &mut a.options, "seed")?;
    let init = flag_or_trailing(a.init.take(), &mut a.options, "init")?;
    let actions_path: PathBuf = flag_or_trailing(a.actions.take(), &mut a.options, "actions")?
        .context("missing --actions A.npy (executed actions, shape [T, action_dim])")?;
    let out_dir: PathBuf = flag_or_trailing(a.out.take(), &mut a.options, "out")?.context("missing --out DIR")?;
    let (seed, init_path) = match (seed, init) {
        (Some(_), Some(_)) => bail!("give either --seed S or --init STATE.npz, not both"),
        (None, None) => bail!("missing the start state: give --seed S or --init STATE.npz"),
        other => other,
    };
    let spec = task_spec(&a.task, &a.options)?;
    let mut env = match make_mujoco_task(&spec) {
        Ok(env) => env,
        Err(mujoco_tasks::TaskError::Env(envs::EnvError::UnknownTask { .. })) => {
            if init_path.is_some() {
                bail!("--init needs a MuJoCo task (dog-stand, myoleg-walk); {} has no captured state", spec.name);
            }
            return replay_plain(&spec, seed.expect("checked above"), &actions_path, &out_dir);
        }
        Err(e) => return Err(e.into()),
    };
    let (dim, obs_dim, max_steps) = (env.spec().action_dim, env.spec().obs_dim, env.spec().max_episode_steps);
    let actions = read_actions(&actions_path, dim)?;
    if actions.nrows() > max_steps {
        bail!(
            "{}: {} actions, but a {} episode ends after {max_steps} steps",
            actions_path.display(),
            actions.nrows(),
            spec.name
        );
    }
    env.check_actions(actions.as_slice().expect("row-major")).with_context(|| actions_path.display().to_string())?;
    let init = init_path.as_deref().map(read_init_state).transpose()?;
    prepare_out_dir(&out_dir)?;

    let mut obs = vec![0.0; obs_dim];
    match (&init, seed) {
        (Some([qpos, qvel, act]), _) => env
            .reset_to_state(qpos, qvel, act, &mut obs)
            .with_context(|| format!("--init {}", init_path.as_ref().unwrap().display()))?,
        (None, Some(seed)) => env.reset(seed, &mut obs)?,
        (None, None) => unreachable!("checked above"),
    }
    let (nq, nv, na) = (env.qpos().len(), env.qvel().len(), env.act().len());
    let (mut all_obs, mut rewards) = (obs.clone(), Vec::new());
    let (mut qpos, mut qvel, mut act) = (env.qpos().to_vec(), env.qvel().to_vec(), env.act().to_vec());
    // The replay stops where the episode ends (a fall, instability or the step limit).
    let mut ended = None;
    for (t, row) in actions.rows().into_iter().enumerate() {
        let out = env.step(&row.to_vec(), &mut obs)?;
        all_obs.extend_from_slice(&obs);
        rewards.push(out.reward);
        qpos.extend_from_slice(env.qpos());
        qvel.extend_from_slice(env.qvel());
        act.extend_from_slice(env.act());
        if out.done() || out.unstable {
            ended = Some((t, out));
            break;
        }
    }
    write_npy_atomic(&out_dir, "obs", &rows(all_obs, obs_dim))?;
    write_npy_atomic(&out_dir, "reward", &Array1::from(rewards.clone()))?;
    write_npy_atomic(&out_dir, "qpos", &rows(qpos, nq))?;
    write_npy_atomic(&out_dir, "qvel", &rows(qvel, nv))?;
    write_npy_atomic(&out_dir, "act", &rows(act, na))?;
    let total: f64 = rewards.iter().sum();
    match ended {
        Some((t, out)) if out.unstable => {
            eprintln!("physics became unstable at step {t}; wrote {} steps to {}", t + 1, out_dir.display());
            Ok(ExitCode::from(1))
        }
        Some((t, out)) if t + 1 < actions.nrows() => {
            let why = if out.terminated { "terminated (pelvis height or orientation)" } else { "truncated" };
            println!(
                "episode {why} at step {t}; replayed {} of {} actions of {} (return {total:.6}) into {}",
                t + 1,
                actions.nrows(),
                spec.name,
                out_dir.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        _ => {
            println!(
                "replayed {} steps of {} (return {total:.6}) into {}",
                rewards.len(),
                spec.name,
                out_dir.display()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// `env replay` of a task without MuJoCo state (bounded-reach, `gym:` tasks): obs and reward only.
fn replay_plain(spec: &TaskSpec, seed: u64, actions_path: &Path, out_dir: &Path) -> anyhow::Result<ExitCode> {
    let mut env = TaskRegistry.make(spec)?;
    let (dim, obs_dim) = (env.spec().action_dim, env.spec().obs_dim);
    let actions = read_actions(actions_path, dim)?;
    prepare_out_dir(out_dir)?;
    let mut obs = vec![0.0; obs_dim];
    env.reset(seed, &mut obs)?;
    let (mut all_obs, mut rewards) = (obs.clone(), Vec::new());
    let mut ended_at = None;
    for (t, row) in actions.rows().into_iter().enumerate() {
        let out = env.step(&row.to_vec(), &mut obs)?;
        all_obs.extend_from_slice(&obs);
        rewards.push(out.reward);
        if out.done() {
            ended_at = Some(t);
            break;
        }
    }
    write_npy_atomic(out_dir, "obs", &rows(all_obs, obs_dim))?;
    write_npy_atomic(out_dir, "reward", &Array1::from(rewards.clone()))?;
    let total: f64 = rewards.iter().sum();
    match ended_at {
        Some(t) if t + 1 < actions.nrows() => println!(
            "episode ended at step {t}; replayed {} of {} actions of {} (return {total:.6}) into {}",
            t + 1,
            actions.nrows(),
            spec.name,
            out_dir.display()
        ),
        _ => {
            println!("replayed {} steps of {} (return {total:.6}) into {}", rewards.len(), spec.name, out_dir.display())
        }
    }
    Ok(ExitCode::SUCCESS)
}

// ------------------------------------------------------------------------------------------------
// Benchmark (the measurements live in `mujoco_tasks::bench`, shared with its `cargo bench` target)

fn bench(a: BenchArgs) -> anyhow::Result<ExitCode> {
    let settings = bench::tasks::BenchSettings {
        steps: a.steps,
        repeats: a.repeats,
        python: if a.no_python { None } else { Some(a.python.unwrap_or_else(gym_bridge::python::interpreter)) },
    };
    print!("{}", bench::tasks::run_task(&a.task, &settings)?);
    Ok(ExitCode::SUCCESS)
}
