//! Latent and executed entropy: quadrature against Monte Carlo and against a direct integral of
//! -p log p in action space; every gradient against finite differences; the antithetic estimator's
//! unbiasedness and its pathwise gradients.

use geometry::entropy::*;
use geometry::maps::SquashMap;
use geometry::quadrature::*;
use geometry::special::normal_pdf;
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

const GRID: [(f64, f64); 9] =
    [(0.0, 0.3), (0.0, 1.0), (0.8, 0.5), (-1.5, 0.2), (1.47, 1.0), (2.5, 2.0), (-3.0, 0.7), (0.3, 4.0), (6.0, 0.1)];

#[test]
fn latent_entropy_matches_statrs_normal_entropy() {
    use statrs::statistics::Distribution;
    let ls = [-1.3, 0.0, 0.4, 2.0];
    let ours = latent_entropy(&ls);
    let theirs: f64 =
        ls.iter().map(|l: &f64| statrs::distribution::Normal::new(0.7, l.exp()).unwrap().entropy().unwrap()).sum();
    assert!((ours - theirs).abs() < 1e-12, "{ours} {theirs}");
}

#[test]
fn latent_entropy_gradients_by_finite_differences() {
    // eq:latentgrad: dH/dmu = 0 (H(u) does not depend on mu at all), dH/dlog sigma = 1.
    let ls = [-0.7, 0.2, 1.1];
    let g = latent_entropy_grad_log_std(3);
    for i in 0..3 {
        let (mut p, mut m) = (ls, ls);
        p[i] += 1e-6;
        m[i] -= 1e-6;
        let fd = (latent_entropy(&p) - latent_entropy(&m)) / 2e-6;
        assert!((fd - g[i]).abs() < 1e-8);
    }
}

#[test]
fn quadrature_primitives_are_exact_where_they_must_be() {
    let mut f = |x: f64| [x.powi(22), x.powi(12)];
    let (v, _) = gauss_kronrod_15(-1.0, 1.0, &mut f);
    assert!((v[0] - 2.0 / 23.0).abs() < 1e-15 && (v[1] - 2.0 / 13.0).abs() < 1e-15);
    let mut g12 = |x: f64| [x.powi(12)];
    assert!(gauss_kronrod_15(-1.0, 1.0, &mut g12).1 < 1e-15, "embedded G7 is exact to degree 13");
    let gh = GaussHermite::new(150);
    assert!((gh.weights.iter().sum::<f64>() - std::f64::consts::PI.sqrt()).abs() < 1e-13);
    assert!((gh.gaussian_expectation(0.0, 1.0, |x| x.powi(4)) - 3.0).abs() < 1e-12);
    assert!((gh.gaussian_expectation(0.0, 1.0, |x| x.powi(10)) - 945.0).abs() < 1e-9);
    let [m2, ex, abs] = gaussian_expectation_adaptive(0.0, 1.0, |x| [x * x, x.exp(), x.abs()]);
    assert!((m2 - 1.0).abs() < 1e-13 && (ex - 0.5f64.exp()).abs() < 1e-13);
    assert!((abs - (2.0 / std::f64::consts::PI).sqrt()).abs() < 1e-13, "kink at 0: {abs}");
    let [t] = gaussian_expectation_trapezoid(1.0, 2.0, |u| [u * u]);
    assert!((t - 5.0).abs() < 1e-12);
}

#[test]
fn three_quadratures_agree() {
    for &(mu, s) in &GRID {
        let a = executed_entropy_component(SquashMap::Tanh01, mu, s.ln(), QuadratureMethod::Adaptive);
        let t = executed_entropy_component(SquashMap::Tanh01, mu, s.ln(), QuadratureMethod::Trapezoid);
        let g = executed_entropy_component(SquashMap::Tanh01, mu, s.ln(), QuadratureMethod::GaussHermite);
        for (x, y) in [(a.entropy, t.entropy), (a.grad_mu, t.grad_mu), (a.grad_log_std, t.grad_log_std)] {
            assert!((x - y).abs() < 1e-12, "adaptive vs trapezoid at ({mu}, {s}): {x} {y}");
        }
        if s <= 1.0 {
            for (x, y) in [(a.entropy, g.entropy), (a.grad_mu, g.grad_mu), (a.grad_log_std, g.grad_log_std)] {
                assert!((x - y).abs() < 1e-12, "adaptive vs Gauss-Hermite at ({mu}, {s}): {x} {y}");
            }
        }
    }
}

