//! Four cells (closed form against Monte Carlo of the actual maps), mean statistics (NumPy
//! reference values), mean penalties and the coefficient-matching constants, temporal metrics.

use geometry::cells::*;
use geometry::entropy::{QuadratureMethod, executed_entropy_component};
use geometry::maps::{ActionBox, SquashMap};
use geometry::margin::*;
use geometry::penalty::*;
use geometry::temporal::*;
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

fn batch<'a>(mu: &'a [f64], ls: &'a [f64], n: usize, d: usize) -> PolicyBatch<'a> {
    PolicyBatch::new(mu, ls, n, d).unwrap()
}

/// Fraction of sampled executed actions near a bound, sampling every cell `reps` times.
fn mc_near_fraction(
    mu: &[f64],
    ls: &[f64],
    d: usize,
    reps: usize,
    near: impl Fn(f64) -> bool,
    rng: &mut ChaCha8Rng,
) -> (f64, f64) {
    let mut hits = 0u64;
    let mut total = 0u64;
    for (k, &m) in mu.iter().enumerate() {
        let s = if ls.len() == d { ls[k % d] } else { ls[k] }.exp();
        for _ in 0..reps {
            let e: f64 = rng.sample(StandardNormal);
            if near(m + s * e) {
                hits += 1;
            }
            total += 1;
        }
    }
    let p = hits as f64 / total as f64;
    (p, (p * (1.0 - p) / total as f64).sqrt())
}

#[test]
fn tanh_cells_against_monte_carlo_of_the_executed_action() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (n, d) = (40, 3);
    let mu: Vec<f64> = (0..n * d).map(|_| 1.5 * rng.sample::<f64, _>(StandardNormal)).collect();
    let ls: Vec<f64> = (0..n * d).map(|_| -1.0 + 0.5 * rng.sample::<f64, _>(StandardNormal)).collect();
    let b = batch(&mu, &ls, n, d);
    for m in [0.01, 0.05, 0.1] {
        let margin = RangeMargin::new(m).unwrap();
        let cells = FourCells::tanh(&b, margin);
        // Near-bound in the executed [0, 1] coordinate: a <= m or a >= 1 - m.
        let near = |u: f64| {
            let a = SquashMap::Tanh01.apply(u);
            a <= m || a >= 1.0 - m
        };
        let (p, se) = mc_near_fraction(&mu, &ls, d, 5000, near, &mut rng);
        assert!((p - cells.p11).abs() <= 5.0 * se, "m={m}: MC {p} +- {se} vs eq:p11 {}", cells.p11);
        let zeros = vec![0.0; n * d];
        let (p, se) = mc_near_fraction(&zeros, &ls, d, 5000, near, &mut rng);
        assert!((p - cells.p01).abs() <= 5.0 * se, "m={m}: MC P01 {p} +- {se} vs {}", cells.p01);
        let p10 = mu.iter().filter(|x| near(**x)).count() as f64 / (n * d) as f64;
        assert!((p10 - cells.p10).abs() < 1e-15);
        assert_eq!(cells.p00, 0.0);
        assert!((cells.interaction - (cells.p11 - cells.p10 - cells.p01 + cells.p00)).abs() < 1e-15);
    }
}

