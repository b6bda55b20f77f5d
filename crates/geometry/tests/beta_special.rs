//! Beta distribution and the special functions behind it, each against an independent computation.

use geometry::beta::*;
use geometry::maps::ActionBox;
use geometry::quadrature::integrate_adaptive_scalar;
use geometry::special::*;
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

#[test]
fn trigamma_known_values() {
    // psi_1(1) = pi^2/6, psi_1(1/2) = pi^2/2, psi_1(2) = pi^2/6 - 1, psi_1(1/4) = pi^2 + 8 G.
    let catalan = 0.915_965_594_177_219;
    for (x, v) in
        [(1.0, PI * PI / 6.0), (0.5, PI * PI / 2.0), (2.0, PI * PI / 6.0 - 1.0), (0.25, PI * PI + 8.0 * catalan)]
    {
        assert!((trigamma(x) - v).abs() < 1e-13 * v, "psi_1({x}) = {} vs {v}", trigamma(x));
    }
    assert!(trigamma(0.0).is_nan() && trigamma(-1.0).is_nan());
}

/// psi_1(x) = sum_{k >= 0} 1/(x + k)^2, summed directly with an integral tail correction.
fn trigamma_series(x: f64) -> f64 {
    let n = 200_000;
    let mut s = 0.0;
    for k in (0..n).rev() {
        s += 1.0 / ((x + k as f64) * (x + k as f64));
    }
    let t = x + n as f64;
    s + 1.0 / t + 0.5 / (t * t) // Euler-Maclaurin tail
}

proptest! {
    #[test]
    fn trigamma_against_series_and_digamma_derivative(x in 0.05f64..60.0) {
        let t = trigamma(x);
        let s = trigamma_series(x);
        prop_assert!((t - s).abs() < 1e-12 * s, "x={} {} {}", x, t, s);
        let h = 1e-4 * x.max(0.1);
        let fd = (digamma(x + h) - digamma(x - h)) / (2.0 * h);
        prop_assert!((fd - t).abs() < 1e-6 * t, "x={} fd={} t={}", x, fd, t);
        prop_assert!((t - trigamma(x + 1.0) - 1.0 / (x * x)).abs() < 1e-12 * t);
    }

    #[test]
    fn beta_matches_statrs(a in 0.3f64..40.0, b in 0.3f64..40.0, x in 0.001f64..0.999) {
        use statrs::distribution::Continuous;
        use statrs::statistics::Distribution;
        let ours = BetaDist::new(a, b).unwrap();
        let theirs = statrs::distribution::Beta::new(a, b).unwrap();
        prop_assert!((ours.entropy() - theirs.entropy().unwrap()).abs() < 1e-9 * (1.0 + ours.entropy().abs()));
        prop_assert!((ours.mean() - theirs.mean().unwrap()).abs() < 1e-14);
        prop_assert!((ours.variance() - theirs.variance().unwrap()).abs() < 1e-14);
        prop_assert!((ours.log_density(x) - theirs.ln_pdf(x)).abs() < 1e-9 * (1.0 + ours.log_density(x).abs()));
    }

    #[test]
    fn beta_gradients_by_finite_differences(a in 0.5f64..30.0, b in 0.5f64..30.0, x in 0.01f64..0.99) {
        let h = 1e-5;
        let d = BetaDist::new(a, b).unwrap();
        let f = |a: f64, b: f64| BetaDist::new(a, b).unwrap();
        let (ga, gb) = d.log_density_grad(x);
        let fa = (f(a + h, b).log_density(x) - f(a - h, b).log_density(x)) / (2.0 * h);
        let fb = (f(a, b + h).log_density(x) - f(a, b - h).log_density(x)) / (2.0 * h);
        prop_assert!((fa - ga).abs() < 1e-5 && (fb - gb).abs() < 1e-5, "log p grads {} {} vs {} {}", ga, gb, fa, fb);
        let (ea, eb) = d.entropy_grad();
        let fa = (f(a + h, b).entropy() - f(a - h, b).entropy()) / (2.0 * h);
        let fb = (f(a, b + h).entropy() - f(a, b - h).entropy()) / (2.0 * h);
        prop_assert!((fa - ea).abs() < 1e-5 * (1.0 + ea.abs()) && (fb - eb).abs() < 1e-5 * (1.0 + eb.abs()), "H grads {} {} vs {} {}", ea, eb, fa, fb);
        let (sa, sb) = d.log_std_grad();
        let fa = (f(a + h, b).log_std() - f(a - h, b).log_std()) / (2.0 * h);
        let fb = (f(a, b + h).log_std() - f(a, b - h).log_std()) / (2.0 * h);
        prop_assert!((fa - sa).abs() < 1e-6 && (fb - sb).abs() < 1e-6);
        prop_assert!((d.log_std() - d.std().ln()).abs() < 1e-12);
    }
}

