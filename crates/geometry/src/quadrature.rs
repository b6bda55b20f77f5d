//! Deterministic expectations E[f(mu + sigma eps)], eps ~ N(0, 1), by two independent methods:
//! Gauss-Hermite with many nodes, and adaptive Gauss-Kronrod (G7/K15) on a truncated interval.
//! Tests validate them against each other; the entropy reference uses Gauss-Kronrod.

// Index loops over parallel fixed-size arrays (nodes, weights, vector components) read clearer here.
#![allow(clippy::needless_range_loop)]

use std::f64::consts::PI;
use std::sync::OnceLock;

/// Gauss-Hermite rule for the weight e^{-x^2} (physicists' convention).
#[derive(Debug, Clone)]
pub struct GaussHermite {
    pub nodes: Vec<f64>,
    pub weights: Vec<f64>,
}

impl GaussHermite {
    /// n-point rule, nodes by Newton iteration on the orthonormal Hermite recurrence with the
    /// standard asymptotic initial guesses. Accurate to ~1e-14 for n up to a few hundred.
    pub fn new(n: usize) -> Self {
        assert!(n >= 1, "Gauss-Hermite needs at least one node");
        let mut nodes = vec![0.0; n];
        let mut weights = vec![0.0; n];
        let pim4 = PI.powf(-0.25);
        let m = n.div_ceil(2);
        let nf = n as f64;
        let mut z = 0.0f64;
        for i in 0..m {
            z = match i {
                0 => (2.0 * nf + 1.0).sqrt() - 1.85575 * (2.0 * nf + 1.0).powf(-1.0 / 6.0),
                1 => z - 1.14 * nf.powf(0.426) / z,
                2 => 1.86 * z - 0.86 * nodes[0],
                3 => 1.91 * z - 0.91 * nodes[1],
                _ => 2.0 * z - nodes[i - 2],
            };
            let mut pp = 0.0;
            for _ in 0..100 {
                let mut p1 = pim4;
                let mut p2 = 0.0;
                for j in 0..n {
                    let p3 = p2;
                    p2 = p1;
                    let jf = j as f64;
                    p1 = z * (2.0 / (jf + 1.0)).sqrt() * p2 - (jf / (jf + 1.0)).sqrt() * p3;
                }
                pp = (2.0 * nf).sqrt() * p2;
                let z1 = z;
                z = z1 - p1 / pp;
                if (z - z1).abs() <= 1e-15 * z.abs().max(1.0) {
                    break;
                }
            }
            nodes[i] = z;
            nodes[n - 1 - i] = -z;
            weights[i] = 2.0 / (pp * pp);
            weights[n - 1 - i] = weights[i];
        }
        GaussHermite { nodes, weights }
    }

    /// The shared 150-node rule (the Newton iteration above is verified up to n = 150).
    pub fn default_rule() -> &'static GaussHermite {
        static RULE: OnceLock<GaussHermite> = OnceLock::new();
        RULE.get_or_init(|| GaussHermite::new(150))
    }

    /// E[f(mu + sigma eps)] for eps ~ N(0, 1): sum_i w_i f(mu + sigma sqrt2 x_i) / sqrt(pi).
    pub fn gaussian_expectation(&self, mu: f64, sigma: f64, mut f: impl FnMut(f64) -> f64) -> f64 {
        let s = sigma * std::f64::consts::SQRT_2;
        let mut acc = 0.0;
        for (x, w) in self.nodes.iter().zip(&self.weights) {
            acc += w * f(mu + s * x);
        }
        acc / PI.sqrt()
    }
}

// QUADPACK qk15 abscissae and weights (Kronrod 15 points, embedded Gauss 7 points).
const XGK: [f64; 8] = [
    0.991_455_371_120_812_6,
    0.949_107_912_342_758_5,
    0.864_864_423_359_769_1,
    0.741_531_185_599_394_4,
    0.586_087_235_467_691_1,
    0.405_845_151_377_397_2,
    0.207_784_955_007_898_5,
    0.0,
];
const WGK: [f64; 8] = [
    0.022_935_322_010_529_22,
    0.063_092_092_629_978_55,
    0.104_790_010_322_250_2,
    0.140_653_259_715_525_9,
    0.169_004_726_639_267_9,
    0.190_350_578_064_785_4,
    0.204_432_940_075_298_9,
    0.209_482_141_084_727_8,
];
const WG: [f64; 4] =
    [0.129_484_966_168_869_7, 0.279_705_391_489_276_7, 0.381_830_050_505_118_9, 0.417_959_183_673_469_4];

