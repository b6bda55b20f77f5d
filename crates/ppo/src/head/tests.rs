//! Tests of the policy heads: log-densities and their gradients against finite differences, entropies, the latent box, the four cells on a per-dimension box.

use super::*;
use geometry::cells::PolicyBatch;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn fd_check(head: &ActionHead, out: &[f64], ls: &[f64], x: &[f64]) {
    let mut d_out = vec![0.0; out.len()];
    let mut d_ls = vec![0.0; ls.len()];
    head.log_prob_grad(out, ls, x, &mut d_out, &mut d_ls).unwrap();
    let h = 1e-6;
    for k in 0..out.len() {
        let (mut p, mut m) = (out.to_vec(), out.to_vec());
        p[k] += h;
        m[k] -= h;
        let fd = (head.log_prob(&p, ls, x).unwrap() - head.log_prob(&m, ls, x).unwrap()) / (2.0 * h);
        assert!((fd - d_out[k]).abs() < 1e-6 * (1.0 + fd.abs()), "{:?} out {k}: {fd} vs {}", head.kind, d_out[k]);
    }
    if head.has_latent_gaussian() {
        for k in 0..ls.len() {
            let (mut p, mut m) = (ls.to_vec(), ls.to_vec());
            p[k] += h;
            m[k] -= h;
            let fd = (head.log_prob(out, &p, x).unwrap() - head.log_prob(out, &m, x).unwrap()) / (2.0 * h);
            assert!((fd - d_ls[k]).abs() < 1e-6 * (1.0 + fd.abs()));
        }
    }
}

#[test]
fn log_prob_gradients_match_finite_differences() {
    let g = ActionHead::new(HeadKind::Tanh, SquashMap::Tanh11, vec![-1.0; 3], vec![1.0; 3], None).unwrap();
    fd_check(&g, &[0.3, -1.2, 2.0], &[0.1, -0.5, 0.0], &[0.5, -2.0, 1.0]);
    let b = ActionHead::new(HeadKind::Beta, SquashMap::Tanh01, vec![0.0; 2], vec![1.0; 2], None).unwrap();
    fd_check(&b, &[0.3, -1.2, 2.0, 0.1], &[0.0, 0.0], &[0.2, 0.9]);
}

#[test]
fn gaussian_log_prob_matches_formula_and_sampling_is_reproducible() {
    let g = ActionHead::new(HeadKind::Tanh, SquashMap::Tanh01, vec![0.0; 2], vec![1.0; 2], Some(10.0)).unwrap();
    let (mu, ls) = ([0.5, -0.25], [0.2, -0.3]);
    let mut c = ClipCounts::default();
    let mut u1 = [0.0; 2];
    let mut u2 = [0.0; 2];
    let lp1 = g.sample(&mu, &ls, &mut ChaCha8Rng::seed_from_u64(4), &mut u1, &mut c).unwrap();
    let lp2 = g.sample(&mu, &ls, &mut ChaCha8Rng::seed_from_u64(4), &mut u2, &mut c).unwrap();
    assert_eq!((u1, lp1), (u2, lp2));
    let want: f64 = (0..2)
        .map(|i| {
            let s = f64::exp(ls[i]);
            -((u1[i] - mu[i]) / s).powi(2) / 2.0 - s.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
        })
        .sum();
    assert!((lp1 - want).abs() < 1e-12);
    assert!((g.log_prob(&mu, &ls, &u1).unwrap() - want).abs() < 1e-12);
}

