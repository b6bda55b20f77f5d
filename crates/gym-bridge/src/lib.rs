//! `gym:ENV_ID`: any registered Gymnasium environment as a bppo [`Env`].
//!
//! Each instance is one Python worker process (`src/worker.py`, run by the project's interpreter)
//! that owns one `gymnasium.make(ENV_ID, **kwargs)` and answers reset/step commands over its
//! stdin/stdout in a fixed binary layout, so a vector of N instances steps N processes in parallel
//! and uses the cores. Conventions:
//! - Task options become `gymnasium.make` keyword arguments; a value that parses as JSON (`1.5`,
//!   `true`, `[1, 2]`) is passed as that value, anything else as a string.
//! - Observations are the environment's own, flattened with `FlattenObservation` when the space is
//!   a `Dict`, as float64. Actions are executed actions inside the environment's `Box` bounds, cast
//!   to its action dtype; the policy head maps onto those bounds (and refuses infinite ones).
//! - `reset(seed)` calls `env.reset(seed=gym_seed(seed))`: the 64-bit episode seed of
//!   `docs/seeds.md` folded into [0, 2^32), the range every Gymnasium environment accepts
//!   (dm_control's through Shimmy refuses larger ones). [`GymEnv::seeds_honoured`] says whether two resets with one seed gave the
//!   same observation (an environment that ignores seeds cannot be evaluated paired).
//! - `terminated` and `truncated` are Gymnasium's (the time limit is the environment's
//!   `TimeLimit`); a Python exception or a dead worker is an [`EnvError`], one line with the
//!   exception type and message.

use std::collections::{BTreeMap, VecDeque};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};

use envs::{Env, EnvError, EnvSpec, StepOutcome};

/// The prefix of bridged task names.
pub const PREFIX: &str = "gym:";

pub mod python;

const WORKER: &str = include_str!("worker.py");

/// Lines of a worker's stderr kept for the message when it dies.
const STDERR_TAIL: usize = 8;

