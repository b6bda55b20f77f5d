//! Action maps, stable log-Jacobians, margins: the paper's constants and independent checks.

use geometry::cells::PolicyBatch;
use geometry::maps::*;
use geometry::margin::*;
use geometry::report::{GeometryReport, Margin};
use geometry::special::softplus;
use proptest::prelude::*;

#[test]
fn u_star_at_five_percent_is_the_paper_constant() {
    let m = RangeMargin::new(0.05).unwrap();
    assert!((m.latent_threshold() - 1.4722194896).abs() < 1e-10, "{}", m.latent_threshold());
    assert!((m.latent_threshold() - 0.9f64.atanh()).abs() < 1e-15);
    assert_eq!(m.normalized_threshold(), 0.9);
}

#[test]
fn tanh_of_ten_and_the_inert_latent_clip() {
    let gap = 1.0 - 10f64.tanh();
    // tanh 10 = 1 - 4.1e-9 (to the two digits the paper quotes).
    assert!((gap - 4.1e-9).abs() < 0.05e-9, "1 - tanh 10 = {gap:e}");
    // Executed difference on the [0, 1] scale between the clipped (u = 10) and any larger latent
    // is at most (1 - tanh 10)/2, below 2.1e-9.
    let diff = SquashMap::Tanh01.apply(1e3) - SquashMap::Tanh01.apply(10.0);
    assert!(diff > 0.0 && diff < 2.1e-9, "{diff:e}");
    assert!(0.5 * gap < 2.1e-9);
}

#[test]
fn stable_log_jacobian_is_finite_where_the_naive_form_is_minus_infinity() {
    for &u in &[10.0, 20.0, 50.0, 1e3] {
        for &s in &[u, -u] {
            assert!(log_jacobian_01(s).is_finite() && log_jacobian_11(s).is_finite(), "u = {s}");
            // Asymptote 2 (log 2 - |u|) (minus log 2 for [0, 1]).
            let asym = 2.0 * (std::f64::consts::LN_2 - s.abs());
            if s.abs() >= 20.0 {
                assert!((log_jacobian_11(s) - asym).abs() <= 1e-12 * asym.abs());
            }
        }
    }
    for &u in &[20.0, 50.0, 1e3, -20.0, -50.0, -1e3] {
        assert_eq!(naive_log_jacobian_11(u), f64::NEG_INFINITY, "naive form at u = {u}");
    }
    assert!(naive_log_jacobian_11(10.0).is_finite());
}

#[test]
fn naive_form_agrees_where_it_is_accurate() {
    for i in -500..=500 {
        let u = i as f64 * 0.01;
        assert!((log_jacobian_11(u) - naive_log_jacobian_11(u)).abs() < 1e-12, "u = {u}");
        assert!((log_jacobian_01(u) - (naive_log_jacobian_11(u) - std::f64::consts::LN_2)).abs() < 1e-12);
    }
}

fn appendix_l01(u: f64) -> f64 {
    std::f64::consts::LN_2 - 2.0 * u - 2.0 * softplus(-2.0 * u)
}

