//! Latent entropy H(u) and executed entropy H(a) = H(u) + E[log|det J_f(u)|] (`eq:ha`) of a
//! diagonal Gaussian latent N(mu, sigma^2) under a tanh map.
//!
//! Everything is summed over action dimensions for one state. Gradients are of H itself (not of
//! the loss -c_ent H) with respect to mu_i and log sigma_i.

use crate::maps::{SquashMap, log_sech2_and_tanh};
use crate::quadrature::{GaussHermite, gaussian_expectation_adaptive, gaussian_expectation_trapezoid};
use crate::special::HALF_LOG_2PI_E;

/// Latent Gaussian entropy H(u) = sum_i [log sigma_i + log(2 pi e)/2].
///
/// Its gradients (`eq:latentgrad`) are dH/dmu_i = 0 and dH/dlog sigma_i = 1, independent of the
/// current variance; see [`latent_entropy_grad_log_std`].
pub fn latent_entropy(log_std: &[f64]) -> f64 {
    log_std.iter().map(|l| l + HALF_LOG_2PI_E).sum()
}

/// dH(u)/dlog sigma_i = 1 for every i (`eq:latentgrad`); dH(u)/dmu_i = 0.
pub fn latent_entropy_grad_log_std(action_dim: usize) -> Vec<f64> {
    vec![1.0; action_dim]
}

/// A value of H(a) for one state with its gradients in mu and log sigma (length d each).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ExecutedEntropyEstimate {
    pub value: f64,
    pub grad_mu: Vec<f64>,
    pub grad_log_std: Vec<f64>,
}

fn check_lengths(mu: &[f64], log_std: &[f64], eps: &[f64], grad_mu: &[f64], grad_log_std: &[f64]) -> usize {
    let d = mu.len();
    assert!(d > 0, "executed entropy needs at least one action dimension");
    assert_eq!(log_std.len(), d, "log_std has length {} but mu has length {d}", log_std.len());
    assert_eq!(grad_mu.len(), d, "grad_mu has length {} but mu has length {d}", grad_mu.len());
    assert_eq!(grad_log_std.len(), d, "grad_log_std has length {} but mu has length {d}", grad_log_std.len());
    assert!(
        !eps.is_empty() && eps.len().is_multiple_of(d),
        "eps has length {} which is not a positive multiple of d = {d}",
        eps.len()
    );
    eps.len() / d
}

/// The appendix's antithetic reparameterized estimator of H(a) for one state, with pathwise
/// gradients, writing the gradients into caller slices (no allocation; for the PPO hot loop).
///
/// `eps_half` holds M = K/2 draws of d standard normals, row-major [M, d]; the sample set is
/// {e_1, -e_1, ..., e_M, -e_M} (K = 2M). With u_k = mu + sigma e_k:
///
/// H^(a) = H(u) + (1/K) sum_k sum_i l(u_{k,i}),
/// dH^/dmu_i = (1/K) sum_k -2 tanh u_{k,i},
/// dH^/dlog sigma_i = 1 + (1/K) sum_k -2 tanh(u_{k,i}) sigma_i e_{k,i}.
///
/// The Gaussian part is analytic; only the log-Jacobian is sampled. `grad_mu` and
/// `grad_log_std` are overwritten (not accumulated). Returns H^(a) in nats. Panics if the
/// lengths disagree (a programming error, not user input).
pub fn antithetic_executed_entropy_into(
    map: SquashMap,
    mu: &[f64],
    log_std: &[f64],
    eps_half: &[f64],
    grad_mu: &mut [f64],
    grad_log_std: &mut [f64],
) -> f64 {
    let m = check_lengths(mu, log_std, eps_half, grad_mu, grad_log_std);
    let d = mu.len();
    let inv_k = 1.0 / (2 * m) as f64;
    let mut sum_lj = 0.0;
    for i in 0..d {
        let sigma = log_std[i].exp();
        let (mut lj, mut gm, mut gs) = (0.0, 0.0, 0.0);
        for r in 0..m {
            let e = eps_half[r * d + i];
            let (lp, tp) = log_sech2_and_tanh(mu[i] + sigma * e);
            let (ln, tn) = log_sech2_and_tanh(mu[i] - sigma * e);
            lj += lp + ln;
            gm += tp + tn;
            gs += (tp - tn) * e;
        }
        sum_lj += lj;
        grad_mu[i] = -2.0 * gm * inv_k;
        grad_log_std[i] = 1.0 - 2.0 * sigma * gs * inv_k;
    }
    latent_entropy(log_std) + sum_lj * inv_k + d as f64 * log_jacobian_offset(map)
}

