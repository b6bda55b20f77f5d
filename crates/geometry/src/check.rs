//! The numerical self-check of the appendix ("Four-sample antithetic estimator for H(a)"), run by
//! `bppo entropy check`.
//!
//! On a fixed grid of one-dimensional latents (mu, sigma) and for K in 1, 2, 4, 8, 16, 32 it
//! repeats the K-sample estimator `repeats` times and compares its mean and standard deviation
//! with the quadrature reference:
//! * **no drift**: |mean_K - H_quad| <= 5 SE (SE = std_K / sqrt(repeats)), for H(a) and both gradients;
//! * **1/sqrt(K) shrinkage**: for K >= 4, the ratio std_K sqrt(K/2) / std_2 is 1 within 5 of its
//!   standard errors (K/2 i.i.d. antithetic pairs make it exactly 1 in expectation; the relative
//!   standard error of a sample std is sqrt((kurtosis - 1) / (4 n)) by the delta method, with the
//!   sample kurtosis). K = 1 is a single plain draw, which one antithetic pair cannot be worse than
//!   (Var of a pair mean = (Var + Cov)/2 <= Var): std_2 <= std_1 within the same 5-SE band;
//! * **quadrature agreement**: adaptive Gauss-Kronrod agrees with the fine trapezoidal rule to
//!   1e-12 on the whole grid, and with 150-node Gauss-Hermite to 1e-12 for sigma <= 1 (Gauss-Hermite
//!   is reported but not required to agree for wider latents, where it converges slowly);
//! * **stable Jacobian**: the softplus form is finite at every tested u, equals the naive
//!   log(1 - tanh^2 u) to 1e-12 for |u| <= 5, and matches 2 (log 2 - |u|) to 1e-12 relative for
//!   |u| >= 20, where the naive form is -inf.
//!
//! Random draws: for grid point g and sample count K the stream is
//! `ChaCha8Rng::seed_from_u64(seed)` with `set_stream(64 g + K)`; each repeat draws ceil(K/2)
//! (antithetic) or 1 (K = 1) standard normals with `rand_distr::StandardNormal`.

// `!(x <= tol)` is deliberate throughout: a NaN must count as a failure.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::entropy::{
    QuadratureMethod, antithetic_executed_entropy_into, executed_entropy_component, sampled_executed_entropy_into,
};
use crate::maps::{SquashMap, log_jacobian_01, log_jacobian_11, naive_log_jacobian_11};

/// Sample counts swept by the check.
pub const CHECK_SAMPLE_COUNTS: [usize; 6] = [1, 2, 4, 8, 16, 32];
/// Latent means of the grid.
pub const CHECK_MUS: [f64; 4] = [0.0, 0.75, 1.5, 3.0];
/// Latent standard deviations of the grid.
pub const CHECK_SIGMAS: [f64; 4] = [0.1, 0.5, 1.0, 2.0];
/// Latents at which the stable and naive log-Jacobians are compared.
pub const CHECK_JACOBIAN_US: [f64; 10] = [0.0, 0.5, 2.0, 5.0, 10.0, 19.0, 20.0, 50.0, 1e3, -1e3];

/// Mean and standard deviation of one estimated quantity against its quadrature value.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EstimateSummary {
    pub mean: f64,
    pub std: f64,
    pub quadrature: f64,
    /// (mean - quadrature) / (std / sqrt(repeats)); 0 when std = 0 and the mean is exact.
    pub z: f64,
    /// Relative standard error of `std`, sqrt((kurtosis - 1) / (4 repeats)).
    pub std_rel_se: f64,
}

/// One (grid point, K) cell of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EstimatorRow {
    pub mu: f64,
    pub sigma: f64,
    pub k: usize,
    pub entropy: EstimateSummary,
    pub grad_mu: EstimateSummary,
    pub grad_log_std: EstimateSummary,
    /// std_K sqrt(K/2) / std_2 for the entropy (1 under exact 1/sqrt(K) shrinkage); None for K = 1.
    pub std_ratio_to_k2: Option<f64>,
    /// Allowed |ratio - 1|: 5 sqrt(rel_se_K^2 + rel_se_2^2); None for K <= 2.
    pub std_ratio_tolerance: Option<f64>,
}

/// Stable versus naive log-Jacobian at one u.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct JacobianRow {
    pub u: f64,
    pub stable_01: f64,
    pub stable_11: f64,
    /// log(1 - tanh^2 u); serialized as null when -inf.
    #[serde(serialize_with = "finite_or_null")]
    pub naive_11: f64,
}

fn finite_or_null<S: serde::Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    if v.is_finite() { s.serialize_f64(*v) } else { s.serialize_none() }
}