#[test]
fn clip_cells_and_atoms_against_monte_carlo_of_clipping() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let (n, d) = (30, 4);
    let mu: Vec<f64> = (0..n * d).map(|_| 0.5 + 0.8 * rng.sample::<f64, _>(StandardNormal)).collect();
    let ls = vec![-1.2, -0.5, 0.0, -2.0];
    let b = batch(&mu, &ls, n, d);
    let bx = ActionBox::UNIT;
    let abs = AbsoluteMargin::new(0.05).unwrap();
    let cells = FourCells::clip(&b, bx, abs).unwrap();
    let atoms = FourCells::clip_atoms(&b, bx);
    let clip = |u: f64| u.clamp(0.0, 1.0);
    let (p, se) = mc_near_fraction(&mu, &ls, d, 5000, |u| clip(u) <= 0.05 || clip(u) >= 0.95, &mut rng);
    assert!((p - cells.p11).abs() <= 5.0 * se, "MC {p} +- {se} vs {}", cells.p11);
    let (p, se) = mc_near_fraction(&mu, &ls, d, 5000, |u| clip(u) == 0.0 || clip(u) == 1.0, &mut rng);
    assert!((p - atoms.p11).abs() <= 5.0 * se, "atoms MC {p} +- {se} vs {}", atoms.p11);
    let centre = vec![0.5; n * d];
    let (p, se) = mc_near_fraction(&centre, &ls, d, 5000, |u| clip(u) <= 0.05 || clip(u) >= 0.95, &mut rng);
    assert!((p - cells.p01).abs() <= 5.0 * se, "P01 MC {p} +- {se} vs {}", cells.p01);
    // The mean-only atom is the fraction of means on or outside the box.
    let outside = mu.iter().filter(|m| **m <= 0.0 || **m >= 1.0).count() as f64 / (n * d) as f64;
    assert!((atoms.p10 - outside).abs() < 1e-15);
    assert!(atoms.p11 <= cells.p11 && atoms.p10 <= cells.p10 && atoms.p01 <= cells.p01);
    // Clip with a range margin goes through an explicit conversion; on [-1, 1] a 5% margin is 0.1.
    let sym =
        FourCells::clip(&b, ActionBox::SYMMETRIC, RangeMargin::new(0.05).unwrap().to_absolute(&ActionBox::SYMMETRIC))
            .unwrap();
    let (p, se) = mc_near_fraction(&mu, &ls, d, 5000, |u| u.clamp(-1.0, 1.0).abs() >= 0.9, &mut rng);
    assert!((p - sym.p11).abs() <= 5.0 * se);
    assert!(FourCells::clip(&b, bx, AbsoluteMargin::new(0.6).unwrap()).is_err());
}

#[test]
fn shared_log_std_equals_its_broadcast() {
    let mu = [0.1, -2.0, 1.4, 3.0, -0.2, 0.9];
    let ls = [-0.3, 0.4];
    let ls_full: Vec<f64> = (0..6).map(|k| ls[k % 2]).collect();
    let a = FourCells::tanh(&batch(&mu, &ls, 3, 2), RangeMargin::paper_default());
    let b = FourCells::tanh(&batch(&mu, &ls_full, 3, 2), RangeMargin::paper_default());
    for (x, y) in [(a.p11, b.p11), (a.p10, b.p10), (a.p01, b.p01), (a.p00, b.p00)] {
        assert!((x - y).abs() < 1e-15);
    }
    let sa = MeanStatistics::compute(&batch(&mu, &ls, 3, 2), ActionBox::SYMMETRIC);
    let sb = MeanStatistics::compute(&batch(&mu, &ls_full, 3, 2), ActionBox::SYMMETRIC);
    assert!((sa.mean_log_std - sb.mean_log_std).abs() < 1e-15 && (sa.mean_log_std - 0.05).abs() < 1e-15);
}

#[test]
fn mean_statistics_match_numpy() {
    // numpy 2.x: np.percentile(np.abs(x), [90, 95, 99]) -> [3.1, 3.55, 3.91].
    let mu = [0.3, -1.2, 2.5, 0.0, 4.0, -0.7, 1.1];
    let s = MeanStatistics::compute(&batch(&mu, &[0.0], 7, 1), ActionBox::UNIT);
    assert!(
        (s.abs_mu_p90 - 3.1).abs() < 1e-12
            && (s.abs_mu_p95 - 3.55).abs() < 1e-12
            && (s.abs_mu_p99 - 3.91).abs() < 1e-12
    );
    assert!((s.mean_abs_mu - 9.8 / 7.0).abs() < 1e-15);
    // Outside [0, 1]: -1.2, 2.5, 4.0, -0.7, 1.1 (0.0 is on the bound, inside).
    assert!((s.frac_mu_outside - 5.0 / 7.0).abs() < 1e-15);
    // np.percentile([1, 2, 3, 4], [90, 95, 99]) -> [3.7, 3.85, 3.97].
    let sorted = [1.0, 2.0, 3.0, 4.0];
    for (q, v) in [(0.9, 3.7), (0.95, 3.85), (0.99, 3.97), (0.0, 1.0), (1.0, 4.0)] {
        assert!((quantile_sorted(&sorted, q) - v).abs() < 1e-12);
    }
    assert_eq!(quantile_sorted(&[2.5], 0.99), 2.5);
}

#[test]
fn policy_batch_rejects_bad_input() {
    assert!(PolicyBatch::new(&[], &[], 0, 2).is_err());
    assert!(PolicyBatch::new(&[], &[], 3, 0).is_err());
    assert!(PolicyBatch::new(&[0.0; 5], &[0.0; 2], 3, 2).is_err());
    assert!(PolicyBatch::new(&[0.0; 6], &[0.0; 3], 3, 2).is_err());
    let e = PolicyBatch::new(&[0.0, f64::NAN], &[0.0], 2, 1).unwrap_err().to_string();
    assert!(e.contains("mu[flat index 1]") && e.contains("NaN"), "{e}");
    assert!(PolicyBatch::new(&[0.0, 1.0], &[f64::INFINITY], 2, 1).is_err());
}