/// H(a) of a = (tanh u + 1)/2 computed without eq:ha: -int p_a log p_a over a in (0, 1), with
/// p_a(a) = N(atanh(2a - 1); mu, sigma) / (2 a (1 - a)).
fn direct_action_space_entropy(mu: f64, sigma: f64) -> f64 {
    let p = |a: f64| {
        let u = (2.0 * a - 1.0).atanh();
        normal_pdf((u - mu) / sigma) / sigma / (2.0 * a * (1.0 - a))
    };
    integrate_adaptive_scalar(1e-12, 1.0 - 1e-12, 1e-13, 20000, |a| {
        let v = p(a);
        if v > 0.0 { -v * v.ln() } else { 0.0 }
    })
}

#[test]
fn executed_entropy_equals_the_action_space_integral() {
    for &(mu, s) in &[(0.0f64, 0.3f64), (0.0, 1.0), (0.8, 0.5), (-1.2, 0.4)] {
        let q = executed_entropy_component(SquashMap::Tanh01, mu, s.ln(), QuadratureMethod::Adaptive).entropy;
        let d = direct_action_space_entropy(mu, s);
        assert!((q - d).abs() < 1e-7, "({mu}, {s}): eq:ha {q} vs direct {d}");
    }
}

#[test]
fn executed_entropy_against_monte_carlo() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let n = 400_000;
    for &(mu, s) in &GRID {
        let c = executed_entropy_component(SquashMap::Tanh01, mu, s.ln(), QuadratureMethod::Adaptive);
        let (mut sums, mut sq) = ([0.0f64; 3], [0.0f64; 3]);
        for _ in 0..n {
            let e: f64 = rng.sample(StandardNormal);
            let u = mu + s * e;
            let v = [SquashMap::Tanh01.log_jacobian(u), u.tanh(), 1.0 - u.tanh().powi(2)];
            for j in 0..3 {
                sums[j] += v[j];
                sq[j] += v[j] * v[j];
            }
        }
        let exact = [c.mean_log_jacobian, c.mean_tanh, c.mean_sech2];
        for j in 0..3 {
            let m = sums[j] / n as f64;
            let se = ((sq[j] / n as f64 - m * m).max(0.0) / n as f64).sqrt();
            assert!(
                (m - exact[j]).abs() <= 5.0 * se + 1e-12,
                "({mu}, {s}) j={j}: MC {m} +- {se} vs quadrature {}",
                exact[j]
            );
        }
    }
}

#[test]
fn hamean_and_havar_by_finite_differences_of_the_quadrature_entropy() {
    // The gradients use E[tanh u] and E[sech^2 u] (eq:hamean, eq:havar); the finite differences
    // differentiate H(a) = H(u) + E[l(u)] (eq:ha) directly.
    let h = 1e-5;
    for map in [SquashMap::Tanh01, SquashMap::Tanh11] {
        for &(mu, s) in &GRID {
            let ls = s.ln();
            let c = executed_entropy_component(map, mu, ls, QuadratureMethod::Adaptive);
            let hq = |m: f64, l: f64| executed_entropy_component(map, m, l, QuadratureMethod::Adaptive).entropy;
            let fd_mu = (hq(mu + h, ls) - hq(mu - h, ls)) / (2.0 * h);
            let fd_ls = (hq(mu, ls + h) - hq(mu, ls - h)) / (2.0 * h);
            assert!((fd_mu - c.grad_mu).abs() < 1e-7, "{map:?} ({mu}, {s}) mu: fd {fd_mu} vs {}", c.grad_mu);
            assert!(
                (fd_ls - c.grad_log_std).abs() < 1e-7,
                "{map:?} ({mu}, {s}) log sigma: fd {fd_ls} vs {}",
                c.grad_log_std
            );
        }
    }
}