/// Allocating wrapper of [`antithetic_executed_entropy_into`].
pub fn antithetic_executed_entropy(
    map: SquashMap,
    mu: &[f64],
    log_std: &[f64],
    eps_half: &[f64],
) -> ExecutedEntropyEstimate {
    let mut grad_mu = vec![0.0; mu.len()];
    let mut grad_log_std = vec![0.0; mu.len()];
    let value = antithetic_executed_entropy_into(map, mu, log_std, eps_half, &mut grad_mu, &mut grad_log_std);
    ExecutedEntropyEstimate { value, grad_mu, grad_log_std }
}

/// The plain (non-antithetic) K-sample reparameterized estimator: `eps` is row-major [K, d] and
/// every row is used once as given. `bppo entropy check` uses it for K = 1, where no antithetic
/// pair exists; otherwise identical to [`antithetic_executed_entropy_into`].
pub fn sampled_executed_entropy_into(
    map: SquashMap,
    mu: &[f64],
    log_std: &[f64],
    eps: &[f64],
    grad_mu: &mut [f64],
    grad_log_std: &mut [f64],
) -> f64 {
    let k = check_lengths(mu, log_std, eps, grad_mu, grad_log_std);
    let d = mu.len();
    let inv_k = 1.0 / k as f64;
    let mut sum_lj = 0.0;
    for i in 0..d {
        let sigma = log_std[i].exp();
        let (mut lj, mut gm, mut gs) = (0.0, 0.0, 0.0);
        for r in 0..k {
            let e = eps[r * d + i];
            let (l, t) = log_sech2_and_tanh(mu[i] + sigma * e);
            lj += l;
            gm += t;
            gs += t * e;
        }
        sum_lj += lj;
        grad_mu[i] = -2.0 * gm * inv_k;
        grad_log_std[i] = 1.0 - 2.0 * sigma * gs * inv_k;
    }
    latent_entropy(log_std) + sum_lj * inv_k + d as f64 * log_jacobian_offset(map)
}

/// Constant part of the log-Jacobian relative to 2 log sech u: -log 2 for [0, 1], 0 for [-1, 1].
fn log_jacobian_offset(map: SquashMap) -> f64 {
    match map {
        SquashMap::Tanh01 => -std::f64::consts::LN_2,
        SquashMap::Tanh11 => 0.0,
    }
}

/// Which deterministic quadrature computes the reference expectations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum QuadratureMethod {
    /// Adaptive Gauss-Kronrod (G7/K15) in eps over [-14, 14], absolute tolerance ~1e-14.
    #[default]
    Adaptive,
    /// 150-node Gauss-Hermite. Agrees with the others to ~1e-14 for sigma <= 1 but converges
    /// slowly for wide latents (error ~1e-6 at sigma = 2, ~1e-2 at sigma = 4): the node spacing
    /// becomes coarse against the tanh poles at distance pi/(2 sigma) in eps.
    GaussHermite,
    /// Trapezoidal rule in eps with step 0.01 / max(1, sigma) (geometric convergence for these
    /// analytic integrands); slow but accurate for every sigma, used to validate `Adaptive`.
    Trapezoid,
}