proptest! {
    #[test]
    fn cells_are_symmetric_in_mu(mu in proptest::collection::vec(-4.0f64..4.0, 6), ls in proptest::collection::vec(-3.0f64..1.5, 3), m in 0.005f64..0.45) {
        let neg: Vec<f64> = mu.iter().map(|x| -x).collect();
        let margin = RangeMargin::new(m).unwrap();
        let a = FourCells::tanh(&batch(&mu, &ls, 2, 3), margin);
        let b = FourCells::tanh(&batch(&neg, &ls, 2, 3), margin);
        prop_assert!((a.p11 - b.p11).abs() < 1e-14 && a.p10 == b.p10 && a.p01 == b.p01);
        // Clip cells mirror around the box centre.
        let mirrored: Vec<f64> = mu.iter().map(|x| 1.0 - x).collect();
        let abs = AbsoluteMargin::new(m).unwrap();
        let c = FourCells::clip(&batch(&mu, &ls, 2, 3), ActionBox::UNIT, abs).unwrap();
        let e = FourCells::clip(&batch(&mirrored, &ls, 2, 3), ActionBox::UNIT, abs).unwrap();
        prop_assert!((c.p11 - e.p11).abs() < 1e-14 && (c.p01 - e.p01).abs() < 1e-15);
        for p in [a.p11, a.p10, a.p01, a.p00, c.p11, c.p10, c.p01] {
            prop_assert!((0.0..=1.0).contains(&p));
        }
    }

    #[test]
    fn cells_grow_with_the_margin(mu in proptest::collection::vec(-4.0f64..4.0, 4), ls in proptest::collection::vec(-3.0f64..1.5, 4), m1 in 0.005f64..0.45, m2 in 0.005f64..0.45) {
        let (lo, hi) = if m1 < m2 { (m1, m2) } else { (m2, m1) };
        let b = batch(&mu, &ls, 1, 4);
        let a = FourCells::tanh(&b, RangeMargin::new(lo).unwrap());
        let c = FourCells::tanh(&b, RangeMargin::new(hi).unwrap());
        prop_assert!(a.p11 <= c.p11 + 1e-15 && a.p10 <= c.p10 && a.p01 <= c.p01 + 1e-15);
        let bx = ActionBox::UNIT;
        let a = FourCells::clip(&b, bx, AbsoluteMargin::new(lo).unwrap()).unwrap();
        let c = FourCells::clip(&b, bx, AbsoluteMargin::new(hi).unwrap()).unwrap();
        prop_assert!(a.p11 <= c.p11 + 1e-15 && a.p10 <= c.p10 && a.p01 <= c.p01 + 1e-15);
        let atoms = FourCells::clip_atoms(&b, bx);
        prop_assert!(atoms.p11 <= a.p11 + 1e-15 && atoms.p10 <= a.p10);
    }

    #[test]
    fn limits_in_sigma(mu in proptest::collection::vec(-4.0f64..4.0, 5), m in 0.01f64..0.45) {
        let margin = RangeMargin::new(m).unwrap();
        let u = margin.latent_threshold();
        // Zero-dispersion limit: P11 -> P10 and P01 -> P00 = 0 (away from the threshold itself).
        prop_assume!(mu.iter().all(|x| (x.abs() - u).abs() > 1e-3));
        let tiny = FourCells::tanh(&batch(&mu, &[-12.0; 5], 1, 5), margin);
        prop_assert!((tiny.p11 - tiny.p10).abs() < 1e-12 && tiny.p01 < 1e-12);
        prop_assert!(tiny.interaction.abs() < 1e-12);
        // Infinite-dispersion limit: P11 -> 1 and P01 -> 1, so P10 <= P11 and I = P00 - P10 + (P11 - P01) -> -P10.
        let wide = FourCells::tanh(&batch(&mu, &[12.0; 5], 1, 5), margin);
        prop_assert!(wide.p11 > 1.0 - 1e-4 && wide.p01 > 1.0 - 1e-4 && wide.p10 <= wide.p11 + 1e-4);
        prop_assert!((wide.interaction + wide.p10).abs() < 1e-4);
    }
}