#[test]
fn tanh11_differs_by_the_affine_constant_only() {
    for &(mu, s) in &GRID {
        let a = executed_entropy_component(SquashMap::Tanh01, mu, s.ln(), QuadratureMethod::Adaptive);
        let b = executed_entropy_component(SquashMap::Tanh11, mu, s.ln(), QuadratureMethod::Adaptive);
        assert!((b.entropy - a.entropy - std::f64::consts::LN_2).abs() < 1e-13);
        assert_eq!(a.grad_mu, b.grad_mu);
        assert_eq!(a.grad_log_std, b.grad_log_std);
    }
}

#[test]
fn zero_dispersion_limit_of_the_mean_force() {
    // sigma -> 0: dH/dmu -> -2 tanh mu, dH/dlog sigma -> 1 - 2 sigma^2 sech^2 mu -> 1.
    let u_star = 0.9f64.atanh();
    let c = executed_entropy_component(SquashMap::Tanh01, u_star, (1e-5f64).ln(), QuadratureMethod::Adaptive);
    assert!((c.grad_mu + 1.8).abs() < 1e-8, "{}", c.grad_mu);
    assert!((c.grad_log_std - 1.0).abs() < 1e-9);
}

fn draw(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| rng.sample(StandardNormal)).collect()
}

#[test]
fn antithetic_estimator_is_unbiased_for_value_and_gradients() {
    let mu = [0.0, 0.8, -1.5, 2.5, 1.47];
    let ls: Vec<f64> = [0.3, 0.5, 0.2, 2.0, 1.0].iter().map(|s: &f64| s.ln()).collect();
    let d = mu.len();
    let exact = executed_entropy_quadrature(SquashMap::Tanh01, &mu, &ls, QuadratureMethod::Adaptive);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let reps = 60_000;
    let mut vals = Vec::with_capacity(reps);
    let mut gms = vec![Vec::with_capacity(reps); d];
    let mut gss = vec![Vec::with_capacity(reps); d];
    for _ in 0..reps {
        let eps = draw(&mut rng, 2 * d); // K = 4
        let est = antithetic_executed_entropy(SquashMap::Tanh01, &mu, &ls, &eps);
        vals.push(est.value);
        for i in 0..d {
            gms[i].push(est.grad_mu[i]);
            gss[i].push(est.grad_log_std[i]);
        }
    }
    let check = |xs: &[f64], target: f64, what: &str| {
        let n = xs.len() as f64;
        let m = xs.iter().sum::<f64>() / n;
        let se = (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt();
        assert!((m - target).abs() <= 5.0 * se + 1e-12, "{what}: mean {m} +- {se} vs quadrature {target}");
    };
    check(&vals, exact.value, "H(a)");
    for i in 0..d {
        check(&gms[i], exact.grad_mu[i], &format!("dH/dmu[{i}]"));
        check(&gss[i], exact.grad_log_std[i], &format!("dH/dlog sigma[{i}]"));
    }
}

#[test]
fn antithetic_set_is_plus_minus_pairs() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (mu, ls) = (vec![0.4, -2.0, 1.0], vec![-0.5, 0.1, 0.7]);
    let half = draw(&mut rng, 2 * 3);
    let mut full = Vec::new();
    for r in 0..2 {
        let row = &half[r * 3..(r + 1) * 3];
        full.extend_from_slice(row);
        full.extend(row.iter().map(|e| -e));
    }
    let a = antithetic_executed_entropy(SquashMap::Tanh11, &mu, &ls, &half);
    let (mut gm, mut gs) = (vec![0.0; 3], vec![0.0; 3]);
    let v = sampled_executed_entropy_into(SquashMap::Tanh11, &mu, &ls, &full, &mut gm, &mut gs);
    assert!((a.value - v).abs() < 1e-13);
    for i in 0..3 {
        assert!((a.grad_mu[i] - gm[i]).abs() < 1e-14 && (a.grad_log_std[i] - gs[i]).abs() < 1e-14);
    }
    // The allocation-free variant overwrites whatever the slices held.
    let (mut gm2, mut gs2) = (vec![f64::NAN; 3], vec![123.0; 3]);
    let v2 = antithetic_executed_entropy_into(SquashMap::Tanh11, &mu, &ls, &half, &mut gm2, &mut gs2);
    assert_eq!(v2, a.value);
    assert_eq!(gm2, a.grad_mu);
    assert_eq!(gs2, a.grad_log_std);
}