/// Executed entropy of one latent component N(mu, sigma^2) by quadrature.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ExecutedEntropyComponent {
    /// H(a_i) = log sigma + log(2 pi e)/2 + E[l(u)] (`eq:ha`).
    pub entropy: f64,
    /// E[l(u)], the expected log-Jacobian.
    pub mean_log_jacobian: f64,
    /// E[tanh u].
    pub mean_tanh: f64,
    /// E[sech^2 u].
    pub mean_sech2: f64,
    /// dH/dmu = -2 E[tanh u] (`eq:hamean`).
    pub grad_mu: f64,
    /// dH/dlog sigma = 1 - 2 sigma^2 E[sech^2 u] (`eq:havar`).
    pub grad_log_std: f64,
}

/// H(a) and its gradients for one component by deterministic quadrature (`eq:ha`, `eq:hamean`,
/// `eq:havar`). The same gradient formulas hold for `Tanh01` and `Tanh11`: the maps differ by the
/// affine constant log 2, which shifts H only.
pub fn executed_entropy_component(
    map: SquashMap,
    mu: f64,
    log_std: f64,
    method: QuadratureMethod,
) -> ExecutedEntropyComponent {
    let sigma = log_std.exp();
    let integrand = |u: f64| {
        let (ls, t) = log_sech2_and_tanh(u);
        // sech^2 u = exp(2 log sech u): no cancellation in 1 - tanh^2 for large |u|.
        [ls, t, ls.exp()]
    };
    let [e_ls, e_t, e_s2] = match method {
        QuadratureMethod::Adaptive => gaussian_expectation_adaptive(mu, sigma, integrand),
        QuadratureMethod::Trapezoid => gaussian_expectation_trapezoid(mu, sigma, integrand),
        QuadratureMethod::GaussHermite => {
            let rule = GaussHermite::default_rule();
            let s = sigma * std::f64::consts::SQRT_2;
            let mut acc = [0.0; 3];
            for (x, w) in rule.nodes.iter().zip(&rule.weights) {
                let v = integrand(mu + s * x);
                for j in 0..3 {
                    acc[j] += w * v[j];
                }
            }
            acc.map(|a| a / std::f64::consts::PI.sqrt())
        }
    };
    let mean_log_jacobian = e_ls + log_jacobian_offset(map);
    ExecutedEntropyComponent {
        entropy: log_std + HALF_LOG_2PI_E + mean_log_jacobian,
        mean_log_jacobian,
        mean_tanh: e_t,
        mean_sech2: e_s2,
        grad_mu: -2.0 * e_t,
        grad_log_std: 1.0 - 2.0 * sigma * sigma * e_s2,
    }
}

/// H(a) of one state (summed over dimensions) with its gradients, by quadrature.
pub fn executed_entropy_quadrature(
    map: SquashMap,
    mu: &[f64],
    log_std: &[f64],
    method: QuadratureMethod,
) -> ExecutedEntropyEstimate {
    assert_eq!(mu.len(), log_std.len(), "mu and log_std lengths differ");
    let mut value = 0.0;
    let mut grad_mu = Vec::with_capacity(mu.len());
    let mut grad_log_std = Vec::with_capacity(mu.len());
    for (&m, &l) in mu.iter().zip(log_std) {
        let c = executed_entropy_component(map, m, l, method);
        value += c.entropy;
        grad_mu.push(c.grad_mu);
        grad_log_std.push(c.grad_log_std);
    }
    ExecutedEntropyEstimate { value, grad_mu, grad_log_std }
}