/// The whole self-check.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EntropyCheckReport {
    pub map: SquashMap,
    pub repeats: usize,
    pub seed: u64,
    pub rows: Vec<EstimatorRow>,
    /// max over the grid of |adaptive - trapezoid| for H(a) and both gradients.
    pub adaptive_vs_trapezoid_max_abs_diff: f64,
    /// max over grid points with sigma <= 1 of |adaptive - Gauss-Hermite|.
    pub adaptive_vs_gauss_hermite_max_abs_diff_sigma_le_1: f64,
    /// max over all grid points of |adaptive - Gauss-Hermite| (informational).
    pub adaptive_vs_gauss_hermite_max_abs_diff: f64,
    /// max over the grid of |H_quad(tanh11) - H_quad(tanh01) - log 2|.
    pub affine_shift_max_abs_err: f64,
    pub jacobian: Vec<JacobianRow>,
    /// One line per failed criterion; empty when the check passes.
    pub failures: Vec<String>,
    pub passed: bool,
}

fn summarize(xs: &[f64], quadrature: f64) -> EstimateSummary {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0);
    let std = var.sqrt();
    let se = std / n.sqrt();
    let err = mean - quadrature;
    let z = if se > 0.0 {
        err / se
    } else if err.abs() <= 1e-12 {
        0.0
    } else {
        f64::INFINITY.copysign(err)
    };
    let m2 = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    let m4 = xs.iter().map(|x| (x - mean).powi(4)).sum::<f64>() / n;
    let std_rel_se = if m2 > 0.0 { ((m4 / (m2 * m2) - 1.0).max(0.0) / (4.0 * n)).sqrt() } else { 0.0 };
    EstimateSummary { mean, std, quadrature, z, std_rel_se }
}

