//! Fast transcendentals for the f32 training hot path (libm tanh/exp/log1p measured as half of the
//! Dog-size update). The f64 path and every gradient test use the exact libm forms.
//!
//! * [`tanh_f32`]: odd rational minimax approximation `x P(x^2) / Q(x^2)` (degrees 13/6) on
//!   `|x| <= 7.905`, saturating beyond; max abs error about 1e-7 (tested against f64 `tanh`).
//! * [`log_sech2_and_tanh_fast`]: `(2 log sech u, tanh u)` from a single `exp(-2|u|)`:
//!   `tanh|u| = (1 - e)/(1 + e)`, `2 log sech u = 2 (ln 2 - |u| - ln(1 + e))`. Using `ln(1 + e)`
//!   instead of `ln_1p(e)` loses only relative precision of a term that is added to `ln 2 - |u|`, so
//!   the absolute error stays ~1e-16.
//! * [`antithetic_executed_entropy_fast`]: the appendix estimator of
//!   `geometry::entropy::antithetic_executed_entropy_into` on top of it (tested to agree to 1e-12).

use geometry::maps::SquashMap;

const TANH_CLAMP: f32 = 7.905_311;
const A1: f32 = 4.893_524_6e-3;
const A3: f32 = 6.372_619_3e-4;
const A5: f32 = 1.485_722_4e-5;
const A7: f32 = 5.122_297e-8;
const A9: f32 = -8.604_672e-11;
const A11: f32 = 2.000_188e-13;
const A13: f32 = -2.760_768_5e-16;
const B0: f32 = 4.893_525e-3;
const B2: f32 = 2.268_434_7e-3;
const B4: f32 = 1.185_347_1e-4;
const B6: f32 = 1.198_258_4e-6;

#[inline(always)]
pub fn tanh_f32(x: f32) -> f32 {
    let x = x.clamp(-TANH_CLAMP, TANH_CLAMP);
    let x2 = x * x;
    let p = x * (A1 + x2 * (A3 + x2 * (A5 + x2 * (A7 + x2 * (A9 + x2 * (A11 + x2 * A13))))));
    let q = B0 + x2 * (B2 + x2 * (B4 + x2 * B6));
    p / q
}

#[inline(always)]
pub fn log_sech2_and_tanh_fast(u: f64) -> (f64, f64) {
    let a = u.abs();
    let e = (-2.0 * a).exp();
    let t = (1.0 - e) / (1.0 + e);
    (2.0 * (std::f64::consts::LN_2 - a - (1.0 + e).ln()), t.copysign(u))
}

/// Same contract as `geometry::entropy::antithetic_executed_entropy_into`.
pub fn antithetic_executed_entropy_fast(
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
    for i in 0..d {
        let sigma = log_std[i].exp();
        h_u += log_std[i] + geometry::special::HALF_LOG_2PI_E;
        // sum_k 2 log sech u_k = sum_k 2 (ln 2 - |u_k|) - 2 ln prod_k (1 + e_k), e_k = exp(-2|u_k|):
        // one logarithm per dimension instead of K (the product is at most 2^K).
        let (mut lin, mut prod, mut gm, mut gs) = (0.0, 1.0, 0.0, 0.0);
        for r in 0..m {
            let e = eps_half[r * d + i];
            let (up, un) = (mu[i] + sigma * e, mu[i] - sigma * e);
            let (ap, an) = (up.abs(), un.abs());
            let (ep, en) = ((-2.0 * ap).exp(), (-2.0 * an).exp());
            let tp = ((1.0 - ep) / (1.0 + ep)).copysign(up);
            let tn = ((1.0 - en) / (1.0 + en)).copysign(un);
            lin += 2.0 * (2.0 * std::f64::consts::LN_2 - ap - an);
            prod *= (1.0 + ep) * (1.0 + en);
            gm += tp + tn;
            gs += (tp - tn) * e;
        }
        let lj = lin - 2.0 * prod.ln();
        sum_lj += lj;
        grad_mu[i] = -2.0 * gm * inv_k;
        grad_log_std[i] = 1.0 - 2.0 * sigma * gs * inv_k;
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

    #[test]
    fn fast_tanh_is_accurate() {
        let mut worst = 0.0f64;
        let mut x = -12.0f64;
        while x < 12.0 {
            let e = (tanh_f32(x as f32) as f64 - x.tanh()).abs();
            worst = worst.max(e);
            x += 1e-3;
        }
        assert!(worst < 3e-7, "max error {worst}");
        assert_eq!(tanh_f32(0.0), 0.0);
        assert!(tanh_f32(100.0) <= 1.0 && tanh_f32(-100.0) >= -1.0);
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
