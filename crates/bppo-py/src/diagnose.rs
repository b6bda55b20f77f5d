//! `bppo.diagnose`: the canonical evaluator (`eval::canonical::evaluate_policy`) driven with a
//! Python policy and Python Gymnasium environments. The episode loop, seeds, noise, heads,
//! margins and every statistic are the evaluator's; this module only carries observations,
//! actions and the policy's Gaussian across the language boundary.

use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use envs::{Env, EnvError, EnvFactory, EnvSpec, StepOutcome, TaskSpec};
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use ppo::head::{ActionHead, HeadKind};
use ppo::policy::PolicyEval;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::*;
use crate::policy::FrozenPolicy;

/// The first Python exception raised inside an evaluation. The evaluator's traits cannot carry a
/// Python exception, so the policy and the environments park it here, stop the episode, and the
/// caller raises it in place of the evaluator's error.
#[derive(Clone, Default)]
struct Failure(Arc<Mutex<Option<PyErr>>>);

impl Failure {
    fn record(&self, e: PyErr) -> EnvError {
        let text = e.to_string();
        let mut slot = self.0.lock().expect("no thread panics holding the failure slot");
        if slot.is_none() {
            *slot = Some(e);
        }
        EnvError::Task(format!("the Python side raised: {text}").into())
    }

    fn is_set(&self) -> bool {
        self.0.lock().expect("no thread panics holding the failure slot").is_some()
    }

    fn take(&self) -> Option<PyErr> {
        self.0.lock().expect("no thread panics holding the failure slot").take()
    }
}

/// A float64 copy of `obj` (any array-like of numbers, in C order) and its shape, or a
/// `ValueError` naming `what`.
fn f64_values(py: Python<'_>, what: &str, obj: &Bound<'_, PyAny>) -> PyResult<(Vec<f64>, Vec<usize>)> {
    let np = py.import("numpy")?;
    let arr = np
        .call_method1("asarray", (obj, np.getattr("float64")?))
        .map_err(|e| PyValueError::new_err(format!("{what}: expected an array of numbers ({e})")))?;
    let arr = arr.cast::<PyArrayDyn<f64>>().map_err(|e| PyValueError::new_err(format!("{what}: {e}")))?;
    let ro = arr.readonly();
    Ok((ro.as_array().iter().copied().collect(), ro.shape().to_vec()))
}

/// [`f64_values`] of exactly `len` entries.
fn f64_vec(py: Python<'_>, what: &str, obj: &Bound<'_, PyAny>, len: usize) -> PyResult<Vec<f64>> {
    let (v, shape) = f64_values(py, what, obj)?;
    if v.len() != len {
        return Err(PyValueError::new_err(format!("{what}: shape {}, expected {len} values", shape_str(&shape))));
    }
    Ok(v)
}

/// One Gymnasium environment: `reset(seed=...)`, `step(action)` with float64 actions inside its box.
struct PyEnv {
    env: Py<PyAny>,
    spec: EnvSpec,
    failure: Failure,
}

impl PyEnv {
    fn call_reset(&self, seed: u64, obs: &mut [f64]) -> PyResult<()> {
        Python::attach(|py| {
            let kwargs = PyDict::new(py);
            kwargs.set_item("seed", seed)?;
            let out = self.env.bind(py).call_method("reset", (), Some(&kwargs))?;
            let first = out.get_item(0)?;
            obs.copy_from_slice(&f64_vec(py, "env.reset(): observation", &first, self.spec.obs_dim)?);
            Ok(())
        })
    }

    fn call_step(&self, action: &[f64], obs: &mut [f64]) -> PyResult<StepOutcome> {
        Python::attach(|py| {
            let a = PyArray1::from_slice(py, action);
            let out = self.env.bind(py).call_method1("step", (a,))?;
            obs.copy_from_slice(&f64_vec(py, "env.step(): observation", &out.get_item(0)?, self.spec.obs_dim)?);
            let reward: f64 = out
                .get_item(1)?
                .extract()
                .map_err(|e| PyValueError::new_err(format!("env.step(): reward: expected a number ({e})")))?;
            let terminated = out.get_item(2)?.is_truthy()?;
            let truncated = out.get_item(3)?.is_truthy()?;
            let info = out.get_item(4)?;
            let unstable = match info.cast::<PyDict>() {
                Ok(d) => match d.get_item("unstable")? {
                    Some(v) => v.is_truthy()?,
                    None => false,
                },
                Err(_) => false,
            };
            Ok(StepOutcome { reward, terminated: terminated || unstable, truncated, unstable })
        })
    }
}