/// Runs the check with `repeats` estimator draws per (grid point, K) (20 000 by default in the CLI).
pub fn run_entropy_check(map: SquashMap, repeats: usize, seed: u64) -> EntropyCheckReport {
    assert!(repeats >= 2, "the check needs at least two repeats");
    let mut rows = Vec::new();
    let mut failures = Vec::new();
    let mut trap_diff = 0.0f64;
    let mut gh_diff_small = 0.0f64;
    let mut gh_diff = 0.0f64;
    let mut affine_err = 0.0f64;
    let mut g = 0u64;
    for &mu in &CHECK_MUS {
        for &sigma in &CHECK_SIGMAS {
            let ls = sigma.ln();
            let reference = executed_entropy_component(map, mu, ls, QuadratureMethod::Adaptive);
            let gh = executed_entropy_component(map, mu, ls, QuadratureMethod::GaussHermite);
            let tr = executed_entropy_component(map, mu, ls, QuadratureMethod::Trapezoid);
            let max_diff = |o: &crate::entropy::ExecutedEntropyComponent| {
                (reference.entropy - o.entropy)
                    .abs()
                    .max((reference.grad_mu - o.grad_mu).abs())
                    .max((reference.grad_log_std - o.grad_log_std).abs())
            };
            trap_diff = trap_diff.max(max_diff(&tr));
            gh_diff = gh_diff.max(max_diff(&gh));
            if sigma <= 1.0 {
                gh_diff_small = gh_diff_small.max(max_diff(&gh));
            }
            let h01 = executed_entropy_component(SquashMap::Tanh01, mu, ls, QuadratureMethod::Adaptive).entropy;
            let h11 = executed_entropy_component(SquashMap::Tanh11, mu, ls, QuadratureMethod::Adaptive).entropy;
            affine_err = affine_err.max((h11 - h01 - std::f64::consts::LN_2).abs());

            let mut std_k2: Option<(f64, f64)> = None;
            let mut std_k1: Option<(f64, f64)> = None;
            for &k in &CHECK_SAMPLE_COUNTS {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                rng.set_stream(64 * g + k as u64);
                let rows_drawn = if k == 1 { 1 } else { k / 2 };
                let mut eps = vec![0.0; rows_drawn];
                let (mut hs, mut gms, mut gss) =
                    (Vec::with_capacity(repeats), Vec::with_capacity(repeats), Vec::with_capacity(repeats));
                let (mut gm, mut gs) = ([0.0], [0.0]);
                for _ in 0..repeats {
                    for e in eps.iter_mut() {
                        *e = rng.sample(StandardNormal);
                    }
                    let h = if k == 1 {
                        sampled_executed_entropy_into(map, &[mu], &[ls], &eps, &mut gm, &mut gs)
                    } else {
                        antithetic_executed_entropy_into(map, &[mu], &[ls], &eps, &mut gm, &mut gs)
                    };
                    hs.push(h);
                    gms.push(gm[0]);
                    gss.push(gs[0]);
                }
                let row = EstimatorRow {
                    mu,
                    sigma,
                    k,
                    entropy: summarize(&hs, reference.entropy),
                    grad_mu: summarize(&gms, reference.grad_mu),
                    grad_log_std: summarize(&gss, reference.grad_log_std),
                    std_ratio_to_k2: None,
                    std_ratio_tolerance: None,
                };
                let mut row = row;
                if k == 1 {
                    std_k1 = Some((row.entropy.std, row.entropy.std_rel_se));
                }
                if k == 2 {
                    std_k2 = Some((row.entropy.std, row.entropy.std_rel_se));
                }
                if k >= 2 {
                    let (s2, r2) = std_k2.expect("K = 2 runs before larger K");
                    row.std_ratio_to_k2 =
                        Some(if s2 > 0.0 { row.entropy.std * (k as f64 / 2.0).sqrt() / s2 } else { 1.0 });
                    if k > 2 {
                        row.std_ratio_tolerance = Some(5.0 * (row.entropy.std_rel_se.powi(2) + r2 * r2).sqrt());
                    }
                }
                for (name, s) in [("H(a)", row.entropy), ("dH/dmu", row.grad_mu), ("dH/dlog sigma", row.grad_log_std)] {
                    if !(s.z.abs() <= 5.0) {
                        failures.push(format!(
                            "drift: {name} at mu={mu}, sigma={sigma}, K={k}: mean {:.6e} vs quadrature {:.6e} (z = {:.2})",
                            s.mean, s.quadrature, s.z
                        ));
                    }
                }
                if k >= 4 {
                    let r = row.std_ratio_to_k2.expect("set for K >= 2");
                    let tol = row.std_ratio_tolerance.expect("set for K > 2");
                    if !((r - 1.0).abs() <= tol) {
                        failures.push(format!(
                            "1/sqrt(K): at mu={mu}, sigma={sigma}, K={k}: std ratio {r:.4}, expected 1 +- {tol:.4}"
                        ));
                    }
                }
                rows.push(row);
            }
            if let (Some((s1, r1)), Some((s2, r2))) = (std_k1, std_k2)
                && s2 > s1 * (1.0 + 5.0 * (r1 * r1 + r2 * r2).sqrt())
            {
                failures.push(format!(
                    "antithetic: at mu={mu}, sigma={sigma}: std(K=2) {s2:.4e} exceeds std(K=1) {s1:.4e}"
                ));
            }
            g += 1;
        }
    }
    if !(trap_diff <= 1e-12) {
        failures.push(format!("quadrature: adaptive and trapezoid differ by {trap_diff:.3e}, expected <= 1e-12"));
    }
    if !(gh_diff_small <= 1e-12) {
        failures.push(format!(
            "quadrature: adaptive and Gauss-Hermite differ by {gh_diff_small:.3e} at sigma <= 1, expected <= 1e-12"
        ));
    }
    if affine_err > 1e-12 {
        failures.push(format!("affine: H(tanh11) - H(tanh01) differs from log 2 by {affine_err:.3e}"));
    }
    let mut jacobian = Vec::new();
    for &u in &CHECK_JACOBIAN_US {
        let row = JacobianRow {
            u,
            stable_01: log_jacobian_01(u),
            stable_11: log_jacobian_11(u),
            naive_11: naive_log_jacobian_11(u),
        };
        if !(row.stable_01.is_finite() && row.stable_11.is_finite()) {
            failures.push(format!("stable Jacobian not finite at u = {u}"));
        }
        if u.abs() <= 5.0 && !((row.stable_11 - row.naive_11).abs() <= 1e-12) {
            failures.push(format!("stable Jacobian {} differs from naive {} at u = {u}", row.stable_11, row.naive_11));
        }
        if u.abs() >= 20.0 {
            let asym = 2.0 * (std::f64::consts::LN_2 - u.abs());
            if !((row.stable_11 - asym).abs() <= 1e-12 * asym.abs()) {
                failures
                    .push(format!("stable Jacobian {} differs from 2(log 2 - |u|) = {asym} at u = {u}", row.stable_11));
            }
        }
        jacobian.push(row);
    }
    let passed = failures.is_empty();
    EntropyCheckReport {
        map,
        repeats,
        seed,
        rows,
        adaptive_vs_trapezoid_max_abs_diff: trap_diff,
        adaptive_vs_gauss_hermite_max_abs_diff_sigma_le_1: gh_diff_small,
        adaptive_vs_gauss_hermite_max_abs_diff: gh_diff,
        affine_shift_max_abs_err: affine_err,
        jacobian,
        failures,
        passed,
    }
}
