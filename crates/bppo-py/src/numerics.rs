//! The geometry and entropy functions: the four cells and their report, the entropies, the matched lambdas, temporal metrics.

use geometry::cells::PolicyBatch;
use geometry::entropy::EntropySummary;
use geometry::maps::{ActionMap, PerDimensionBox, SquashMap};
use geometry::margin::{AbsoluteMargin, RangeMargin};
use geometry::penalty::MeanPenalty;
use geometry::report::{GeometryReport, Margin};
use geometry::temporal::TemporalCounts;
use numpy::{PyArray1, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::convert::*;

/// The four cells, atoms (clip) and mean statistics of a policy batch at each margin
/// (`GeometryReport`, JSON, with the `map` it is reported under). `margins` are fractions of the
/// range in (0, 0.5); `absolute_margin` an absolute distance D from either bound (clip maps),
/// instead of `margins`; `box_bounds` `(low, high)` for a clip map onto a box that differs per
/// dimension (`PerDimensionBox`: reported as clip01 on each dimension's unit coordinates).
#[pyfunction]
#[pyo3(signature = (mu, log_std, map, margins=None, absolute_margin=None, box_bounds=None))]
pub(crate) fn geometry_report(
    py: Python<'_>,
    mu: &Bound<'_, PyAny>,
    log_std: &Bound<'_, PyAny>,
    map: &str,
    margins: Option<Vec<f64>>,
    absolute_margin: Option<f64>,
    box_bounds: Option<(Vec<f64>, Vec<f64>)>,
) -> PyResult<String> {
    let map: ActionMap = parse_enum("map", map)?;
    let (mu_ro, mu_shape) = f64_array("mu", mu)?;
    let (ls_ro, ls_shape) = f64_array("log_std", log_std)?;
    let (n, d) = policy_shapes(&mu_shape, &ls_shape)?;
    let bx = match box_bounds {
        None => None,
        Some(_) if absolute_margin.is_some() => {
            return Err(PyValueError::new_err(
                "absolute_margin with a per-dimension box: expected margins, fractions of each dimension's range",
            ));
        }
        Some((low, high)) => Some(PerDimensionBox::new(low, high).map_err(|e| value_error(format!("box: {e}")))?),
    };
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
    let (map, mu_flat, ls_flat) = match &bx {
        None => (map, mu_flat, ls_flat),
        Some(bx) => {
            let (map, mu, ls) =
                bx.clip_rows(map, &mu_flat, &ls_flat, d).map_err(|e| value_error(format!("box: {e}")))?;
            (map, mu.into(), ls.into())
        }
    };
    let (mu_s, ls_s): (&[f64], &[f64]) = (&mu_flat, &ls_flat);
    let json = py.detach(|| -> Result<String, String> {
        let batch = PolicyBatch::new(mu_s, ls_s, n, d).map_err(|e| e.to_string())?;
        let report = GeometryReport::compute(map.boundary(), &batch, &margins).map_err(|e| e.to_string())?;
        let mut v = serde_json::to_value(&report).map_err(|e| e.to_string())?;
        v["map"] = serde_json::Value::from(map.name());
        serde_json::to_string(&v).map_err(|e| e.to_string())
    });
    json.map_err(PyValueError::new_err)
}

/// Latent entropy H(u) and executed entropy H(a) with their gradients, by adaptive quadrature and
/// by the K-sample estimator (`EntropySummary`, JSON): `samples` = 1 (one plain draw) or an even
/// K (K/2 antithetic pairs, the appendix estimator), noise from ChaCha8 seeded with `seed`.
#[pyfunction]
#[pyo3(signature = (mu, log_std, map, samples=4, seed=0))]
pub(crate) fn entropy(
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
pub(crate) fn executed_entropy_estimate<'py>(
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
pub(crate) fn matched_lambdas(c_ent: f64, margin: f64) -> PyResult<(f64, f64)> {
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
pub(crate) fn temporal_metrics(
    episodes: Vec<Bound<'_, PyAny>>,
    control_period_s: f64,
    margin: f64,
) -> PyResult<String> {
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

/// The bppo condition that a Python trainer's `entropy` (`latent`, `executed`, `none`) and
/// `mean_penalty` (`tanh2`, `l2`, or none) name, resolved for `head` by the trainer's rule
/// (`ppo::objective::Objective::resolve`, which refuses H(a) for a clip head): `(condition,
/// lambda)`, lambda being `penalty_coef` or the coefficient matched to `ent_coef` (`None` without
/// a penalty). A mean penalty with `ent_coef = 0` needs an explicit `penalty_coef`: the matched
/// coefficient of no entropy is 0, which would silently train without the penalty.
#[pyfunction]
#[pyo3(signature = (entropy, mean_penalty, head, ent_coef, executed_samples=4, penalty_coef=None))]
pub(crate) fn resolve_objective(
    entropy: &str,
    mean_penalty: Option<&str>,
    head: &str,
    ent_coef: f64,
    executed_samples: usize,
    penalty_coef: Option<f64>,
) -> PyResult<(String, Option<f64>)> {
    use ppo::objective::{Condition, EntropyKind, Objective};
    let kind: EntropyKind = parse_enum("entropy", entropy)?;
    let penalty: Option<MeanPenalty> = mean_penalty.map(|p| parse_enum("mean_penalty", p)).transpose()?;
    let head: ppo::head::HeadKind = parse_enum("head", head)?;
    if !(ent_coef.is_finite() && ent_coef >= 0.0) {
        return Err(PyValueError::new_err(format!("ent_coef: got {ent_coef}, expected a finite value >= 0")));
    }
    if let Some(l) = penalty_coef
        && !(l.is_finite() && l >= 0.0)
    {
        return Err(PyValueError::new_err(format!("penalty_coef: got {l}, expected a finite value >= 0")));
    }
    let Some(condition) = Condition::ALL.iter().copied().find(|c| c.entropy() == kind && c.penalty() == penalty) else {
        return Err(PyValueError::new_err(format!(
            "entropy {entropy:?} with mean_penalty {:?}: no bppo condition has both; a mean-penalty condition has no \
             entropy term (entropy \"none\"), expected one of {}",
            mean_penalty.unwrap_or("none"),
            Condition::NAMES.join(", ")
        )));
    };
    if let Some(p) = penalty
        && penalty_coef.is_none()
        && ent_coef == 0.0
    {
        return Err(PyValueError::new_err(format!(
            "penalty_coef: mean_penalty {:?} with ent_coef = 0 has no matched lambda (it would be 0); give penalty_coef",
            p.name()
        )));
    }
    let objective =
        Objective::resolve(condition, head, ent_coef, executed_samples, penalty_coef).map_err(value_error)?;
    Ok((condition.name().to_string(), objective.penalty.map(|(_, l)| l)))
}