impl Env for PyEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> envs::Result<()> {
        self.call_reset(seed, obs).map_err(|e| self.failure.record(e))
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> envs::Result<StepOutcome> {
        // The policy's exception (parked by `PyPolicy`) ends the episode before its action runs.
        if self.failure.is_set() {
            return Err(EnvError::Task("the policy raised".into()));
        }
        self.call_step(action, obs).map_err(|e| self.failure.record(e))
    }
}

/// Where the evaluator's environments come from: the user's one environment (every `make` wraps
/// the same object, so the episodes run one after another), or a factory called once per
/// instance (one episode each).
struct PyFactory {
    source: Py<PyAny>,
    is_factory: bool,
    spec: EnvSpec,
    failure: Failure,
}

impl EnvFactory for PyFactory {
    fn make(&self, _task: &TaskSpec) -> envs::Result<Box<dyn Env>> {
        let env = Python::attach(|py| -> PyResult<Py<PyAny>> {
            let source = self.source.bind(py);
            Ok(if self.is_factory { source.call0()?.unbind() } else { source.clone().unbind() })
        })
        .map_err(|e| self.failure.record(e))?;
        Ok(Box::new(PyEnv { env, spec: self.spec.clone(), failure: self.failure.clone() }))
    }
}

/// A Python callable `policy(obs [B, obs_dim]) -> (mu [B, d], log_std [B, d] or [d])` as the
/// evaluator's policy: its rows carry mu and the state's log sigma, which an identity-range
/// per-state head reads back unchanged, so sampling, execution and the cells are the head's own.
struct PyPolicy {
    policy: Py<PyAny>,
    head: ActionHead,
    obs_dim: usize,
    failure: Failure,
}

impl PyPolicy {
    fn call(&self, obs: &[f64], n: usize) -> PyResult<Vec<f64>> {
        let d = self.head.action_dim();
        Python::attach(|py| {
            let x = PyArray1::from_slice(py, obs).reshape([n, self.obs_dim])?;
            let out = self.policy.bind(py).call1((x,))?;
            let (mu, ls): (Bound<'_, PyAny>, Bound<'_, PyAny>) = out.extract().map_err(|_| {
                PyValueError::new_err("policy: expected it to return a pair (mu [B, d], log_std [B, d] or [d])")
            })?;
            let (mu, mu_shape) = f64_values(py, "policy: mu", &mu)?;
            if mu.len() != n * d {
                return Err(PyValueError::new_err(format!(
                    "policy: mu of shape {} for {n} observations, expected [{n}, {d}]",
                    shape_str(&mu_shape)
                )));
            }
            let (ls, ls_shape) = f64_values(py, "policy: log_std", &ls)?;
            let ls = match ls.len() {
                l if l == n * d => ls,
                l if l == d => ls.repeat(n),
                _ => {
                    return Err(PyValueError::new_err(format!(
                        "policy: log_std of shape {} for {n} observations, expected [{n}, {d}] or [{d}]",
                        shape_str(&ls_shape)
                    )));
                }
            };
            if let Some((i, x)) = mu.iter().chain(&ls).enumerate().find(|(_, x)| !x.is_finite()) {
                return Err(PyValueError::new_err(format!(
                    "policy: non-finite {} {x} at flat index {}",
                    if i < n * d { "mu" } else { "log_std" },
                    i % (n * d)
                )));
            }
            let mut rows = Vec::with_capacity(2 * n * d);
            for (m, l) in mu.chunks_exact(d).zip(ls.chunks_exact(d)) {
                rows.extend_from_slice(m);
                rows.extend_from_slice(l);
            }
            Ok(rows)
        })
    }
}

