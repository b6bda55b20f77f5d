//! `bppo._native`: the Python extension module of the `bppo` package.
//!
//! Every number comes from the workspace crates (`geometry`, `envs`, `mujoco-tasks`); this crate
//! only converts arrays and errors. Results that the CLI also prints are returned as the same
//! serde JSON the CLI writes, so the Python package and `bppo ... --json` agree bit for bit; the
//! Python layer turns them into dataclasses. Bad input raises `ValueError` naming the argument.
//! Long computations and environment steps run with the GIL released.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::sync::Mutex;

use envs::{Env, EnvFactory, TaskSpec};
use geometry::cells::PolicyBatch;
use geometry::entropy::EntropySummary;
use geometry::maps::{ActionMap, SquashMap};
use geometry::margin::{AbsoluteMargin, RangeMargin};
use geometry::penalty::MeanPenalty;
use geometry::report::{GeometryReport, Margin};
use geometry::temporal::TemporalCounts;
use mujoco_tasks::{MujocoTask, TaskRegistry, make_mujoco_task};
use numpy::{PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

/// A float64 NumPy vector and matrix handed to Python.
type Vector<'py> = Bound<'py, PyArray1<f64>>;
type Matrix<'py> = Bound<'py, PyArray2<f64>>;

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// A failure of the environment itself (not of the caller's input).
fn env_failure(e: envs::EnvError) -> PyErr {
    PyRuntimeError::new_err(e.to_string())
}

fn f64_array<'py>(
    name: &str,
    obj: &'py Bound<'py, PyAny>,
) -> PyResult<(numpy::PyReadonlyArrayDyn<'py, f64>, Vec<usize>)> {
    let Ok(arr) = obj.cast::<PyArrayDyn<f64>>() else {
        let dtype = obj.getattr("dtype").map(|d| d.to_string()).unwrap_or_else(|_| obj.get_type().to_string());
        return Err(PyValueError::new_err(format!("{name}: expected a float64 NumPy array, got {dtype}")));
    };
    let ro = arr.readonly();
    let shape = ro.shape().to_vec();
    Ok((ro, shape))
}

/// The array's values in C (row-major) order: borrowed when C-contiguous, else copied.
/// (`as_slice` also accepts Fortran-ordered arrays, in memory order, so contiguity is checked first.)
fn flat<'a>(ro: &'a numpy::PyReadonlyArrayDyn<'_, f64>) -> Cow<'a, [f64]> {
    if ro.is_c_contiguous()
        && let Ok(s) = ro.as_slice()
    {
        return Cow::Borrowed(s);
    }
    Cow::Owned(ro.as_array().iter().copied().collect())
}

fn shape_str(s: &[usize]) -> String {
    format!("[{}]", s.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(", "))
}

/// Checks MU [N, d] and LS [d] or [N, d]; returns (N, d).
fn policy_shapes(mu: &[usize], ls: &[usize]) -> PyResult<(usize, usize)> {
    if mu.len() != 2 {
        return Err(PyValueError::new_err(format!("mu: shape {}, expected a 2-D array [N, d]", shape_str(mu))));
    }
    let (n, d) = (mu[0], mu[1]);
    if !(ls == [d] || ls == [n, d]) {
        return Err(PyValueError::new_err(format!(
            "log_std: shape {}, expected [{d}] or [{n}, {d}] to match mu {}",
            shape_str(ls),
            shape_str(mu)
        )));
    }
    Ok((n, d))
}

fn parse_enum<T: std::str::FromStr>(name: &str, s: &str) -> PyResult<T>
where
    T::Err: std::fmt::Display,
{
    s.parse::<T>().map_err(|e| PyValueError::new_err(format!("{name}: {e}")))
}

