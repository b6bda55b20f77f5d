//! A frozen bppo checkpoint as a Python policy (`bppo.load_policy`).

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::convert::*;

/// A frozen checkpoint of a bppo run (its SHA-256 checked against `checkpoints.sha256`) as a
/// policy on raw observations: the frozen observation normaliser, the actor, the head.
#[pyclass(frozen)]
pub(crate) struct FrozenPolicy {
    run: eval::run::FrozenRun,
}

impl FrozenPolicy {
    /// The checkpoint, for the evaluator.
    pub(crate) fn run(&self) -> &eval::run::FrozenRun {
        &self.run
    }

    fn normalized(&self, obs: &Bound<'_, PyAny>) -> PyResult<(Vec<f64>, usize)> {
        let policy = self.run.policy();
        let arr = widened_f64("obs", obs)?;
        let ro = arr.readonly();
        let shape = ro.shape().to_vec();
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

    /// The latent Gaussian of raw observations `obs` [B, obs_dim] (float64 or float32): (mu [B, d], log sigma [B, d]).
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