#[test]
fn paper_constants_for_the_matched_penalties() {
    let c_ent = 1e-3;
    let m = RangeMargin::paper_default();
    let force = executed_entropy_mean_force_zero_dispersion(c_ent, m);
    assert!((force - 1.8e-3).abs() < 1e-15, "2 c_ent tanh u* = {force}");
    assert!((force - 2.0 * c_ent * m.latent_threshold().tanh()).abs() < 1e-15);
    let lt = matched_lambda_tanh2(c_ent);
    let l2 = matched_lambda_l2(c_ent);
    assert!((lt - 0.0105263158).abs() < 5e-11, "lambda_tanh2 = {lt}");
    assert!((l2 - 0.0012226438).abs() < 5e-11, "lambda_mu2 = {l2}");
    // The matching rule itself: each penalty's mean gradient at mu = u* equals 2 c_ent tanh u*.
    let u = m.latent_threshold();
    assert!((MeanPenalty::Tanh2.grad_component(lt, u) - 1.8e-3).abs() < 1e-15);
    assert!((MeanPenalty::L2.grad_component(l2, u) - 1.8e-3).abs() < 1e-15);
    // ... and equals -c_ent dH(a)/dmu in the zero-dispersion limit (eq:hamean by quadrature).
    let c = executed_entropy_component(SquashMap::Tanh01, u, (1e-6f64).ln(), QuadratureMethod::Adaptive);
    assert!((-c_ent * c.grad_mu - 1.8e-3).abs() < 1e-12);
}

proptest! {
    #[test]
    fn penalty_gradients_by_finite_differences(mu in proptest::collection::vec(-5.0f64..5.0, 4), lambda in 1e-4f64..1.0) {
        let h = 1e-6;
        for p in [MeanPenalty::Tanh2, MeanPenalty::L2] {
            let mut g = vec![0.0; 4];
            let v = p.value_and_grad_into(lambda, &mu, &mut g);
            prop_assert!((v - p.value(lambda, &mu)).abs() < 1e-15);
            for i in 0..4 {
                let (mut a, mut b) = (mu.clone(), mu.clone());
                a[i] += h; b[i] -= h;
                let fd = (p.value(lambda, &a) - p.value(lambda, &b)) / (2.0 * h);
                prop_assert!((fd - g[i]).abs() < 1e-8, "{:?}[{}]: fd {} vs {}", p, i, fd, g[i]);
            }
        }
        let direct: f64 = 0.5 * lambda * mu.iter().map(|x| x.tanh() * x.tanh()).sum::<f64>();
        prop_assert!((MeanPenalty::Tanh2.value(lambda, &mu) - direct).abs() < 1e-15);
    }
}

#[test]
fn temporal_metrics_on_a_hand_checked_sequence() {
    // d = 2, dt = 0.5 s, margin 5% (|y| >= 0.9).
    // comp 0: 0.95, -0.95, -0.92, 0.0, 0.91, 0.91 -> flips at t0->1 only (-0.92 -> 0.0 is not);
    //         near runs: [0..=2] (3 steps), [4..=5] (2 steps).
    // comp 1: 0.0, 0.89, 0.9, -0.9, 0.5, -1.0 -> flip at t2->3 (0.9 -> -0.9 inclusive);
    //         near runs: [2..=3] (2 steps), [5] (1 step, cut by the episode end).
    let y = [0.95, 0.0, -0.95, 0.89, -0.92, 0.9, 0.0, -0.9, 0.91, 0.5, 0.91, -1.0];
    let t = TemporalMetrics::compute(&y, 2, 0.5, RangeMargin::paper_default()).unwrap();
    assert_eq!(t.flips, 2);
    assert_eq!(t.transitions, 10);
    assert!((t.flip_rate_hz - 2.0 / (10.0 * 0.5)).abs() < 1e-15);
    assert_eq!(t.dwell_runs, 4);
    assert!((t.mean_dwell_s.unwrap() - (3.0 + 2.0 + 2.0 + 1.0) * 0.5 / 4.0).abs() < 1e-15);
    let diffs0 = [1.9, 0.03, 0.92, 0.91, 0.0];
    let diffs1 = [0.89, 0.01, 1.8, 1.4, 1.5];
    let want = (diffs0.iter().sum::<f64>() + diffs1.iter().sum::<f64>()) / 10.0;
    assert!((t.mean_abs_first_difference - want).abs() < 1e-12);
}