/// The four cells, atoms (clip) and mean statistics of a policy batch at each margin
/// (`GeometryReport`, JSON). `margins` are fractions of the range in (0, 0.5);
/// `absolute_margin` an absolute distance D from either bound (clip maps), instead of `margins`.
#[pyfunction]
#[pyo3(signature = (mu, log_std, map, margins=None, absolute_margin=None))]
fn geometry_report(
    py: Python<'_>,
    mu: &Bound<'_, PyAny>,
    log_std: &Bound<'_, PyAny>,
    map: &str,
    margins: Option<Vec<f64>>,
    absolute_margin: Option<f64>,
) -> PyResult<String> {
    let map: ActionMap = parse_enum("map", map)?;
    let (mu_ro, mu_shape) = f64_array("mu", mu)?;
    let (ls_ro, ls_shape) = f64_array("log_std", log_std)?;
    let (n, d) = policy_shapes(&mu_shape, &ls_shape)?;
    let margins: Vec<Margin> = match (margins, absolute_margin) {
        (Some(_), Some(_)) => {
            return Err(PyValueError::new_err("margins and absolute_margin: give one of them, not both"));
        }
        (None, Some(a)) => {
            let m = AbsoluteMargin::new(a).map_err(|e| value_error(format!("absolute_margin: {e}")))?;
            m.check_fits(&map.action_box()).map_err(|e| value_error(format!("absolute_margin: {e}")))?;
            vec![Margin::Absolute(m)]
        }
        (ms, None) => {
            let ms = ms.unwrap_or_else(|| vec![RangeMargin::paper_default().fraction()]);
            if ms.is_empty() {
                return Err(PyValueError::new_err("margins: empty list, expected at least one margin in (0, 0.5)"));
            }
            ms.into_iter()
                .map(|m| RangeMargin::new(m).map(Margin::Range).map_err(value_error))
                .collect::<PyResult<_>>()?
        }
    };
    let (mu_flat, ls_flat) = (flat(&mu_ro), flat(&ls_ro));
    let (mu_s, ls_s): (&[f64], &[f64]) = (&mu_flat, &ls_flat);
    let json = py.detach(|| -> Result<String, String> {
        let batch = PolicyBatch::new(mu_s, ls_s, n, d).map_err(|e| e.to_string())?;
        let report = GeometryReport::compute(map.boundary(), &batch, &margins).map_err(|e| e.to_string())?;
        serde_json::to_string(&report).map_err(|e| e.to_string())
    });
    json.map_err(PyValueError::new_err)
}

/// Latent entropy H(u) and executed entropy H(a) with their gradients, by adaptive quadrature and
/// by the K-sample estimator (`EntropySummary`, JSON): `samples` = 1 (one plain draw) or an even
/// K (K/2 antithetic pairs, the appendix estimator), noise from ChaCha8 seeded with `seed`.
#[pyfunction]
#[pyo3(signature = (mu, log_std, map, samples=4, seed=0))]
fn entropy(
    py: Python<'_>,
    mu: &Bound<'_, PyAny>,
    log_std: &Bound<'_, PyAny>,
    map: &str,
    samples: usize,
    seed: u64,
) -> PyResult<String> {
    let map: SquashMap = parse_enum("map", map)?;
    let (mu_ro, mu_shape) = f64_array("mu", mu)?;
    let (ls_ro, ls_shape) = f64_array("log_std", log_std)?;
    let (n, d) = policy_shapes(&mu_shape, &ls_shape)?;
    let (mu_flat, ls_flat) = (flat(&mu_ro), flat(&ls_ro));
    let (mu_s, ls_s): (&[f64], &[f64]) = (&mu_flat, &ls_flat);
    let json = py.detach(|| -> Result<String, String> {
        let batch = PolicyBatch::new(mu_s, ls_s, n, d).map_err(|e| e.to_string())?;
        let summary = EntropySummary::compute(map, &batch, samples, seed).map_err(|e| e.to_string())?;
        serde_json::to_string(&summary).map_err(|e| e.to_string())
    });
    json.map_err(PyValueError::new_err)
}