/// Failures of a bridged environment.
#[derive(Debug, thiserror::Error)]
pub enum GymError {
    #[error("gym:{id}: cannot start the Python worker {python}: {error}")]
    Spawn { id: String, python: PathBuf, error: std::io::Error },
    /// `gymnasium.make` (or the space checks) raised in the worker.
    #[error("gym:{id}: {message}")]
    Make { id: String, message: String },
    /// The environment raised during reset or step.
    #[error("gym:{id}: {during} raised {message}")]
    Python { id: String, during: &'static str, message: String },
    /// The worker process ended or its pipe broke.
    #[error("gym:{id}: the Python worker died during {during} ({detail})")]
    WorkerDied { id: String, during: &'static str, detail: String },
    #[error("gym:{id}: protocol error: {detail}")]
    Protocol { id: String, detail: String },
}

impl From<GymError> for EnvError {
    fn from(e: GymError) -> Self {
        EnvError::task(e)
    }
}

/// The seed a Gymnasium environment's `reset` gets for a bppo episode seed: its two 32-bit halves
/// XORed. Episode seeds are SplitMix64 outputs, so the fold keeps them uniform; it is a pure
/// function of the episode seed, so resets stay paired across conditions.
pub fn gym_seed(episode_seed: u64) -> u64 {
    (episode_seed ^ (episode_seed >> 32)) & 0xffff_ffff
}

/// `gymnasium.make` keyword arguments from task options (see the module docs).
pub fn make_kwargs(options: &BTreeMap<String, String>) -> serde_json::Map<String, serde_json::Value> {
    options
        .iter()
        .map(|(k, v)| {
            let value = serde_json::from_str(v).unwrap_or_else(|_| serde_json::Value::String(v.clone()));
            (k.replace('-', "_"), value)
        })
        .collect()
}

#[derive(serde::Deserialize)]
struct Header {
    ok: bool,
    #[serde(default)]
    error: Option<String>,
    #[serde(default)]
    obs_dim: usize,
    #[serde(default)]
    action_dim: usize,
    #[serde(default)]
    low: Vec<String>,
    #[serde(default)]
    high: Vec<String>,
    #[serde(default)]
    dt: f64,
    #[serde(default)]
    max_episode_steps: Option<usize>,
}

/// One bridged environment instance (one worker process).
pub struct GymEnv {
    id: String,
    spec: EnvSpec,
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    stderr_tail: Arc<Mutex<VecDeque<String>>>,
    seeds_honoured: Option<bool>,
    buf: Vec<u8>,
}

impl GymEnv {
    /// Starts a worker for `id` with `gymnasium.make` keyword arguments from `options`.
    pub fn new(id: &str, options: &BTreeMap<String, String>) -> Result<GymEnv, GymError> {
        let python = python::interpreter();
        let kwargs = serde_json::Value::Object(make_kwargs(options)).to_string();
        let mut child = Command::new(&python)
            .args(["-u", "-c", WORKER, id, &kwargs])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|error| GymError::Spawn { id: id.into(), python: python.clone(), error })?;
        let stdin = child.stdin.take().expect("piped stdin");
        let mut stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        let stderr = child.stderr.take().expect("piped stderr");
        let stderr_tail = Arc::new(Mutex::new(VecDeque::new()));
        let tail = Arc::clone(&stderr_tail);
        // Keep the last lines of the worker's stderr (warnings, a traceback) for error messages.
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let mut t = tail.lock().expect("stderr tail");
                if t.len() == STDERR_TAIL {
                    t.pop_front();
                }
                t.push_back(line);
            }
        });
        let mut line = String::new();
        let read = stdout.read_line(&mut line);
        let died = |detail: String| GymError::WorkerDied { id: id.into(), during: "startup", detail };
        if read.is_err() || line.is_empty() {
            let status = child.wait().map(|s| s.to_string()).unwrap_or_else(|e| e.to_string());
            std::thread::sleep(std::time::Duration::from_millis(50));
            let tail = stderr_tail.lock().expect("stderr tail").iter().cloned().collect::<Vec<_>>().join(" | ");
            return Err(died(format!("{status}; stderr: {tail}")));
        }
        let header: Header = serde_json::from_str(&line)
            .map_err(|e| GymError::Protocol { id: id.into(), detail: format!("startup line {line:?}: {e}") })?;
        if !header.ok {
            let _ = child.wait();
            return Err(GymError::Make { id: id.into(), message: header.error.unwrap_or_default() });
        }
        let bound = |s: &String| {
            s.parse::<f64>()
                .map_err(|e| GymError::Protocol { id: id.into(), detail: format!("action bound {s:?}: {e}") })
        };
        let spec = EnvSpec {
            name: format!("{PREFIX}{id}"),
            obs_dim: header.obs_dim,
            action_dim: header.action_dim,
            action_low: header.low.iter().map(bound).collect::<Result<_, _>>()?,
            action_high: header.high.iter().map(bound).collect::<Result<_, _>>()?,
            control_dt: header.dt,
            max_episode_steps: header.max_episode_steps.unwrap_or(usize::MAX),
        };
        Ok(GymEnv { id: id.into(), spec, child, stdin, stdout, stderr_tail, seeds_honoured: None, buf: Vec::new() })
    }

    /// Whether two resets with the same seed give the same first observation (checked once, on
    /// the first call; it costs two resets).
    pub fn seeds_honoured(&mut self) -> Result<bool, GymError> {
        if let Some(h) = self.seeds_honoured {
            return Ok(h);
        }
        let mut a = vec![0.0; self.spec.obs_dim];
        let mut b = vec![0.0; self.spec.obs_dim];
        self.reset_raw(0x5eed_5eed, &mut a)?;
        self.reset_raw(0x5eed_5eed, &mut b)?;
        let h = a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits());
        self.seeds_honoured = Some(h);
        Ok(h)
    }

    fn died(&mut self, during: &'static str, error: impl std::fmt::Display) -> GymError {
        let status = match self.child.try_wait() {
            Ok(Some(s)) => s.to_string(),
            _ => match self.child.wait() {
                Ok(s) => s.to_string(),
                Err(e) => e.to_string(),
            },
        };
        std::thread::sleep(std::time::Duration::from_millis(50));
        let tail = self.stderr_tail.lock().expect("stderr tail").iter().cloned().collect::<Vec<_>>();
        let tail = tail.iter().rev().take(3).rev().cloned().collect::<Vec<_>>().join(" | ");
        GymError::WorkerDied { id: self.id.clone(), during, detail: format!("{error}; {status}; stderr: {tail}") }
    }

    /// Sends the request in `self.buf` and reads the status byte and `payload` bytes.
    fn call(&mut self, during: &'static str, payload: usize) -> Result<(), GymError> {
        if let Err(e) = self.stdin.write_all(&self.buf).and_then(|_| self.stdin.flush()) {
            return Err(self.died(during, e));
        }
        let mut status = [0u8; 1];
        if let Err(e) = self.stdout.read_exact(&mut status) {
            return Err(self.died(during, e));
        }
        match status[0] {
            0 => {
                self.buf.resize(payload, 0);
                let mut buf = std::mem::take(&mut self.buf);
                let r = self.stdout.read_exact(&mut buf);
                self.buf = buf;
                r.map_err(|e| self.died(during, e))
            }
            1 => {
                let mut len = [0u8; 4];
                self.stdout.read_exact(&mut len).map_err(|e| self.died(during, e))?;
                let mut msg = vec![0u8; u32::from_le_bytes(len) as usize];
                self.stdout.read_exact(&mut msg).map_err(|e| self.died(during, e))?;
                Err(GymError::Python { id: self.id.clone(), during, message: String::from_utf8_lossy(&msg).into() })
            }
            other => {
                Err(GymError::Protocol { id: self.id.clone(), detail: format!("status byte {other} during {during}") })
            }
        }
    }

    fn reset_raw(&mut self, seed: u64, obs: &mut [f64]) -> Result<(), GymError> {
        self.buf.clear();
        self.buf.push(b'R');
        self.buf.extend_from_slice(&gym_seed(seed).to_le_bytes());
        self.call("reset", 8 * obs.len())?;
        for (o, c) in obs.iter_mut().zip(self.buf.chunks_exact(8)) {
            *o = f64::from_le_bytes(c.try_into().expect("8 bytes"));
        }
        Ok(())
    }
}