#[test]
fn antithetic_mean_gradient_vanishes_at_zero_mean() {
    let eps = [0.3, -1.7, 2.2, 0.01];
    let est = antithetic_executed_entropy(SquashMap::Tanh01, &[0.0, 0.0], &[0.5, -1.0], &eps);
    assert_eq!(est.grad_mu, vec![0.0, 0.0]);
}

#[test]
fn estimator_is_finite_far_in_the_tails() {
    let est = antithetic_executed_entropy(SquashMap::Tanh01, &[50.0, -1e3], &[0.0, 3.0], &[1.0, -2.0]);
    assert!(est.value.is_finite() && est.grad_mu.iter().chain(&est.grad_log_std).all(|g| g.is_finite()));
}

proptest! {
    #[test]
    fn pathwise_gradients_are_the_derivatives_of_the_estimator(
        mu in proptest::collection::vec(-4.0f64..4.0, 3),
        ls in proptest::collection::vec(-2.0f64..1.0, 3),
        eps in proptest::collection::vec(-3.0f64..3.0, 6),
    ) {
        // With the noise held fixed, the estimator is a smooth function of (mu, log sigma);
        // its pathwise gradients must equal finite differences of that function.
        let est = antithetic_executed_entropy(SquashMap::Tanh01, &mu, &ls, &eps);
        let h = 1e-6;
        for i in 0..3 {
            let f = |m: &[f64], l: &[f64]| antithetic_executed_entropy(SquashMap::Tanh01, m, l, &eps).value;
            let (mut mp, mut mm) = (mu.clone(), mu.clone());
            mp[i] += h; mm[i] -= h;
            let fd = (f(&mp, &ls) - f(&mm, &ls)) / (2.0 * h);
            prop_assert!((fd - est.grad_mu[i]).abs() < 1e-6, "mu[{}]: fd {} vs {}", i, fd, est.grad_mu[i]);
            let (mut lp, mut lm) = (ls.clone(), ls.clone());
            lp[i] += h; lm[i] -= h;
            let fd = (f(&mu, &lp) - f(&mu, &lm)) / (2.0 * h);
            prop_assert!((fd - est.grad_log_std[i]).abs() < 1e-6, "log sigma[{}]: fd {} vs {}", i, fd, est.grad_log_std[i]);
        }
    }

    #[test]
    fn executed_entropy_is_symmetric_in_mu(mu in -6.0f64..6.0, s in 0.05f64..3.0) {
        let a = executed_entropy_component(SquashMap::Tanh01, mu, s.ln(), QuadratureMethod::Adaptive);
        let b = executed_entropy_component(SquashMap::Tanh01, -mu, s.ln(), QuadratureMethod::Adaptive);
        prop_assert!((a.entropy - b.entropy).abs() < 1e-12);
        prop_assert!((a.grad_mu + b.grad_mu).abs() < 1e-12);
        prop_assert!((a.grad_log_std - b.grad_log_std).abs() < 1e-12);
        // Inward mean force: dH/dmu has the sign of -mu (eq:hamean).
        prop_assert!(a.grad_mu * mu <= 0.0);
        // H(a) <= H(u) since the log-Jacobian of tanh is <= 0 on [-1, 1].
        let hu = latent_entropy(&[s.ln()]);
        let b11 = executed_entropy_component(SquashMap::Tanh11, mu, s.ln(), QuadratureMethod::Adaptive);
        prop_assert!(b11.entropy <= hu + 1e-12);
    }

    #[test]
    fn executed_entropy_decreases_as_the_mean_moves_out(s in 0.05f64..3.0, m1 in 0.0f64..5.0, m2 in 0.0f64..5.0) {
        let h = |m: f64| executed_entropy_component(SquashMap::Tanh01, m, s.ln(), QuadratureMethod::Adaptive).entropy;
        if m1 + 1e-6 < m2 { prop_assert!(h(m1) > h(m2)); }
    }
}