/// The appendix's antithetic estimator of H(a) (`eq:hamean`) per state on given noise: `mu` [N, d],
/// `log_std` [d] or [N, d], `noise` [N, M, d] standard normals (the K = 2M samples are
/// `mu +- sigma e`). Returns (values [N], dH/dmu [N, d], dH/dlog sigma [N, d]).
#[pyfunction]
fn executed_entropy_estimate<'py>(
    py: Python<'py>,
    mu: &Bound<'py, PyAny>,
    log_std: &Bound<'py, PyAny>,
    noise: &Bound<'py, PyAny>,
    map: &str,
) -> PyResult<(Vector<'py>, Matrix<'py>, Matrix<'py>)> {
    let map: SquashMap = parse_enum("map", map)?;
    let (mu_ro, mu_shape) = f64_array("mu", mu)?;
    let (ls_ro, ls_shape) = f64_array("log_std", log_std)?;
    let (eps_ro, eps_shape) = f64_array("noise", noise)?;
    let (n, d) = policy_shapes(&mu_shape, &ls_shape)?;
    if eps_shape.len() != 3 || eps_shape[0] != n || eps_shape[2] != d || eps_shape[1] == 0 {
        return Err(PyValueError::new_err(format!(
            "noise: shape {}, expected [N, M, d] = [{n}, M >= 1, {d}] (M = K/2 antithetic pairs)",
            shape_str(&eps_shape)
        )));
    }
    let m = eps_shape[1];
    let (mu_flat, ls_flat, eps_flat) = (flat(&mu_ro), flat(&ls_ro), flat(&eps_ro));
    let shared = ls_shape.len() == 1;
    let mut values = vec![0.0; n];
    let (mut grad_mu, mut grad_ls) = (vec![0.0; n * d], vec![0.0; n * d]);
    for s in 0..n {
        let ls = if shared { &ls_flat[..] } else { &ls_flat[s * d..(s + 1) * d] };
        values[s] = geometry::entropy::antithetic_executed_entropy_into(
            map,
            &mu_flat[s * d..(s + 1) * d],
            ls,
            &eps_flat[s * m * d..(s + 1) * m * d],
            &mut grad_mu[s * d..(s + 1) * d],
            &mut grad_ls[s * d..(s + 1) * d],
        );
    }
    let to2 = |v: Vec<f64>| PyArray1::from_vec(py, v).reshape([n, d]);
    Ok((PyArray1::from_vec(py, values), to2(grad_mu)?, to2(grad_ls)?))
}

/// The mean-penalty coefficients lambda matched to `c_ent` at `margin`: the
/// penalty's mean force equals H(a)'s (`eq:hamean`) at the margin's latent threshold (`eq:ustar`).
/// Returns (tanh2, l2).
#[pyfunction]
#[pyo3(signature = (c_ent, margin=0.05))]
fn matched_lambdas(c_ent: f64, margin: f64) -> PyResult<(f64, f64)> {
    if !(c_ent.is_finite() && c_ent >= 0.0) {
        return Err(PyValueError::new_err(format!("c_ent: got {c_ent}, expected a finite value >= 0")));
    }
    let m = RangeMargin::new(margin).map_err(|e| value_error(format!("margin: {e}")))?;
    Ok((MeanPenalty::Tanh2.matched_lambda(c_ent, m), MeanPenalty::L2.matched_lambda(c_ent, m)))
}

/// Temporal metrics of executed actions in [-1, 1] (`TemporalMetrics`, JSON): flip rate
/// between the two margin bands, mean dwell time, mean |first difference|. `episodes` is a list
/// of [T, d] float64 arrays; `control_period_s` the seconds per step.
#[pyfunction]
#[pyo3(signature = (episodes, control_period_s, margin=0.05))]
fn temporal_metrics(episodes: Vec<Bound<'_, PyAny>>, control_period_s: f64, margin: f64) -> PyResult<String> {
    let m = RangeMargin::new(margin).map_err(|e| value_error(format!("margin: {e}")))?;
    if episodes.is_empty() {
        return Err(PyValueError::new_err("episodes: empty list, expected at least one [T, d] array"));
    }
    let mut counts: Option<TemporalCounts> = None;
    for (k, ep) in episodes.iter().enumerate() {
        let name = format!("episodes[{k}]");
        let (ro, shape) = f64_array(&name, ep)?;
        if shape.len() != 2 || shape[0] == 0 || shape[1] == 0 {
            return Err(PyValueError::new_err(format!(
                "{name}: shape {}, expected [T, d] with T, d >= 1",
                shape_str(&shape)
            )));
        }
        let c = match &mut counts {
            Some(c) => c,
            None => counts.insert(TemporalCounts::new(shape[1]).map_err(value_error)?),
        };
        c.add_episode(&flat(&ro), m).map_err(|e| value_error(format!("{name}: {e}")))?;
    }
    let metrics = counts.expect("at least one episode").finish(control_period_s).map_err(value_error)?;
    serde_json::to_string(&metrics).map_err(value_error)
}