#[test]
fn temporal_episodes_accumulate_and_bad_input_is_rejected() {
    let m = RangeMargin::paper_default();
    let mut c = TemporalCounts::new(1).unwrap();
    c.add_episode(&[0.95, -0.95], m).unwrap();
    c.add_episode(&[0.0], m).unwrap();
    c.add_episode(&[-0.95, 0.95, 0.95], m).unwrap();
    let t = c.finish(0.015).unwrap();
    // Flips never span an episode boundary: 1 + 0 + 1 flips over 1 + 0 + 2 transitions.
    assert_eq!((t.flips, t.transitions, t.dwell_runs), (2, 3, 2));
    assert!((t.flip_rate_hz - 2.0 / (3.0 * 0.015)).abs() < 1e-9);
    assert!(c.add_episode(&[0.1, f64::NAN], m).is_err());
    assert!(TemporalCounts::new(2).unwrap().add_episode(&[0.1, 0.2, 0.3], m).is_err());
    assert!(TemporalCounts::new(0).is_err());
    assert!(c.finish(0.0).is_err());
    let none = TemporalMetrics::compute(&[0.1, 0.2], 1, 0.015, m).unwrap();
    assert_eq!(none.mean_dwell_s, None);
}

proptest! {
    #[test]
    fn temporal_metrics_are_sign_symmetric(y in proptest::collection::vec(-1.0f64..1.0, 3..60)) {
        let n = y.len() / 3 * 3;
        let y = &y[..n];
        let neg: Vec<f64> = y.iter().map(|v| -v).collect();
        let m = RangeMargin::paper_default();
        let a = TemporalMetrics::compute(y, 3, 0.015, m).unwrap();
        let b = TemporalMetrics::compute(&neg, 3, 0.015, m).unwrap();
        prop_assert_eq!(a, b);
        prop_assert!(a.flips <= a.transitions);
        prop_assert!(a.flip_rate_hz <= 1.0 / 0.015 + 1e-9);
    }
}

#[test]
fn cells_from_chunks_equal_the_whole_batch_bit_for_bit() {
    use geometry::report::{Boundary, Margin};
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (n, d) = (97, 4);
    let mu: Vec<f64> = (0..n * d).map(|_| 1.3 * rng.sample::<f64, _>(StandardNormal)).collect();
    let per_state: Vec<f64> = (0..n * d).map(|_| -1.0 + 0.4 * rng.sample::<f64, _>(StandardNormal)).collect();
    let shared: Vec<f64> = vec![-0.7, -1.1, 0.2, -0.3];
    let boundaries = [
        (Boundary::Tanh { executed: ActionBox::UNIT }, Margin::Range(RangeMargin::new(0.05).unwrap())),
        (Boundary::Clip { executed: ActionBox::SYMMETRIC }, Margin::Absolute(AbsoluteMargin::new(0.1).unwrap())),
    ];
    let bits = |c: &FourCells| [c.p11, c.p10, c.p01, c.p00, c.interaction].map(f64::to_bits);
    for (boundary, margin) in boundaries {
        for ls in [&shared, &per_state] {
            let whole = boundary.cells(&batch(&mu, ls, n, d), &margin).unwrap();
            // Chunks of 3 end with a one-state chunk (97 = 32 * 3 + 1).
            let sizes: &[usize] = if ls.len() == d { &[1, 7, 50, 97] } else { &[3, 7, 50, 97] };
            for &chunk in sizes {
                let mut acc = boundary.chunked_cells(&margin, d).unwrap();
                for start in (0..n).step_by(chunk) {
                    let rows = chunk.min(n - start);
                    let ls_part = if ls.len() == d { &ls[..] } else { &ls[start * d..(start + rows) * d] };
                    acc.add(&batch(&mu[start * d..(start + rows) * d], ls_part, rows, d)).unwrap();
                }
                let got = acc.finish().unwrap();
                assert_eq!(bits(&got.cells), bits(&whole.cells), "{boundary:?}, chunks of {chunk}");
                assert_eq!(got.latent_threshold, whole.latent_threshold);
                assert_eq!(got.thresholds, whole.thresholds);
            }
        }
        // A chunk with another shared log sigma, or no chunk at all, is an error.
        let mut acc = boundary.chunked_cells(&margin, d).unwrap();
        assert!(acc.finish().is_err());
        acc.add(&batch(&mu[..d], &shared, 1, d)).unwrap();
        let other = vec![0.0; d];
        assert!(acc.add(&batch(&mu[d..2 * d], &other, 1, d)).is_err());
    }
}
