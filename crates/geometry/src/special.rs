//! Special functions used throughout: the standard normal CDF, softplus, digamma (from statrs)
//! and trigamma (written here: statrs 0.19 has no trigamma).

use std::f64::consts::{FRAC_1_SQRT_2, PI};

/// log(2 pi e) / 2, the per-dimension constant of the Gaussian entropy.
pub const HALF_LOG_2PI_E: f64 = 1.418_938_533_204_672_7;

/// log(2 pi) / 2, the per-dimension constant of the Gaussian log density.
pub const HALF_LOG_2PI: f64 = 0.918_938_533_204_672_8;

/// Standard normal CDF, Phi(x) = erfc(-x / sqrt 2) / 2. Using erfc keeps full relative accuracy
/// in the lower tail, which matters for the near-boundary probabilities of `eq:p11`.
///
/// erfc is `libm`'s port of the fdlibm/musl implementation (< 1 ulp); statrs 0.19's erfc has
/// relative errors up to ~1e-10, too coarse for the quadrature cross-checks.
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * libm::erfc(-x * FRAC_1_SQRT_2)
}

/// Upper tail 1 - Phi(x) = Phi(-x), computed without cancellation.
pub fn normal_sf(x: f64) -> f64 {
    normal_cdf(-x)
}

/// Standard normal density.
pub fn normal_pdf(x: f64) -> f64 {
    (-0.5 * x * x).exp() / (2.0 * PI).sqrt()
}

/// softplus(x) = log(1 + e^x), stable for all finite x.
pub fn softplus(x: f64) -> f64 {
    if x > 0.0 { x + (-x).exp().ln_1p() } else { x.exp().ln_1p() }
}

/// Digamma psi(x) = d/dx log Gamma(x) (statrs, Algorithm AS 103).
pub fn digamma(x: f64) -> f64 {
    statrs::function::gamma::digamma(x)
}

/// Trigamma psi_1(x) = d^2/dx^2 log Gamma(x) for x > 0.
///
/// Recurrence psi_1(x) = psi_1(x + 1) + 1/x^2 up to x >= 12, then the asymptotic series
/// 1/x + 1/(2x^2) + sum_k B_2k / x^(2k+1) (Bernoulli numbers), truncated where the next term is
/// below 1e-17 relative at x = 12. Returns NaN for x <= 0 or NaN (the Beta head only needs x > 0).
pub fn trigamma(x: f64) -> f64 {
    if x.is_nan() || x <= 0.0 {
        return f64::NAN;
    }
    if x.is_infinite() {
        return 0.0;
    }
    let mut x = x;
    let mut acc = 0.0;
    while x < 12.0 {
        acc += 1.0 / (x * x);
        x += 1.0;
    }
    let z = 1.0 / (x * x);
    // B2=1/6, B4=-1/30, B6=1/42, B8=-1/30, B10=5/66, B12=-691/2730, B14=7/6.
    let series = z
        * (1.0 / 6.0
            + z * (-1.0 / 30.0
                + z * (1.0 / 42.0 + z * (-1.0 / 30.0 + z * (5.0 / 66.0 + z * (-691.0 / 2730.0 + z * (7.0 / 6.0)))))));
    acc + 1.0 / x + 0.5 * z + series / x
}

/// log Beta(a, b) = lnGamma(a) + lnGamma(b) - lnGamma(a + b).
pub fn ln_beta(a: f64, b: f64) -> f64 {
    use statrs::function::gamma::ln_gamma;
    ln_gamma(a) + ln_gamma(b) - ln_gamma(a + b)
}