/// One task instance (`bppo env list` names), stepped with executed actions inside its box.
enum Instance {
    Mujoco(Box<dyn MujocoTask>),
    Plain(Box<dyn Env>),
}

impl Instance {
    fn make(name: &str, options: BTreeMap<String, String>) -> PyResult<Instance> {
        let spec = TaskSpec { name: name.to_string(), options };
        match make_mujoco_task(&spec) {
            Ok(t) => Ok(Instance::Mujoco(t)),
            Err(mujoco_tasks::TaskError::Env(envs::EnvError::UnknownTask { .. })) => {
                Ok(Instance::Plain(TaskRegistry.make(&spec).map_err(value_error)?))
            }
            Err(e) => Err(value_error(e)),
        }
    }

    fn env(&mut self) -> &mut dyn Env {
        match self {
            Instance::Mujoco(t) => t.as_mut(),
            Instance::Plain(e) => e.as_mut(),
        }
    }

    fn env_ref(&self) -> &dyn Env {
        match self {
            Instance::Mujoco(t) => t.as_ref(),
            Instance::Plain(e) => e.as_ref(),
        }
    }
}

fn action_slice<'py>(name: &str, obj: &'py Bound<'py, PyAny>, dims: &[usize]) -> PyResult<Vec<f64>> {
    let (ro, shape) = f64_array(name, obj)?;
    if shape != dims {
        return Err(PyValueError::new_err(format!(
            "{name}: shape {}, expected {}",
            shape_str(&shape),
            shape_str(dims)
        )));
    }
    let v = flat(&ro).into_owned();
    if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(PyValueError::new_err(format!("{name}: non-finite entry {x} at flat index {i}")));
    }
    Ok(v)
}

fn check_box(name: &str, a: &[f64], lo: &[f64], hi: &[f64]) -> PyResult<()> {
    let d = lo.len();
    for (i, x) in a.iter().enumerate() {
        let j = i % d;
        if *x < lo[j] || *x > hi[j] {
            return Err(PyValueError::new_err(format!(
                "{name}: entry {x} at flat index {i} is outside the action box [{}, {}] of dimension {j}",
                lo[j], hi[j]
            )));
        }
    }
    Ok(())
}

/// (obs, reward, terminated, truncated, unstable).
type StepResult<'py> = (Vector<'py>, f64, bool, bool, bool);

/// A native bppo task: `reset(seed)` is a pure function of the seed; `step(action)` takes an
/// executed action inside `action_low`..`action_high` and returns
/// `(obs, reward, terminated, truncated, unstable)`.
#[pyclass(module = "bppo._native")]
struct Task {
    inner: Mutex<Instance>,
    name: String,
}

#[pymethods]
impl Task {
    #[new]
    #[pyo3(signature = (name, options=None))]
    fn new(name: &str, options: Option<BTreeMap<String, String>>) -> PyResult<Self> {
        Ok(Task { inner: Mutex::new(Instance::make(name, options.unwrap_or_default())?), name: name.to_string() })
    }

    #[getter]
    fn name(&self) -> &str {
        &self.name
    }

    /// (obs_dim, action_dim, action_low, action_high, control_dt, max_episode_steps).
    #[getter]
    fn spec(&self) -> (usize, usize, Vec<f64>, Vec<f64>, f64, usize) {
        let g = self.inner.lock().expect("task lock");
        let s = g.env_ref().spec();
        (s.obs_dim, s.action_dim, s.action_low.clone(), s.action_high.clone(), s.control_dt, s.max_episode_steps)
    }