#[test]
fn latent_box_clips_only_the_executed_copy_and_counts() {
    let g = ActionHead::new(HeadKind::Tanh, SquashMap::Tanh01, vec![0.0; 3], vec![1.0; 3], Some(10.0)).unwrap();
    let mut c = ClipCounts::default();
    let mut a = [0.0; 3];
    let u = [12.0, -0.5, -30.0];
    g.execute(&u, &mut a, &mut c);
    assert_eq!(c.latent_components, 2);
    assert_eq!(c.latent_steps, 1);
    assert_eq!(a[0], 0.5 * (10f64.tanh() + 1.0));
    assert_eq!(a[1], 0.5 * ((-0.5f64).tanh() + 1.0));
    g.execute(&[0.0, 0.0, 0.0], &mut a, &mut c);
    assert_eq!(c.latent_steps, 1);
    // Clip head and affine tanh boxes.
    let clip = ActionHead::new(HeadKind::Clip, SquashMap::Tanh11, vec![-1.0; 1], vec![1.0; 1], None).unwrap();
    clip.execute(&[1.7], &mut a[..1], &mut c);
    assert_eq!(a[0], 1.0);
    let wide = ActionHead::new(HeadKind::Tanh, SquashMap::Tanh11, vec![-2.0; 1], vec![4.0; 1], None).unwrap();
    wide.execute(&[0.0], &mut a[..1], &mut c);
    assert_eq!(a[0], 1.0);
}

#[test]
fn beta_concentrations_are_at_least_one_and_bad_outputs_error() {
    let b = ActionHead::new(HeadKind::Beta, SquashMap::Tanh01, vec![0.0; 1], vec![1.0; 1], None).unwrap();
    let d = b.beta_params(&[-50.0, 3.0], 0).unwrap();
    assert!(d.alpha >= 1.0 && d.beta > 4.0);
    assert!(b.beta_params(&[f64::NAN, 0.0], 0).is_err());
    let mut c = ClipCounts::default();
    let mut x = [0.0];
    assert!(b.sample(&[f64::INFINITY, 0.0], &[0.0], &mut ChaCha8Rng::seed_from_u64(0), &mut x, &mut c).is_err());
}

/// A clip head on a box that differs per dimension: its cells (at an absolute margin, the clip
/// convention) are those of each dimension's own box with the margin a fraction of its range,
/// computed here directly from the normal CDF.
#[test]
fn a_clip_head_on_a_per_dimension_box_has_each_dimensions_cells() {
    use statrs::distribution::{ContinuousCDF, Normal};
    let (low, high) = (vec![-2.0, 0.0, -0.5], vec![2.0, 1.0, 3.5]);
    let head = ActionHead::new(HeadKind::Clip, SquashMap::Tanh11, low.clone(), high.clone(), None).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (n, d) = (40, 3);
    let mu: Vec<f64> = (0..n * d)
        .map(|k| {
            let (lo, hi) = (low[k % d], high[k % d]);
            lo + (hi - lo)
                * (rand_distr::Distribution::<f64>::sample(&rand_distr::Uniform::new(-0.2, 1.2).unwrap(), &mut rng))
        })
        .collect();
    let ls = vec![-1.0, -2.0, 0.3];
    let (gm, gl) = head.geometry_rows(&mu, &ls, n);
    let batch = PolicyBatch::new(&gm, &gl, n, d).unwrap();
    let m = 0.05;
    let margin = head.kind.margin(m).unwrap();
    let cells = head.boundary().unwrap().unwrap().cells(&batch, &margin).unwrap().cells;
    let (mut p11, mut p10, mut p01) = (0.0, 0.0, 0.0);
    for s in 0..n {
        for i in 0..d {
            let (lo, hi) = (low[i], high[i]);
            let (a, b) = (lo + m * (hi - lo), hi - m * (hi - lo));
            let sigma = ls[i].exp();
            let near = |centre: f64| {
                let g = Normal::new(centre, sigma).unwrap();
                g.cdf(a) + 1.0 - g.cdf(b)
            };
            let x = mu[s * d + i];
            p11 += near(x);
            p10 += f64::from(!(a..=b).contains(&x));
            p01 += near(0.5 * (lo + hi));
        }
    }
    let k = (n * d) as f64;
    for (what, got, want) in [("P11", cells.p11, p11 / k), ("P10", cells.p10, p10 / k), ("P01", cells.p01, p01 / k)] {
        assert!((got - want).abs() < 1e-10, "{what}: head {got}, direct {want}");
    }
    // A box shared by every dimension keeps its own coordinates.
    let uniform = ActionHead::new(HeadKind::Clip, SquashMap::Tanh11, vec![-2.0; 3], vec![2.0; 3], None).unwrap();
    assert_eq!(uniform.geometry_rows(&mu, &ls, n).0.as_ref(), &mu[..]);
}