proptest! {
    #[test]
    fn matches_the_appendix_formula_literally(u in -300.0f64..300.0) {
        let a = appendix_l01(u);
        let b = log_jacobian_01(u);
        prop_assert!((a - b).abs() <= 1e-12 * (1.0 + a.abs()), "u={} {} {}", u, a, b);
        prop_assert!((log_jacobian_11(u) - (a + std::f64::consts::LN_2)).abs() <= 1e-12 * (1.0 + a.abs()));
    }

    #[test]
    fn derivative_is_minus_two_tanh_by_finite_differences(u in -25.0f64..25.0) {
        let h = 1e-5;
        for map in [SquashMap::Tanh01, SquashMap::Tanh11] {
            let fd = (map.log_jacobian(u + h) - map.log_jacobian(u - h)) / (2.0 * h);
            prop_assert!((fd - map.d_log_jacobian(u)).abs() < 1e-8, "u={} fd={} an={}", u, fd, map.d_log_jacobian(u));
        }
        prop_assert_eq!(d_log_jacobian(u), -2.0 * u.tanh());
    }

    #[test]
    fn log_jacobian_is_log_of_the_forward_map_derivative(u in -4.0f64..4.0) {
        // Independent: differentiate the forward map numerically.
        let h = 1e-6;
        for map in [SquashMap::Tanh01, SquashMap::Tanh11] {
            let da = (map.apply(u + h) - map.apply(u - h)) / (2.0 * h);
            prop_assert!((da.ln() - map.log_jacobian(u)).abs() < 1e-6);
        }
        let aff = TanhAffine::new(-3.0, 5.0).unwrap();
        let da = (aff.apply(u + h) - aff.apply(u - h)) / (2.0 * h);
        prop_assert!((da.ln() - aff.log_jacobian(u)).abs() < 1e-6);
    }

    #[test]
    fn fused_log_sech2_and_tanh_match(u in -800.0f64..800.0) {
        let (l, t) = log_sech2_and_tanh(u);
        prop_assert!((t - u.tanh()).abs() <= 4.0 * f64::EPSILON * u.tanh().abs().max(f64::MIN_POSITIVE) + 1e-300);
        prop_assert!((l - log_sech2(u)).abs() <= 4.0 * f64::EPSILON * (1.0 + l.abs()));
    }

    #[test]
    fn affine_unit_box_is_tanh01(u in -40.0f64..40.0) {
        let aff = TanhAffine::new(0.0, 1.0).unwrap();
        prop_assert!((aff.apply(u) - SquashMap::Tanh01.apply(u)).abs() < 1e-15);
        prop_assert!((aff.log_jacobian(u) - SquashMap::Tanh01.log_jacobian(u)).abs() < 1e-13);
    }

    #[test]
    fn u_star_decreases_with_the_margin(m1 in 0.001f64..0.499, m2 in 0.001f64..0.499) {
        let (a, b) = (RangeMargin::new(m1).unwrap(), RangeMargin::new(m2).unwrap());
        if m1 < m2 { prop_assert!(a.latent_threshold() > b.latent_threshold()); }
        prop_assert!((a.latent_threshold() - (1.0 - 2.0 * m1).atanh()).abs() < 1e-12);
        // |tanh u*| = 1 - 2m: the latent and normalized criteria are the same set.
        prop_assert!((a.latent_threshold().tanh() - a.normalized_threshold()).abs() < 1e-14);
    }
}

#[test]
fn clip_and_boxes() {
    let c = Clip::new(0.0, 1.0).unwrap();
    assert_eq!(c.apply(-3.0), 0.0);
    assert_eq!(c.apply(0.25), 0.25);
    assert_eq!(c.apply(7.0), 1.0);
    assert!(Clip::new(1.0, 1.0).is_err());
    assert!(Clip::new(f64::NAN, 1.0).is_err());
    assert_eq!(ActionBox::UNIT.centre(), 0.5);
    assert_eq!(ActionBox::SYMMETRIC.centre(), 0.0);
    assert_eq!(SquashMap::Tanh11.apply(0.0), 0.0);
    assert_eq!(SquashMap::Tanh01.apply(0.0), 0.5);
}

#[test]
fn map_names_parse_and_reject_unknown() {
    for &name in ActionMap::NAMES {
        assert_eq!(name.parse::<ActionMap>().unwrap().name(), name);
    }
    let e = "tanh".parse::<ActionMap>().unwrap_err().to_string();
    assert!(e.contains("\"tanh\"") && e.contains("tanh01"), "{e}");
    assert!("clip01".parse::<SquashMap>().is_err());
}

#[test]
fn margins_validate_their_domain() {
    for bad in [0.0, 0.5, -0.1, 0.7, f64::NAN, f64::INFINITY] {
        let e = RangeMargin::new(bad).unwrap_err().to_string();
        assert!(e.contains("(0, 0.5)"), "{e}");
    }
    assert!(RangeMargin::new(0.01).is_ok() && RangeMargin::new(0.49).is_ok());
    assert!(AbsoluteMargin::new(0.0).is_err() && AbsoluteMargin::new(-1.0).is_err());
    assert!(AbsoluteMargin::new(0.5).unwrap().check_fits(&ActionBox::UNIT).is_err());
    assert!(AbsoluteMargin::new(0.5).unwrap().check_fits(&ActionBox::SYMMETRIC).is_ok());
}