#[test]
fn beta_entropy_against_quadrature_and_monte_carlo() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for (a, b) in [(1.0, 1.0), (2.0, 5.0), (1.5, 1.5), (8.0, 3.0), (30.0, 20.0)] {
        let d = BetaDist::new(a, b).unwrap();
        // Quadrature of -p log p on (0, 1) (alpha, beta >= 1 keep the integrand bounded).
        let q = integrate_adaptive_scalar(0.0, 1.0, 1e-13, 4000, |x| {
            let lp = d.log_density(x);
            if lp.is_finite() { -lp.exp() * lp } else { 0.0 }
        });
        assert!((q - d.entropy()).abs() < 1e-9, "Beta({a},{b}): quadrature {q} vs {}", d.entropy());
        // Monte Carlo of -log p, mean and std from rand_distr's Beta sampler.
        let sampler = rand_distr::Beta::new(a, b).unwrap();
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| rng.sample(sampler)).collect();
        let nlp: Vec<f64> = xs.iter().map(|&x| -d.log_density(x)).collect();
        let stats = |v: &[f64]| {
            let m = v.iter().sum::<f64>() / n as f64;
            let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n as f64 - 1.0);
            (m, var)
        };
        let (m, var) = stats(&nlp);
        assert!((m - d.entropy()).abs() <= 5.0 * (var / n as f64).sqrt() + 1e-12, "MC entropy {m} vs {}", d.entropy());
        let (mx, vx) = stats(&xs);
        assert!((mx - d.mean()).abs() < 5.0 * (vx / n as f64).sqrt());
        assert!((vx.sqrt() / d.std() - 1.0).abs() < 0.01, "std {} vs {}", vx.sqrt(), d.std());
    }
}

#[test]
fn scaled_beta_shifts_by_the_box_width() {
    let d = BetaDist::new(2.0, 3.0).unwrap();
    let s = d.on_box(ActionBox::SYMMETRIC);
    assert!((s.entropy() - d.entropy() - 2f64.ln()).abs() < 1e-14);
    assert!((s.mean() - (-1.0 + 2.0 * 0.4)).abs() < 1e-15);
    assert!((s.std() - 2.0 * d.std()).abs() < 1e-15);
    assert!((s.log_density(0.2) - (d.log_density(0.6) - 2f64.ln())).abs() < 1e-14);
    assert_eq!(s.log_density_grad(0.2), d.log_density_grad(0.6));
}

#[test]
fn beta_rejects_bad_concentrations_and_averages_dispersion() {
    for (a, b) in [(0.0, 1.0), (-1.0, 2.0), (f64::NAN, 1.0), (1.0, f64::INFINITY)] {
        assert!(BetaDist::new(a, b).is_err(), "({a}, {b})");
    }
    let ld = effective_log_dispersion(&[2.0, 5.0], &[2.0, 1.0]).unwrap();
    let want = 0.5 * (BetaDist::new(2.0, 2.0).unwrap().log_std() + BetaDist::new(5.0, 1.0).unwrap().log_std());
    assert!((ld - want).abs() < 1e-15);
    assert!(effective_log_dispersion(&[], &[]).is_err());
    assert!(effective_log_dispersion(&[1.0], &[1.0, 2.0]).is_err());
    assert!(effective_log_dispersion(&[1.0], &[-2.0]).is_err());
}

#[test]
fn normal_cdf_and_softplus() {
    assert!((normal_cdf(0.0) - 0.5).abs() < 1e-16);
    assert!((normal_cdf(1.959963984540054) - 0.975).abs() < 1e-14, "{}", normal_cdf(1.959963984540054) - 0.975);
    // Deep lower tail keeps relative accuracy: Phi(-30) = 4.906713927148187e-198.
    assert!((normal_cdf(-30.0) / 4.906713927148187e-198 - 1.0).abs() < 1e-12);
    assert!((softplus(800.0) - 800.0).abs() < 1e-12 && softplus(-800.0) >= 0.0);
    assert!((softplus(0.0) - 2f64.ln()).abs() < 1e-16);
    assert!((HALF_LOG_2PI_E - 0.5 * ((2.0 * PI).ln() + 1.0)).abs() < 1e-15);
}