    fn reset<'py>(&self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let obs = py.detach(|| {
            let mut g = self.inner.lock().expect("task lock");
            let mut obs = vec![0.0; g.env_ref().spec().obs_dim];
            g.env().reset(seed, &mut obs).map(|_| obs)
        });
        Ok(PyArray1::from_vec(py, obs.map_err(env_failure)?))
    }

    fn step<'py>(&self, py: Python<'py>, action: &Bound<'py, PyAny>) -> PyResult<StepResult<'py>> {
        let (d, lo, hi, obs_dim) = {
            let g = self.inner.lock().expect("task lock");
            let s = g.env_ref().spec();
            (s.action_dim, s.action_low.clone(), s.action_high.clone(), s.obs_dim)
        };
        let a = action_slice("action", action, &[d])?;
        check_box("action", &a, &lo, &hi)?;
        let (obs, out) = py.detach(|| {
            let mut g = self.inner.lock().expect("task lock");
            let mut obs = vec![0.0; obs_dim];
            let out = g.env().step(&a, &mut obs);
            (obs, out)
        });
        let out = out.map_err(env_failure)?;
        Ok((PyArray1::from_vec(py, obs), out.reward, out.terminated, out.truncated, out.unstable))
    }

    /// The simulator state (qpos, qvel, act) of a MuJoCo task.
    fn state<'py>(&self, py: Python<'py>) -> PyResult<(Vector<'py>, Vector<'py>, Vector<'py>)> {
        let g = self.inner.lock().expect("task lock");
        match &*g {
            Instance::Mujoco(t) => Ok((
                PyArray1::from_slice(py, t.qpos()),
                PyArray1::from_slice(py, t.qvel()),
                PyArray1::from_slice(py, t.act()),
            )),
            Instance::Plain(_) => {
                Err(PyValueError::new_err(format!("task {}: not a MuJoCo task, it has no state", self.name)))
            }
        }
    }

    /// Starts an episode from a captured MuJoCo state (e.g. dm_control's right after its reset).
    fn reset_to_state<'py>(
        &self,
        py: Python<'py>,
        qpos: &Bound<'py, PyAny>,
        qvel: &Bound<'py, PyAny>,
        act: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let as_vec = |name: &str, o: &Bound<'py, PyAny>| -> PyResult<Vec<f64>> {
            let (ro, shape) = f64_array(name, o)?;
            if shape.len() != 1 {
                return Err(PyValueError::new_err(format!(
                    "{name}: shape {}, expected a 1-D array",
                    shape_str(&shape)
                )));
            }
            Ok(flat(&ro).into_owned())
        };
        let (q, v, a) = (as_vec("qpos", qpos)?, as_vec("qvel", qvel)?, as_vec("act", act)?);
        let mut g = self.inner.lock().expect("task lock");
        match &mut *g {
            Instance::Mujoco(t) => {
                let mut obs = vec![0.0; t.spec().obs_dim];
                t.reset_to_state(&q, &v, &a, &mut obs).map_err(value_error)?;
                Ok(PyArray1::from_vec(py, obs))
            }
            Instance::Plain(_) => {
                Err(PyValueError::new_err(format!("task {}: not a MuJoCo task, it has no state", self.name)))
            }
        }
    }
}

/// N instances of one task stepped on a private pool of threads with the GIL released.
///
/// Autoreset is Gymnasium's next-step mode: after an instance's episode ends, its next `step`
/// ignores that instance's action, resets it (with the next seed of its own sequence) and
/// returns the first observation with reward 0 and both flags false.
#[pyclass(module = "bppo._native")]
struct VecTask {
    instances: Mutex<Vec<Instance>>,
    /// Per instance: the seed of its next reset, and whether its last step ended an episode.
    seeds: Mutex<Vec<(u64, bool)>>,
    pool: rayon::ThreadPool,
    obs_dim: usize,
    action_dim: usize,
    low: Vec<f64>,
    high: Vec<f64>,
}