impl Env for GymEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> envs::Result<()> {
        Ok(self.reset_raw(seed, obs)?)
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> envs::Result<StepOutcome> {
        self.buf.clear();
        self.buf.push(b'S');
        for a in action {
            self.buf.extend_from_slice(&a.to_le_bytes());
        }
        let n = obs.len();
        self.call("step", 8 * n + 10)?;
        for (o, c) in obs.iter_mut().zip(self.buf[..8 * n].chunks_exact(8)) {
            *o = f64::from_le_bytes(c.try_into().expect("8 bytes"));
        }
        let reward = f64::from_le_bytes(self.buf[8 * n..8 * n + 8].try_into().expect("8 bytes"));
        let (terminated, truncated) = (self.buf[8 * n + 8] != 0, self.buf[8 * n + 9] != 0);
        Ok(StepOutcome { reward, terminated, truncated, unstable: false })
    }
}

impl Drop for GymEnv {
    fn drop(&mut self) {
        let _ = self.stdin.write_all(b"Q").and_then(|_| self.stdin.flush());
        if !matches!(self.child.try_wait(), Ok(Some(_))) {
            std::thread::sleep(std::time::Duration::from_millis(20));
            if !matches!(self.child.try_wait(), Ok(Some(_))) {
                let _ = self.child.kill();
            }
        }
        let _ = self.child.wait();
    }
}

/// The Gymnasium ids of the MuJoCo suite registered in the project's environment (for
/// `bppo env list`); empty when Python or Gymnasium is missing.
pub fn mujoco_ids() -> Vec<String> {
    let code = "import gymnasium as g; print('\\n'.join(sorted(i for i, s in g.registry.items() \
                if 'gymnasium.envs.mujoco' in str(s.entry_point))))";
    match Command::new(python::interpreter()).args(["-c", code]).stderr(Stdio::null()).output() {
        Ok(out) if out.status.success() => String::from_utf8_lossy(&out.stdout).lines().map(String::from).collect(),
        _ => Vec::new(),
    }
}
