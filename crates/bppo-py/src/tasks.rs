//! The native tasks as Python objects (`Task`, `VecTask`), the canonical reset seeds and noise, the head's executed action.

use std::collections::BTreeMap;
use std::sync::Mutex;

use envs::{Env, EnvFactory, TaskSpec};
use mujoco_tasks::{MujocoTask, TaskRegistry, make_mujoco_task};
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

use crate::convert::*;

/// One task instance (`bppo env list` names), stepped with executed actions inside its box.
pub(crate) enum Instance {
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

pub(crate) fn action_slice<'py>(name: &str, obj: &'py Bound<'py, PyAny>, dims: &[usize]) -> PyResult<Vec<f64>> {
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

pub(crate) fn check_box(name: &str, a: &[f64], lo: &[f64], hi: &[f64]) -> PyResult<()> {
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
pub(crate) type StepResult<'py> = (Vector<'py>, f64, bool, bool, bool);

/// A native bppo task: `reset(seed)` is a pure function of the seed; `step(action)` takes an
/// executed action inside `action_low`..`action_high` and returns
/// `(obs, reward, terminated, truncated, unstable)`.
#[pyclass(module = "bppo._native")]
pub(crate) struct Task {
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
pub(crate) struct VecTask {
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
pub(crate) fn reset_seed(eval_seed: u64, episode: u64) -> u64 {
    eval::protocol::reset_seed(eval_seed, eval::protocol::Stream::Canonical, episode)
}

/// The standard-normal action noise of canonical episode `episode` of evaluation seed
/// `eval_seed`, drawn `d` per step in dimension order, as `bppo eval` draws it.
#[pyclass(module = "bppo._native")]
pub(crate) struct NormalStream {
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
pub(crate) fn execute<'py>(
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
pub(crate) fn task_names() -> Vec<&'static str> {
    mujoco_tasks::task_list().iter().map(|t| t.name).collect()
}
