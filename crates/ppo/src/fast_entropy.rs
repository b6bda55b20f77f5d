//! The appendix estimator of `geometry::entropy::antithetic_executed_entropy_into` on the fast
//! transcendentals of [`nn::fastmath`] (the f32 training path), along the dimensions four at a
//! time under AVX2 (tested to agree to 1e-12).

use geometry::maps::SquashMap;
use nn::fastmath::{exp_fast, ln_fast};
use nn::simd::{self, Isa};

/// Same contract as `geometry::entropy::antithetic_executed_entropy_into`.
pub fn antithetic_executed_entropy_fast(
    map: SquashMap,
    mu: &[f64],
    log_std: &[f64],
    eps_half: &[f64],
    grad_mu: &mut [f64],
    grad_log_std: &mut [f64],
) -> f64 {
    antithetic_executed_entropy_at(simd::ceiling(), map, mu, log_std, eps_half, grad_mu, grad_log_std)
}

/// [`antithetic_executed_entropy_fast`] at the level `isa`.
fn antithetic_executed_entropy_at(
    isa: Isa,
    map: SquashMap,
    mu: &[f64],
    log_std: &[f64],
    eps_half: &[f64],
    grad_mu: &mut [f64],
    grad_log_std: &mut [f64],
) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if isa.allows(Isa::Avx2) {
            // SAFETY: `allows` found AVX2 on this CPU.
            return unsafe { antithetic_executed_entropy_avx2(map, mu, log_std, eps_half, grad_mu, grad_log_std) };
        }
    }
    let _ = isa;
    antithetic_executed_entropy_portable(map, mu, log_std, eps_half, grad_mu, grad_log_std)
}

// Compiled a second time for AVX2 without FMA, so both versions give identical bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn antithetic_executed_entropy_avx2(
    map: SquashMap,
    mu: &[f64],
    log_std: &[f64],
    eps_half: &[f64],
    grad_mu: &mut [f64],
    grad_log_std: &mut [f64],
) -> f64 {
    antithetic_executed_entropy_portable(map, mu, log_std, eps_half, grad_mu, grad_log_std)
}

/// Dimensions summed together in one pass over the samples (stack arrays of this length).
const DIMENSION_CHUNK: usize = 64;