impl PolicyEval for PyPolicy {
    fn head(&self) -> &ActionHead {
        &self.head
    }
    fn log_std(&self) -> &[f64] {
        &[]
    }
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn action_dim(&self) -> usize {
        self.head.action_dim()
    }
    fn normalize_obs(&self, raw: &[f64], out: &mut [f64]) {
        out.copy_from_slice(raw);
    }
    fn actor_outputs_normalized(&self, obs: &[f64], n: usize) -> Vec<f64> {
        match self.call(obs, n) {
            Ok(rows) => rows,
            Err(e) => {
                self.failure.record(e);
                // Finite stand-in rows: the environment refuses the next step, so none is used.
                vec![0.0; 2 * n * self.head.action_dim()]
            }
        }
    }
    // The canonical evaluator reads neither the critic nor gSDE's features of a Python policy.
    fn values_normalized(&self, _obs: &[f64], n: usize) -> Vec<f64> {
        vec![f64::NAN; n]
    }
    fn features_normalized(&self, _obs: &[f64], _n: usize) -> Vec<f64> {
        Vec::new()
    }
}

/// How often the caller looks for a pending signal while the evaluation runs.
const SIGNAL_POLL: Duration = Duration::from_millis(50);

/// Runs `evaluate` on a thread of its own while this thread watches for signals. Python runs its
/// signal handlers only on the main thread, and the episodes run on other threads, so without the
/// watch a Ctrl-C would wait for the whole evaluation. Here the handler runs within
/// [`SIGNAL_POLL`]; what it raises (`KeyboardInterrupt`) is parked in `failure`, every
/// environment refuses its next step, and the caller raises it. A panic of the evaluation is
/// resumed on this thread.
fn run_interruptibly<T: Send>(evaluate: impl FnOnce() -> T + Send, failure: &Failure) -> T {
    std::thread::scope(|scope| {
        let (done, finished) = mpsc::channel();
        let worker = scope.spawn(move || {
            // The receiver outlives the worker (it is dropped after the join below).
            let _ = done.send(evaluate());
        });
        loop {
            match finished.recv_timeout(SIGNAL_POLL) {
                Ok(result) => {
                    let _ = worker.join();
                    return result;
                }
                Err(RecvTimeoutError::Timeout) => {
                    if !failure.is_set()
                        && let Err(e) = Python::attach(|py| py.check_signals())
                    {
                        failure.record(e);
                    }
                }
                Err(RecvTimeoutError::Disconnected) => match worker.join() {
                    Err(payload) => std::panic::resume_unwind(payload),
                    Ok(()) => unreachable!("the worker sends its result before it ends"),
                },
            }
        }
    })
}

