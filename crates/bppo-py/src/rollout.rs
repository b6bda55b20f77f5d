//! The trainer's per-iteration geometry for Python trainers (`bppo.sb3.GeometryCallback`,
//! `bppo.cleanrl_ppo`): the same Rust functions as `bppo train`'s metrics, on a batch of states.

use std::collections::BTreeMap;

use geometry::cells::{MeanStatistics, PolicyBatch};
use geometry::maps::SquashMap;
use numpy::{PyArrayMethods, PyUntypedArrayMethods};
use ppo::head::{ActionHead, HeadKind, LogStdKind, StateLogStd};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::convert::*;

/// The head of a Gaussian policy given as `(mu, log sigma)` on the box `[low, high]`:
/// `per_state`, rows carry each state's log sigma after its means, read back unchanged by a clamp
/// to the whole finite range; otherwise the shared vector. The squash map only names the map whose
/// Jacobian defines H(a), which neither the evaluator nor these metrics read; tanh11's affine
/// image onto any box is the executed action of either map, to the bit.
pub(crate) fn gaussian_head(kind: HeadKind, low: Vec<f64>, high: Vec<f64>, per_state: bool) -> PyResult<ActionHead> {
    if !kind.has_latent_gaussian() {
        return Err(PyValueError::new_err(format!(
            "head: got {:?}, expected 'clip' or 'tanh' (a Gaussian given by mu and log_std)",
            kind.name()
        )));
    }
    let mut head =
        ActionHead::new(kind, SquashMap::Tanh11, low, high, None).map_err(|e| value_error(format!("box: {e}")))?;
    if per_state {
        head.state_log_std = Some(StateLogStd { kind: LogStdKind::StateClamp, min: f64::MIN, max: f64::MAX });
    }
    Ok(head)
}

/// The geometry `bppo train` records each iteration, of `mu` [N, d] and `log_std` [d] or [N, d]
/// under `head` (`clip`, `tanh`) on the box `low`, `high`: `p11`, `p10`, `p01` at the 5% margin in
/// the head's convention and `mean_abs_mu` (`ppo::metrics::RolloutGeometry`), `mean_log_std`
/// (`ppo::policy::mean_log_dispersion`), `abs_mu_p95` (`geometry::cells::MeanStatistics`), and,
/// given the `executed` actions [N, d] in the box, `realized_near_boundary`: the share of their
/// components within the same margin (`bppo eval`'s realized occupancy).
#[pyfunction]
#[pyo3(signature = (head, mu, log_std, low, high, executed=None))]
pub(crate) fn rollout_geometry(
    head: &str,
    mu: &Bound<'_, PyAny>,
    log_std: &Bound<'_, PyAny>,
    low: Vec<f64>,
    high: Vec<f64>,
    executed: Option<&Bound<'_, PyAny>>,
) -> PyResult<BTreeMap<&'static str, f64>> {
    let kind: HeadKind = parse_enum("head", head)?;
    let mu_arr = widened_f64("mu", mu)?;
    let ls_arr = widened_f64("log_std", log_std)?;
    let (mu_ro, ls_ro) = (mu_arr.readonly(), ls_arr.readonly());
    let (n, d) = policy_shapes(mu_ro.shape(), ls_ro.shape())?;
    if low.len() != d || high.len() != d {
        return Err(PyValueError::new_err(format!(
            "low, high: {} and {} bounds, expected d = {d} each",
            low.len(),
            high.len()
        )));
    }
    if n == 0 {
        return Err(PyValueError::new_err("mu: no states, expected at least one row"));
    }
    let (mu_flat, ls_flat) = (flat(&mu_ro), flat(&ls_ro));
    let per_state = ls_ro.shape().len() == 2;
    let head = gaussian_head(kind, low.clone(), high.clone(), per_state)?;
    let (rows, shared): (Vec<f64>, &[f64]) = if per_state {
        let mut rows = Vec::with_capacity(2 * n * d);
        for (m, l) in mu_flat.chunks_exact(d).zip(ls_flat.chunks_exact(d)) {
            rows.extend_from_slice(m);
            rows.extend_from_slice(l);
        }
        (rows, &[])
    } else {
        (mu_flat.to_vec(), &ls_flat)
    };
    let g = ppo::metrics::RolloutGeometry::compute(&head, &rows, shared, n);
    let (means, sigmas) = head.gaussian_rows(&rows, shared, n);
    let batch = PolicyBatch::new(&means, &sigmas, n, d).map_err(value_error)?;
    let bx =
        head.boundary().map_err(value_error)?.map(|b| b.outside_box()).unwrap_or(geometry::maps::ActionBox::SYMMETRIC);
    let stats = MeanStatistics::compute(&batch, bx);
    let mut out = BTreeMap::from([
        ("p11", g.p11),
        ("p10", g.p10),
        ("p01", g.p01),
        ("mean_abs_mu", g.mean_abs_mu),
        ("mean_log_std", ppo::policy::mean_log_dispersion(&head, shared, &rows, n)),
        ("abs_mu_p95", stats.abs_mu_p95),
        ("realized_near_boundary", f64::NAN),
    ]);
    if let Some(a) = executed {
        let arr = widened_f64("executed", a)?;
        let ro = arr.readonly();
        if ro.shape() != [n, d] {
            return Err(PyValueError::new_err(format!(
                "executed: shape {}, expected [{n}, {d}] like mu",
                shape_str(ro.shape())
            )));
        }
        let threshold = eval::canonical::head_occupancy_threshold(&head, 0.05).map_err(value_error)?;
        let near = flat(&ro)
            .iter()
            .enumerate()
            .filter(|(k, a)| eval::collect::normalized_action(**a, low[k % d], high[k % d]).abs() >= threshold)
            .count();
        out.insert("realized_near_boundary", near as f64 / (n * d) as f64);
    }
    Ok(out)
}