#[inline(always)]
fn antithetic_executed_entropy_portable(
    map: SquashMap,
    mu: &[f64],
    log_std: &[f64],
    eps_half: &[f64],
    grad_mu: &mut [f64],
    grad_log_std: &mut [f64],
) -> f64 {
    let d = mu.len();
    let m = eps_half.len() / d;
    let inv_k = 1.0 / (2 * m) as f64;
    let mut sum_lj = 0.0;
    let mut h_u = 0.0;
    for i0 in (0..d).step_by(DIMENSION_CHUNK) {
        let n = DIMENSION_CHUNK.min(d - i0);
        let (mu, log_std) = (&mu[i0..i0 + n], &log_std[i0..i0 + n]);
        let mut sigma = [0.0; DIMENSION_CHUNK];
        for (s, l) in sigma.iter_mut().zip(log_std) {
            *s = exp_fast(*l);
        }
        // Per dimension: sum_k 2 log sech u_k = sum_k 2 (ln 2 - |u_k|) - 2 ln prod_k (1 + e_k),
        // e_k = exp(-2|u_k|): one logarithm per dimension instead of K (the product is at most 2^K).
        // The samples are the outer loop so that the inner one runs along the dimensions, which
        // vectorises; each dimension still sums its samples in order.
        let (mut lin, mut prod) = ([0.0; DIMENSION_CHUNK], [1.0; DIMENSION_CHUNK]);
        let (mut gm, mut gs) = ([0.0; DIMENSION_CHUNK], [0.0; DIMENSION_CHUNK]);
        for r in 0..m {
            let eps = &eps_half[r * d + i0..r * d + i0 + n];
            for j in 0..n {
                let e = eps[j];
                let (up, un) = (mu[j] + sigma[j] * e, mu[j] - sigma[j] * e);
                let (ap, an) = (up.abs(), un.abs());
                let (ep, en) = (exp_fast(-2.0 * ap), exp_fast(-2.0 * an));
                let tp = ((1.0 - ep) / (1.0 + ep)).copysign(up);
                let tn = ((1.0 - en) / (1.0 + en)).copysign(un);
                lin[j] += 2.0 * (2.0 * std::f64::consts::LN_2 - ap - an);
                prod[j] *= (1.0 + ep) * (1.0 + en);
                gm[j] += tp + tn;
                gs[j] += (tp - tn) * e;
            }
        }
        for j in 0..n {
            h_u += log_std[j] + geometry::special::HALF_LOG_2PI_E;
            sum_lj += lin[j] - 2.0 * ln_fast(prod[j]);
            grad_mu[i0 + j] = -2.0 * gm[j] * inv_k;
            grad_log_std[i0 + j] = 1.0 - 2.0 * sigma[j] * gs[j] * inv_k;
        }
    }
    let offset = match map {
        SquashMap::Tanh01 => -std::f64::consts::LN_2,
        SquashMap::Tanh11 => 0.0,
    };
    h_u + sum_lj * inv_k + d as f64 * offset
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::entropy::antithetic_executed_entropy_into;

    /// Each level this CPU runs, forced, against the portable loop: the same bits.
    #[test]
    fn every_simd_path_matches_the_portable_one() {
        let d = 23;
        let mu: Vec<f64> = (0..d).map(|i| ((i as f64) * 0.37).sin() * 6.0).collect();
        let ls: Vec<f64> = (0..d).map(|i| ((i as f64) * 0.11).cos() - 0.5).collect();
        let eps: Vec<f64> = (0..d * 2).map(|i| ((i as f64) * 0.73).sin() * 2.0).collect();
        for map in [SquashMap::Tanh01, SquashMap::Tanh11] {
            let run = |isa| {
                let (mut g, mut s) = (vec![0.0; d], vec![0.0; d]);
                let h = antithetic_executed_entropy_at(isa, map, &mu, &ls, &eps, &mut g, &mut s);
                (h.to_bits(), g.iter().chain(&s).map(|x| x.to_bits()).collect::<Vec<_>>())
            };
            let portable = run(Isa::Portable);
            for isa in simd::available() {
                assert_eq!(run(isa), portable, "{map:?} at {isa:?}");
            }
        }
    }

    /// More dimensions than one chunk, and many samples, against the exact estimator.
    #[test]
    fn fast_estimator_matches_geometry_over_chunks() {
        let d = 150;
        let mu: Vec<f64> = (0..d).map(|i| ((i as f64) * 0.37).sin() * 6.0).collect();
        let ls: Vec<f64> = (0..d).map(|i| ((i as f64) * 0.11).cos() - 0.5).collect();
        let eps: Vec<f64> = (0..d * 3).map(|i| ((i as f64) * 0.73).sin() * 2.0).collect();
        let (mut g1, mut s1, mut g2, mut s2) = (vec![0.0; d], vec![0.0; d], vec![0.0; d], vec![0.0; d]);
        let h1 = antithetic_executed_entropy_into(SquashMap::Tanh11, &mu, &ls, &eps, &mut g1, &mut s1);
        let h2 = antithetic_executed_entropy_fast(SquashMap::Tanh11, &mu, &ls, &eps, &mut g2, &mut s2);
        assert!((h1 - h2).abs() < 1e-11, "{h1} vs {h2}");
        for i in 0..d {
            assert!((g1[i] - g2[i]).abs() < 1e-12 && (s1[i] - s2[i]).abs() < 1e-12, "dimension {i}");
        }
    }

    #[test]
    fn fast_estimator_matches_geometry() {
        let mu = [0.3, -2.0, 8.0, -25.0];
        let ls = [0.1, -1.0, 0.5, 0.0];
        let eps = [0.4, -1.3, 0.7, 2.2, -0.1, 0.9, -1.7, 0.05];
        for map in [SquashMap::Tanh01, SquashMap::Tanh11] {
            let (mut g1, mut s1, mut g2, mut s2) = ([0.0; 4], [0.0; 4], [0.0; 4], [0.0; 4]);
            let h1 = antithetic_executed_entropy_into(map, &mu, &ls, &eps, &mut g1, &mut s1);
            let h2 = antithetic_executed_entropy_fast(map, &mu, &ls, &eps, &mut g2, &mut s2);
            assert!((h1 - h2).abs() < 1e-12, "{h1} vs {h2}");
            for i in 0..4 {
                assert!((g1[i] - g2[i]).abs() < 1e-12 && (s1[i] - s2[i]).abs() < 1e-12);
            }
        }
    }
}