#[test]
fn the_two_conventions_convert_only_through_a_box() {
    let abs = AbsoluteMargin::new(0.05).unwrap();
    // 0.05 from either bound is 5% of [0, 1] but 2.5% of [-1, 1] (Table tab:isolation).
    assert!((abs.to_range(&ActionBox::UNIT).unwrap().fraction() - 0.05).abs() < 1e-15);
    assert!((abs.to_range(&ActionBox::SYMMETRIC).unwrap().fraction() - 0.025).abs() < 1e-15);
    let m = RangeMargin::new(0.05).unwrap();
    assert!((m.to_absolute(&ActionBox::SYMMETRIC).distance() - 0.1).abs() < 1e-15);
    assert_eq!(abs.thresholds(&ActionBox::UNIT), (0.05, 0.95));
    // The 5%-of-range motor threshold |a| >= 0.90 (caption of tab:isolation).
    let (lo, hi) = m.to_absolute(&ActionBox::SYMMETRIC).thresholds(&ActionBox::SYMMETRIC);
    assert!((lo + 0.9).abs() < 1e-15 && (hi - 0.9).abs() < 1e-15);
}

#[test]
fn a_clip_map_on_a_per_dimension_box_has_the_cells_of_the_same_policy_on_clip11() {
    // A policy on [-1, 1]^3, and the same policy carried onto [c_i - s_i, c_i + s_i] by
    // x -> c_i + s_i x: clipped there, it is the same clipped policy, so clip_rows must give
    // clip11's cells of the original (computed by clip11's own boundary code).
    let (c, s) = ([0.0, 0.25, 20.0], [2.0, 0.25, 10.0]);
    let mu = [0.3, -0.95, 0.99, -1.4, 0.1, 0.7, 0.0, 1.2, -0.5];
    let ls = [-0.3, -2.0, -1.0];
    let moved: Vec<f64> = mu.iter().enumerate().map(|(k, m)| c[k % 3] + s[k % 3] * m).collect();
    let moved_ls: Vec<f64> = ls.iter().enumerate().map(|(k, l)| l + s[k].ln()).collect();
    let bx = PerDimensionBox::new(
        c.iter().zip(&s).map(|(c, s)| c - s).collect(),
        c.iter().zip(&s).map(|(c, s)| c + s).collect(),
    )
    .unwrap();
    assert_eq!(bx.uniform(), None);
    let (map, m, l) = bx.clip_rows(ActionMap::Clip11, &moved, &moved_ls, 3).unwrap();
    assert_eq!(map, ActionMap::Clip01);
    let margins = [Margin::Range(RangeMargin::paper_default()), Margin::Range(RangeMargin::new(0.2).unwrap())];
    let got = GeometryReport::compute(map.boundary(), &PolicyBatch::new(&m, &l, 3, 3).unwrap(), &margins).unwrap();
    let want =
        GeometryReport::compute(ActionMap::Clip11.boundary(), &PolicyBatch::new(&mu, &ls, 3, 3).unwrap(), &margins)
            .unwrap();
    for (g, w) in got.margins.iter().zip(&want.margins).map(|(g, w)| (&g.cells, &w.cells)) {
        for (x, y) in [(g.p11, w.p11), (g.p10, w.p10), (g.p01, w.p01), (g.p00, w.p00)] {
            assert!((x - y).abs() < 1e-12, "{g:?} vs {w:?}");
        }
    }
    let (ga, wa) = (got.atoms.unwrap(), want.atoms.unwrap());
    assert!((ga.p11 - wa.p11).abs() < 1e-12 && (ga.p00 - wa.p00).abs() < 1e-12, "{ga:?} vs {wa:?}");
    assert!(bx.clip_rows(ActionMap::Tanh11, &moved, &moved_ls, 3).is_err());
    assert!(PerDimensionBox::new(vec![0.0, 1.0], vec![1.0, 1.0]).unwrap_err().to_string().contains("dimension 1"));
    assert!(bx.onto_unit(&moved[..4], &moved_ls, 3).is_err());
    assert!(bx.onto_unit(&moved, &moved_ls, 9).unwrap_err().to_string().contains("one bound per action dimension"));
    assert_eq!(PerDimensionBox::new(vec![-1.0; 2], vec![1.0; 2]).unwrap().uniform(), Some(ActionBox::SYMMETRIC));
}