/// The canonical evaluation of `policy` on Gymnasium environments (`bppo.diagnose`), as JSON: the
/// fields of `eval::canonical::PolicyEvaluation`, the result header of `bppo.eval/2`, and, for a
/// `FrozenPolicy`, its checkpoint and run.
///
/// `env`: one environment (`is_factory` false: episodes in turn, the policy called on one
/// observation at a time) or a zero-argument callable making one (an instance per episode, the
/// episodes of both modes side by side, the policy called on a batch per step); `spec`: `(name, obs_dim, low, high, control_dt,
/// max_episode_steps)` of those environments; `head`: required for a callable, and for a
/// `FrozenPolicy` only checked against its own.
#[pyfunction]
#[pyo3(signature = (policy, env, is_factory, spec, head=None, episodes=30, eval_seed=0, margin=0.05, sweep=Vec::new()))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn canonical_eval(
    py: Python<'_>,
    policy: &Bound<'_, PyAny>,
    env: Py<PyAny>,
    is_factory: bool,
    spec: (String, usize, Vec<f64>, Vec<f64>, f64, usize),
    head: Option<&str>,
    episodes: usize,
    eval_seed: u64,
    margin: f64,
    sweep: Vec<f64>,
) -> PyResult<String> {
    let (name, obs_dim, low, high, control_dt, max_episode_steps) = spec;
    if low.len() != high.len() || low.is_empty() {
        return Err(PyValueError::new_err(format!(
            "spec: action bounds of lengths {} and {}, expected equal and non-zero",
            low.len(),
            high.len()
        )));
    }
    if !(control_dt.is_finite() && control_dt > 0.0) {
        return Err(PyValueError::new_err(format!(
            "control_dt: got {control_dt}, expected a positive number of seconds"
        )));
    }
    let env_spec = EnvSpec {
        name: name.clone(),
        obs_dim,
        action_dim: low.len(),
        action_low: low.clone(),
        action_high: high.clone(),
        control_dt,
        max_episode_steps,
    };
    let failure = Failure::default();
    let factory = PyFactory { source: env, is_factory, spec: env_spec, failure: failure.clone() };
    let task = TaskSpec { name, options: Default::default() };
    let settings = eval::canonical::EvalSettings { episodes, eval_seed, margin };
    let frozen = policy.cast::<FrozenPolicy>().ok().map(|f| f.clone().unbind());
    let callable;
    let (subject, provenance): (&dyn PolicyEval, _) = match &frozen {
        Some(f) => {
            let run = f.get().run();
            let own = run.policy().head().kind;
            if let Some(h) = head
                && h != own.name()
            {
                return Err(PyValueError::new_err(format!(
                    "head: got {h:?}, but the checkpoint's head is {own:?}; leave head out for a loaded policy"
                )));
            }
            (run.policy(), Some((run.checkpoint_ref(), run.run_ref())))
        }
        None => {
            let Some(h) = head else {
                return Err(PyValueError::new_err(
                    "head: a policy callable must name the head it executes through: head='clip' or head='tanh'",
                ));
            };
            let kind: HeadKind = parse_enum("head", h)?;
            if !kind.has_latent_gaussian() {
                return Err(PyValueError::new_err(format!(
                    "head: got {h:?}, expected 'clip' or 'tanh' (a callable gives a Gaussian's mu and log_std)"
                )));
            }
            callable = PyPolicy {
                policy: policy.clone().unbind(),
                head: crate::rollout::gaussian_head(kind, low, high, true)?,
                obs_dim,
                failure: failure.clone(),
            };
            (&callable as &dyn PolicyEval, None)
        }
    };
    let detail = eval::canonical::Detail { sweep, per_dimension: true };
    let run = || eval::canonical::evaluate_policy(subject, &factory, &task, &settings, &detail);
    let evaluate = || {
        if is_factory {
            // An instance per episode, both modes side by side: the policy sees batches.
            eval::canonical::evaluate_policy_side_by_side(subject, &factory, &task, &settings, &detail)
        } else {
            // One environment object: one episode at a time, on one thread.
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .map_err(|e| eval::EvalError::Input(format!("starting the evaluation thread: {e}")))?;
            pool.install(run)
        }
    };
    let result = py.detach(|| run_interruptibly(evaluate, &failure));
    if let Some(e) = failure.take() {
        return Err(e);
    }
    let evaluation = result.map_err(|e| match e {
        eval::EvalError::Input(_) | eval::EvalError::Geometry(_) => value_error(e),
        other => PyRuntimeError::new_err(other.to_string()),
    })?;
    let mut v = serde_json::to_value(&evaluation).map_err(value_error)?;
    let header = eval::run::header(eval::results::EVAL_SCHEMA, &settings.to_json());
    let header = serde_json::to_value(&header).map_err(value_error)?;
    if let (Some(obj), Some(h)) = (v.as_object_mut(), header.as_object()) {
        for (k, x) in h {
            obj.insert(k.clone(), x.clone());
        }
        let (checkpoint, run) = match provenance {
            Some((c, r)) => {
                (serde_json::to_value(c).map_err(value_error)?, serde_json::to_value(r).map_err(value_error)?)
            }
            None => (serde_json::Value::Null, serde_json::Value::Null),
        };
        obj.insert("checkpoint".into(), checkpoint);
        obj.insert("run".into(), run);
        obj.insert("head".into(), serde_json::Value::from(subject.head().kind.name()));
    }
    serde_json::to_string(&v).map_err(value_error)
}