/// Batch means of H(u), H(a) and dH(a)/d(mu, log sigma) by adaptive quadrature and by the
/// K-sample estimator: what `bppo entropy --json` prints and the Python package returns.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EntropySummary {
    pub map: SquashMap,
    pub n_states: usize,
    pub action_dim: usize,
    /// 1 (one plain draw) or an even K (K/2 antithetic pairs).
    pub samples: usize,
    pub seed: u64,
    pub latent_entropy: f64,
    pub executed_entropy_quadrature: f64,
    pub executed_entropy_estimate: f64,
    pub grad_mu_quadrature: Vec<f64>,
    pub grad_mu_estimate: Vec<f64>,
    pub grad_log_std_quadrature: Vec<f64>,
    pub grad_log_std_estimate: Vec<f64>,
}

impl EntropySummary {
    /// The summary of `batch` under `map`. The estimator's noise is one ChaCha8 stream seeded with
    /// `seed`, `rows * d` standard normals per state in state order (`rows` = 1 for K = 1, K/2
    /// antithetic pairs otherwise). Quadrature runs per cell in parallel and is summed in cell
    /// order, so the result does not depend on the thread count.
    pub fn compute(
        map: SquashMap,
        batch: &crate::cells::PolicyBatch<'_>,
        samples: usize,
        seed: u64,
    ) -> Result<EntropySummary, crate::GeometryError> {
        use rand::{RngExt, SeedableRng};
        use rayon::prelude::*;
        let k = samples;
        if !(k == 1 || (k >= 2 && k.is_multiple_of(2))) {
            return Err(crate::GeometryError::value("samples", k, "1 or an even number >= 2 (antithetic pairs)"));
        }
        let (n, d) = (batch.n_states(), batch.action_dim());
        let (mu, ls) = (batch.mu(), batch.log_std());
        let shared_ls = ls.len() == d;
        let ls_of = |s: usize| if shared_ls { ls } else { &ls[s * d..(s + 1) * d] };
        let quad: Vec<(f64, f64, f64)> = (0..n * d)
            .into_par_iter()
            .map(|c| {
                let e = executed_entropy_component(map, mu[c], ls_of(c / d)[c % d], QuadratureMethod::Adaptive);
                (e.entropy, e.grad_mu, e.grad_log_std)
            })
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let rows = if k == 1 { 1 } else { k / 2 };
        let mut eps = vec![0.0; rows * d];
        let (mut gm, mut gs) = (vec![0.0; d], vec![0.0; d]);
        let (mut h_u, mut h_quad, mut h_est) = (0.0, 0.0, 0.0);
        let (mut gm_q, mut gs_q, mut gm_e, mut gs_e) = (vec![0.0; d], vec![0.0; d], vec![0.0; d], vec![0.0; d]);
        for s in 0..n {
            let m = &mu[s * d..(s + 1) * d];
            let l = ls_of(s);
            h_u += latent_entropy(l);
            for i in 0..d {
                let (h, g_mu, g_ls) = quad[s * d + i];
                h_quad += h;
                gm_q[i] += g_mu;
                gs_q[i] += g_ls;
            }
            for e in eps.iter_mut() {
                *e = rng.sample(rand_distr::StandardNormal);
            }
            h_est += if k == 1 {
                sampled_executed_entropy_into(map, m, l, &eps, &mut gm, &mut gs)
            } else {
                antithetic_executed_entropy_into(map, m, l, &eps, &mut gm, &mut gs)
            };
            for i in 0..d {
                gm_e[i] += gm[i];
                gs_e[i] += gs[i];
            }
        }
        let nf = n as f64;
        for v in [&mut gm_q, &mut gs_q, &mut gm_e, &mut gs_e] {
            v.iter_mut().for_each(|x| *x /= nf);
        }
        Ok(EntropySummary {
            map,
            n_states: n,
            action_dim: d,
            samples: k,
            seed,
            latent_entropy: h_u / nf,
            executed_entropy_quadrature: h_quad / nf,
            executed_entropy_estimate: h_est / nf,
            grad_mu_quadrature: gm_q,
            grad_mu_estimate: gm_e,
            grad_log_std_quadrature: gs_q,
            grad_log_std_estimate: gs_e,
        })
    }
}