#[pymethods]
impl VecTask {
    #[new]
    #[pyo3(signature = (name, num_envs, options=None, threads=0))]
    fn new(name: &str, num_envs: usize, options: Option<BTreeMap<String, String>>, threads: usize) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs: got 0, expected at least 1"));
        }
        let options = options.unwrap_or_default();
        let instances = (0..num_envs).map(|_| Instance::make(name, options.clone())).collect::<PyResult<Vec<_>>>()?;
        let s = instances[0].env_ref().spec().clone();
        let threads =
            if threads == 0 { std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1) } else { threads };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.min(num_envs))
            .build()
            .map_err(|e| PyRuntimeError::new_err(format!("starting the environment threads: {e}")))?;
        Ok(VecTask {
            instances: Mutex::new(instances),
            seeds: Mutex::new(vec![(0, false); num_envs]),
            pool,
            obs_dim: s.obs_dim,
            action_dim: s.action_dim,
            low: s.action_low,
            high: s.action_high,
        })
    }

    /// Resets instance i with `seeds[i]`; later autoresets of instance i use seeds[i] + 1, + 2, ...
    fn reset<'py>(&self, py: Python<'py>, seeds: Vec<u64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let n = self.instances.lock().expect("vector lock").len();
        if seeds.len() != n {
            return Err(PyValueError::new_err(format!(
                "seeds: {} values, expected one per environment ({n})",
                seeds.len()
            )));
        }
        let obs_dim = self.obs_dim;
        let obs = py.detach(|| {
            let mut guard = self.instances.lock().expect("vector lock");
            let inst: &mut Vec<Instance> = &mut guard;
            let mut obs = vec![0.0; n * obs_dim];
            let results: Vec<envs::Result<()>> = self.pool.install(|| {
                use rayon::prelude::*;
                inst.par_iter_mut()
                    .zip(obs.par_chunks_mut(obs_dim))
                    .zip(&seeds)
                    .map(|((e, o), s)| e.env().reset(*s, o))
                    .collect()
            });
            *self.seeds.lock().expect("seed lock") = seeds.iter().map(|s| (s.wrapping_add(1), false)).collect();
            results.into_iter().collect::<envs::Result<()>>().map(|_| obs)
        });
        PyArray1::from_vec(py, obs.map_err(env_failure)?).reshape([n, obs_dim])
    }

    /// Steps every instance: returns (obs [N, obs_dim], rewards [N], terminated [N], truncated [N]).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>, Vec<bool>, Vec<bool>)> {
        let n = self.instances.lock().expect("vector lock").len();
        let (d, obs_dim) = (self.action_dim, self.obs_dim);
        let a = action_slice("actions", actions, &[n, d])?;
        check_box("actions", &a, &self.low, &self.high)?;
        let (failed, obs, rew, term, trunc) = py.detach(|| {
            let mut guard = self.instances.lock().expect("vector lock");
            let inst: &mut Vec<Instance> = &mut guard;
            let mut seed_guard = self.seeds.lock().expect("seed lock");
            let seeds: &mut Vec<(u64, bool)> = &mut seed_guard;
            let mut obs = vec![0.0; n * obs_dim];
            let mut out = vec![(0.0, false, false); n];
            let results: Vec<envs::Result<()>> = self.pool.install(|| {
                use rayon::prelude::*;
                inst.par_iter_mut()
                    .zip(obs.par_chunks_mut(obs_dim))
                    .zip(a.par_chunks(d))
                    .zip(seeds.par_iter_mut())
                    .zip(out.par_iter_mut())
                    .map(|((((e, o), act), seed), r)| {
                        if seed.1 {
                            e.env().reset(seed.0, o)?;
                            *seed = (seed.0.wrapping_add(1), false);
                            *r = (0.0, false, false);
                        } else {
                            let s = e.env().step(act, o)?;
                            seed.1 = s.done();
                            *r = (s.reward, s.terminated, s.truncated);
                        }
                        Ok(())
                    })
                    .collect()
            });
            let failed = results.into_iter().collect::<envs::Result<()>>().err();
            (
                failed,
                obs,
                out.iter().map(|r| r.0).collect::<Vec<_>>(),
                out.iter().map(|r| r.1).collect::<Vec<_>>(),
                out.iter().map(|r| r.2).collect::<Vec<_>>(),
            )
        });
        if let Some(e) = failed {
            return Err(env_failure(e));
        }
        Ok((PyArray1::from_vec(py, obs).reshape([n, obs_dim])?, PyArray1::from_vec(py, rew), term, trunc))
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.instances.lock().expect("vector lock").len()
    }
}

/// The reset seed of canonical episode `episode` of evaluation seed `eval_seed` (`docs/seeds.md`,
/// protocol `canonical-v1`): what `bppo eval` resets episode `episode` with.
#[pyfunction]
fn reset_seed(eval_seed: u64, episode: u64) -> u64 {
    eval::protocol::reset_seed(eval_seed, eval::protocol::Stream::Canonical, episode)
}

/// The standard-normal action noise of canonical episode `episode` of evaluation seed
/// `eval_seed`, drawn `d` per step in dimension order, as `bppo eval` draws it.
#[pyclass(module = "bppo._native")]
struct NormalStream {
    rng: Mutex<rand_chacha::ChaCha8Rng>,
}