/// One G7/K15 panel on [a, b] for a vector-valued integrand: (Kronrod estimate, max over
/// components of |Kronrod - Gauss|).
pub fn gauss_kronrod_15<const K: usize>(a: f64, b: f64, f: &mut impl FnMut(f64) -> [f64; K]) -> ([f64; K], f64) {
    let c = 0.5 * (a + b);
    let h = 0.5 * (b - a);
    let fc = f(c);
    let mut k = [0.0; K];
    let mut g = [0.0; K];
    for i in 0..K {
        k[i] = WGK[7] * fc[i];
        g[i] = WG[3] * fc[i];
    }
    for j in 0..7 {
        let dx = h * XGK[j];
        let fl = f(c - dx);
        let fr = f(c + dx);
        for i in 0..K {
            let s = fl[i] + fr[i];
            k[i] += WGK[j] * s;
            if j % 2 == 1 {
                g[i] += WG[j / 2] * s;
            }
        }
    }
    let mut err = 0.0f64;
    for i in 0..K {
        err = err.max(((k[i] - g[i]) * h).abs());
        k[i] *= h;
    }
    (k, err)
}

/// Adaptive G7/K15 integral of a vector-valued f over [a, b]: bisects the panel with the largest
/// error estimate until the summed estimate is below `tol` (or `max_panels` panels exist).
pub fn integrate_adaptive<const K: usize>(
    a: f64,
    b: f64,
    tol: f64,
    max_panels: usize,
    mut f: impl FnMut(f64) -> [f64; K],
) -> [f64; K] {
    let initial = 8;
    let mut panels: Vec<(f64, f64, [f64; K], f64)> = Vec::with_capacity(max_panels.max(initial) + 1);
    let w = (b - a) / initial as f64;
    for i in 0..initial {
        let lo = a + w * i as f64;
        let hi = if i + 1 == initial { b } else { lo + w };
        let (v, e) = gauss_kronrod_15(lo, hi, &mut f);
        panels.push((lo, hi, v, e));
    }
    while panels.len() < max_panels {
        let total_err: f64 = panels.iter().map(|p| p.3).sum();
        if total_err <= tol {
            break;
        }
        let (worst, _) = panels.iter().enumerate().max_by(|x, y| x.1.3.total_cmp(&y.1.3)).expect("at least one panel");
        let (lo, hi, _, _) = panels.swap_remove(worst);
        let mid = 0.5 * (lo + hi);
        let (v1, e1) = gauss_kronrod_15(lo, mid, &mut f);
        let (v2, e2) = gauss_kronrod_15(mid, hi, &mut f);
        panels.push((lo, mid, v1, e1));
        panels.push((mid, hi, v2, e2));
    }
    // Sum in a fixed order (by left end) so the result does not depend on the bisection history.
    panels.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut out = [0.0; K];
    for p in &panels {
        for i in 0..K {
            out[i] += p.2[i];
        }
    }
    out
}

/// Scalar convenience wrapper around [`integrate_adaptive`].
pub fn integrate_adaptive_scalar(a: f64, b: f64, tol: f64, max_panels: usize, mut f: impl FnMut(f64) -> f64) -> f64 {
    integrate_adaptive(a, b, tol, max_panels, |x| [f(x)])[0]
}

/// Half-width of the truncated eps interval: the N(0,1) mass beyond 14 is ~1e-44, far below f64
/// resolution for integrands growing at most polynomially.
pub const EPS_TRUNCATION: f64 = 14.0;

/// E[f(mu + sigma eps)], eps ~ N(0, 1), for a vector-valued f, by adaptive Gauss-Kronrod in eps
/// over [-14, 14] to an absolute tolerance of 1e-14 times (1 + max |f(mu)|).
pub fn gaussian_expectation_adaptive<const K: usize>(
    mu: f64,
    sigma: f64,
    mut f: impl FnMut(f64) -> [f64; K],
) -> [f64; K] {
    let scale = 1.0 + f(mu).iter().fold(0.0f64, |m, v| m.max(v.abs()));
    integrate_adaptive(-EPS_TRUNCATION, EPS_TRUNCATION, 1e-14 * scale, 4000, |e| {
        let p = crate::special::normal_pdf(e);
        let mut v = f(mu + sigma * e);
        for x in v.iter_mut() {
            *x *= p;
        }
        v
    })
}

/// E[f(mu + sigma eps)], eps ~ N(0, 1), by the trapezoidal rule in eps on [-14, 14] with step
/// h = 0.01 / max(1, sigma).
///
/// For integrands analytic in a strip (tanh and log sech have their nearest poles at
/// Im u = pi/2, i.e. Im eps = pi/(2 sigma)) the trapezoidal rule on the real line converges
/// geometrically, with error ~ exp(-pi^2 / (sigma h)) = exp(-100 pi^2) here; it is an independent
/// cross-check of the adaptive rule.
pub fn gaussian_expectation_trapezoid<const K: usize>(
    mu: f64,
    sigma: f64,
    mut f: impl FnMut(f64) -> [f64; K],
) -> [f64; K] {
    let h = 0.01 / sigma.max(1.0);
    let n = (EPS_TRUNCATION / h).ceil() as i64;
    let mut acc = [0.0; K];
    for j in -n..=n {
        let e = j as f64 * h;
        let p = crate::special::normal_pdf(e);
        let v = f(mu + sigma * e);
        for i in 0..K {
            acc[i] += p * v[i];
        }
    }
    acc.map(|a| a * h)
}