#[pymethods]
impl NormalStream {
    #[new]
    fn new(eval_seed: u64, episode: u64) -> Self {
        let rng = eval::protocol::noise_rng(eval_seed, eval::protocol::Stream::Canonical, episode);
        NormalStream { rng: Mutex::new(rng) }
    }

    fn normals<'py>(&self, py: Python<'py>, d: usize) -> Bound<'py, PyArray1<f64>> {
        use rand::RngExt;
        let mut rng = self.rng.lock().expect("noise lock");
        let v: Vec<f64> = (0..d).map(|_| rng.sample(rand_distr::StandardNormal)).collect();
        PyArray1::from_vec(py, v)
    }
}

/// The executed action of latent `u` under `head` ("tanh": the affine image of tanh onto
/// [low, high]; "clip": clipping onto it).
#[pyfunction]
fn execute<'py>(
    py: Python<'py>,
    head: &str,
    u: &Bound<'py, PyAny>,
    low: f64,
    high: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (ro, shape) = f64_array("u", u)?;
    if shape.len() != 1 {
        return Err(PyValueError::new_err(format!("u: shape {}, expected a 1-D array", shape_str(&shape))));
    }
    let u = flat(&ro);
    let y: Vec<f64> = match head {
        "tanh" => {
            let m = geometry::maps::TanhAffine::new(low, high).map_err(|e| value_error(format!("low, high: {e}")))?;
            u.iter().map(|&x| m.apply(x)).collect()
        }
        "clip" => {
            let m = geometry::maps::Clip::new(low, high).map_err(|e| value_error(format!("low, high: {e}")))?;
            u.iter().map(|&x| m.apply(x)).collect()
        }
        other => return Err(PyValueError::new_err(format!("head: got {other:?}, expected \"tanh\" or \"clip\""))),
    };
    Ok(PyArray1::from_vec(py, y))
}

/// The names of the tasks this build knows (`bppo env list`).
#[pyfunction]
fn task_names() -> Vec<&'static str> {
    mujoco_tasks::task_list().iter().map(|t| t.name).collect()
}

/// Records the interpreter that imported bppo and where it found dm_control, myosuite and myo_sim
/// (`None`: not installed), so the native tasks read their models from that environment.
#[pyfunction]
fn register_host(python: std::path::PathBuf, packages: BTreeMap<String, Option<std::path::PathBuf>>) {
    gym_bridge::python::register_host(python, packages);
}

/// The `bppo` command line (the same code as the native executable): `argv[0]` is the program
/// name; `launcher` is the command a study's jobs run (`[python, "-m", "bppo"]`). Returns the
/// exit status. The GIL is released while it runs.
#[pyfunction]
fn cli_main(py: Python<'_>, argv: Vec<std::ffi::OsString>, launcher: Vec<std::ffi::OsString>) -> PyResult<u8> {
    let mut launcher = launcher.into_iter();
    let program =
        launcher.next().ok_or_else(|| PyValueError::new_err("launcher is empty; expected [program, args...]"))?;
    let command = study::BppoCommand { program: program.into(), leading_args: launcher.collect() };
    Ok(py.detach(|| {
        let code = bppo_cli::run(argv, command).0;
        use std::io::Write;
        // The native executable's runtime flushes stdout at exit; inside Python nothing else will.
        let _ = std::io::stdout().flush();
        code
    }))
}

/// A frozen checkpoint of a bppo run (its SHA-256 checked against `checkpoints.sha256`) as a
/// policy on raw observations: the frozen observation normaliser, the actor, the head.
#[pyclass(frozen)]
struct FrozenPolicy {
    run: eval::run::FrozenRun,
}

impl FrozenPolicy {
    fn normalized(&self, obs: &Bound<'_, PyAny>) -> PyResult<(Vec<f64>, usize)> {
        let policy = self.run.policy();
        let (ro, shape) = f64_array("obs", obs)?;
        if shape.len() != 2 || shape[1] != policy.obs_dim() {
            return Err(PyValueError::new_err(format!(
                "obs: shape {}, expected [B, {}]",
                shape_str(&shape),
                policy.obs_dim()
            )));
        }
        let raw = flat(&ro);
        let mut z = vec![0.0; raw.len()];
        for (r, o) in raw.chunks(policy.obs_dim()).zip(z.chunks_mut(policy.obs_dim())) {
            policy.normalize_obs(r, o);
        }
        Ok((z, shape[0]))
    }
}

#[pymethods]
impl FrozenPolicy {
    #[new]
    #[pyo3(signature = (run_dir, step=None))]
    fn new(run_dir: std::path::PathBuf, step: Option<u64>) -> PyResult<Self> {
        let run = eval::run::FrozenRun::open(&run_dir, step).map_err(value_error)?;
        if run.config().exploration == ppo::gsde::Exploration::Gsde {
            return Err(PyValueError::new_err(format!(
                "run_dir: {} explores by gSDE, whose noise is not a per-state Gaussian of the actor alone; load_policy takes Gaussian and Beta heads without gSDE",
                run_dir.display()
            )));
        }
        Ok(Self { run })
    }

    /// The checkpoint's step.
    #[getter]
    fn step(&self) -> u64 {
        self.run.step
    }

    /// The head's name (`tanh`, `clip`, `beta`).
    #[getter]
    fn head(&self) -> String {
        self.run.policy().head().kind.to_string()
    }

    /// The run's condition (`latent`, `none`, `executed`, ...).
    #[getter]
    fn condition(&self) -> String {
        self.run.config().condition.to_string()
    }

    /// The task the run trained on.
    #[getter]
    fn task(&self) -> String {
        self.run.task().name.clone()
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        self.run.policy().obs_dim()
    }

    #[getter]
    fn action_dim(&self) -> usize {
        self.run.policy().action_dim()
    }

    /// The latent Gaussian of raw observations `obs` [B, obs_dim]: (mu [B, d], log sigma [B, d]).
    fn __call__<'py>(&self, py: Python<'py>, obs: &Bound<'py, PyAny>) -> PyResult<(Matrix<'py>, Matrix<'py>)> {
        let policy = self.run.policy();
        let head = policy.head();
        if !head.kind.has_latent_gaussian() {
            return Err(PyValueError::new_err(format!(
                "the checkpoint's head is {}, which has no latent Gaussian; use deterministic_actions",
                head.kind
            )));
        }
        let (z, n) = self.normalized(obs)?;
        let d = policy.action_dim();
        let out = policy.actor_outputs_normalized(&z, n);
        let (mu, ls) = head.gaussian_rows(&out, policy.log_std(), n);
        let ls: Vec<f64> =
            if ls.len() == d { ls.iter().copied().cycle().take(n * d).collect() } else { ls.into_owned() };
        Ok((PyArray1::from_vec(py, mu.into_owned()).reshape([n, d])?, PyArray1::from_vec(py, ls).reshape([n, d])?))
    }

    /// The executed deterministic actions (the head's map of the mean, the Beta mean) of raw
    /// observations `obs` [B, obs_dim]: what `bppo eval`'s deterministic episodes execute.
    fn deterministic_actions<'py>(
        &self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let policy = self.run.policy();
        let (z, n) = self.normalized(obs)?;
        let (d, w) = (policy.action_dim(), policy.head().actor_outputs());
        let out = policy.actor_outputs_normalized(&z, n);
        let mut actions = vec![0.0; n * d];
        for (row, a) in out.chunks_exact(w).zip(actions.chunks_exact_mut(d)) {
            policy.head().deterministic_action(row, a).map_err(value_error)?;
        }
        PyArray1::from_vec(py, actions).reshape([n, d])
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<FrozenPolicy>()?;
    m.add_function(wrap_pyfunction!(register_host, m)?)?;
    m.add("PYTHON_PACKAGES", gym_bridge::python::KNOWN_PACKAGES.to_vec())?;
    m.add_function(wrap_pyfunction!(cli_main, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_report, m)?)?;
    m.add_function(wrap_pyfunction!(entropy, m)?)?;
    m.add_function(wrap_pyfunction!(matched_lambdas, m)?)?;
    m.add_function(wrap_pyfunction!(executed_entropy_estimate, m)?)?;
    m.add_function(wrap_pyfunction!(temporal_metrics, m)?)?;
    m.add_function(wrap_pyfunction!(task_names, m)?)?;
    m.add_function(wrap_pyfunction!(reset_seed, m)?)?;
    m.add_function(wrap_pyfunction!(execute, m)?)?;
    m.add_class::<NormalStream>()?;
    m.add_class::<Task>()?;
    m.add_class::<VecTask>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
