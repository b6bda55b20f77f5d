//! Generalized state-dependent exploration (gSDE; Raffin et al. 2022) as Stable-Baselines3's
//! `StateDependentNoiseDistribution` defines it, for the Gaussian heads.
//!
//! The actor's last hidden layer gives features `phi(s)` (`L` values, held constant: SB3's default
//! `learn_features = False`). A parameter matrix `P` (`L x d`, or `L x 1` shared by every action
//! dimension when `full_std = false`) gives standard deviations `S = std(P)` (`exp`, or SB3's
//! `expln`: `exp(P)` for `P <= 0`, `log1p(P) + 1` above). An exploration matrix `E` with entries
//! `E_kj ~ N(0, S_kj^2)` is drawn per environment at the start of every rollout and every
//! `sde_sample_freq` steps (never within a rollout when it is -1), and the latent action is
//!
//! ```text
//! u = mu(s) + phi(s) E,      u_j ~ N(mu_j(s), sigma_j(s)^2),  sigma_j(s)^2 = sum_k phi_k(s)^2 S_kj^2 + 1e-6
//! ```
//!
//! The density, the PPO ratio and both entropies are those of this per-state latent Gaussian: H(u)
//! is its Gaussian entropy, H(a) the paper's antithetic estimator over `N(mu(s), sigma(s)^2)` pushed
//! through the head's tanh map. So a gSDE policy is a per-state log sigma whose value the policy
//! computes (`log sigma_j(s) = log(sigma_j(s)^2) / 2`, carried in the actor output row after the
//! means) and whose gradient goes to `P` ([`Gsde::backward`]), not to the network.

use geometry::special::HALF_LOG_2PI;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// SB3's `epsilon` added to the variance.
pub const VARIANCE_EPSILON: f64 = 1e-6;

geometry::named_enum! {
    /// How the policy explores around its mean.
    pub enum Exploration: "exploration" {
        /// Independent Gaussian noise at every step (the paper's setting).
        Gaussian = "gaussian",
        /// Generalized state-dependent exploration ([`Gsde`]).
        Gsde = "gsde",
    }
}

/// `S^2` and `S S'` for every feature and action dimension ([`Gsde::std_table`]).
#[derive(Clone, Debug, Default)]
pub struct StdTable {
    var: Vec<f64>,
    dvar: Vec<f64>,
}

/// The shape of a gSDE head (SB3's `full_std`, `use_expln`, `sde_sample_freq`) bound to a
/// network: `features` is the width `L` of the actor's last hidden layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Gsde {
    pub features: usize,
    pub action_dim: usize,
    pub full_std: bool,
    pub use_expln: bool,
    /// Steps between new exploration matrices; -1: one per rollout.
    pub sample_freq: i64,
}

impl Gsde {
    /// Length of the parameter matrix `P`.
    pub fn num_params(&self) -> usize {
        self.features * if self.full_std { self.action_dim } else { 1 }
    }

    /// `P`'s entry for feature `k`, action dimension `j`.
    #[inline]
    fn param(&self, p: &[f64], k: usize, j: usize) -> f64 {
        if self.full_std { p[k * self.action_dim + j] } else { p[k] }
    }

    /// `std(P)` and its derivative.
    #[inline]
    fn std_and_derivative(&self, p: f64) -> (f64, f64) {
        if !self.use_expln || p <= 0.0 {
            let e = p.exp();
            (e, e)
        } else {
            // SB3 adds its epsilon inside the log1p branch.
            let q = p + VARIANCE_EPSILON;
            (q.ln_1p() + 1.0, 1.0 / (1.0 + q))
        }
    }

    /// `S^2` and `S S'` of every entry (`L x d`, row-major; broadcast when `full_std` is off),
    /// computed once for many states.
    pub fn std_table(&self, p: &[f64]) -> StdTable {
        let (l, d) = (self.features, self.action_dim);
        let (mut var, mut dvar) = (Vec::with_capacity(l * d), Vec::with_capacity(l * d));
        for k in 0..l {
            for j in 0..d {
                let (s, ds) = self.std_and_derivative(self.param(p, k, j));
                var.push(s * s);
                dvar.push(s * ds);
            }
        }
        StdTable { var, dvar }
    }

    /// `log sigma_j(s)` for one state's features `phi` (`L`) into `out` (`d`).
    pub fn log_std(&self, phi: &[f64], p: &[f64], out: &mut [f64]) {
        self.log_std_with(phi, &self.std_table(p), out)
    }

    /// [`Self::log_std`] with the table of `P`.
    pub fn log_std_with(&self, phi: &[f64], t: &StdTable, out: &mut [f64]) {
        let d = self.action_dim;
        let mut v = vec![VARIANCE_EPSILON; d];
        for (k, &f) in phi.iter().enumerate() {
            let f2 = f * f;
            for (vj, s2) in v.iter_mut().zip(&t.var[k * d..(k + 1) * d]) {
                *vj += f2 * s2;
            }
        }
        for (o, vj) in out.iter_mut().zip(&v) {
            *o = 0.5 * vj.ln();
        }
    }

    /// Adds to `grad` (`P`'s gradient) the gradient through one state's log sigma:
    /// `d log sigma_j / d P_kj = phi_k^2 S_kj S'_kj / sigma_j^2` times `d_log_std[j]`.
    pub fn backward(&self, phi: &[f64], p: &[f64], d_log_std: &[f64], grad: &mut [f64]) {
        self.backward_with(phi, &self.std_table(p), d_log_std, grad)
    }

    /// [`Self::backward`] with the table of `P`.
    pub fn backward_with(&self, phi: &[f64], t: &StdTable, d_log_std: &[f64], grad: &mut [f64]) {
        let d = self.action_dim;
        let mut v = vec![VARIANCE_EPSILON; d];
        for (k, &f) in phi.iter().enumerate() {
            let f2 = f * f;
            for (vj, s2) in v.iter_mut().zip(&t.var[k * d..(k + 1) * d]) {
                *vj += f2 * s2;
            }
        }
        let w: Vec<f64> = d_log_std.iter().zip(&v).map(|(g, vj)| g / vj).collect();
        for (k, &f) in phi.iter().enumerate() {
            let f2 = f * f;
            let dv = &t.dvar[k * d..(k + 1) * d];
            if self.full_std {
                for j in 0..d {
                    grad[k * d + j] += w[j] * f2 * dv[j];
                }
            } else {
                grad[k] += (0..d).map(|j| w[j] * f2 * dv[j]).sum::<f64>();
            }
        }
    }

    /// A fresh exploration matrix (`L x d`, row-major): `E_kj = S_kj z` with standard normals `z`
    /// drawn in row-major order.
    pub fn draw_matrix<R: Rng + ?Sized>(&self, p: &[f64], rng: &mut R, e: &mut Vec<f64>) {
        e.clear();
        for k in 0..self.features {
            for j in 0..self.action_dim {
                let z: f64 = StandardNormal.sample(rng);
                e.push(self.std_and_derivative(self.param(p, k, j)).0 * z);
            }
        }
    }

    /// Whether a new exploration matrix is drawn before rollout step `t` (0-based within the
    /// rollout): at `t = 0`, and every `sample_freq` steps when it is positive.
    pub fn redraw_at(&self, t: usize) -> bool {
        t == 0 || (self.sample_freq > 0 && t.is_multiple_of(self.sample_freq as usize))
    }

    /// The latent sample of one state, `u = mu + phi E`, and its log-density under
    /// `N(mu, sigma(s)^2)` (`mu`, `log_std`: the state's means and log sigma).
    pub fn sample(&self, phi: &[f64], e: &[f64], mu: &[f64], log_std: &[f64], u: &mut [f64]) -> f64 {
        let d = self.action_dim;
        let mut logp = 0.0;
        for j in 0..d {
            let noise: f64 = phi.iter().enumerate().map(|(k, &f)| f * e[k * d + j]).sum();
            u[j] = mu[j] + noise;
            let z = noise * (-log_std[j]).exp();
            logp += -0.5 * z * z - log_std[j] - HALF_LOG_2PI;
        }
        logp
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn total(g: &Gsde, phi: &[f64], p: &[f64], w: &[f64]) -> f64 {
        let mut ls = vec![0.0; g.action_dim];
        g.log_std(phi, p, &mut ls);
        ls.iter().zip(w).map(|(a, b)| a * b).sum()
    }

    #[test]
    fn parameter_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut n01 = || -> f64 { StandardNormal.sample(&mut rng) };
        for (full_std, use_expln) in [(true, false), (false, false), (true, true), (false, true)] {
            let g = Gsde { features: 5, action_dim: 3, full_std, use_expln, sample_freq: -1 };
            let phi: Vec<f64> = (0..5).map(|_| n01()).collect();
            let p: Vec<f64> = (0..g.num_params()).map(|_| 0.8 * n01()).collect();
            let w: Vec<f64> = (0..3).map(|_| n01()).collect();
            let mut grad = vec![0.0; g.num_params()];
            g.backward(&phi, &p, &w, &mut grad);
            let h = 1e-6;
            for i in 0..p.len() {
                let (mut a, mut b) = (p.clone(), p.clone());
                a[i] += h;
                b[i] -= h;
                let fd = (total(&g, &phi, &a, &w) - total(&g, &phi, &b, &w)) / (2.0 * h);
                assert!(
                    (fd - grad[i]).abs() < 1e-6 * (1.0 + fd.abs()),
                    "{full_std}/{use_expln} {i}: {fd} vs {}",
                    grad[i]
                );
            }
        }
    }

    #[test]
    fn the_noise_has_the_state_variance() {
        let g = Gsde { features: 4, action_dim: 2, full_std: true, use_expln: false, sample_freq: 8 };
        let p = vec![-0.5, 0.2, 0.1, -1.0, 0.0, 0.3, -0.2, 0.4];
        let phi = [0.5, -1.0, 0.25, 0.8];
        let mut ls = [0.0; 2];
        g.log_std(&phi, &p, &mut ls);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let (mut e, mut u) = (Vec::new(), [0.0; 2]);
        let n = 20000;
        let mut sq = [0.0; 2];
        for _ in 0..n {
            g.draw_matrix(&p, &mut rng, &mut e);
            g.sample(&phi, &e, &[0.0, 0.0], &ls, &mut u);
            for j in 0..2 {
                sq[j] += u[j] * u[j] / n as f64;
            }
        }
        for j in 0..2 {
            let want = (2.0 * ls[j]).exp() - VARIANCE_EPSILON;
            assert!((sq[j] / want - 1.0).abs() < 0.05, "dim {j}: {} vs {want}", sq[j]);
        }
        assert!(g.redraw_at(0) && g.redraw_at(8) && !g.redraw_at(7));
        let once = Gsde { sample_freq: -1, ..g };
        assert!(once.redraw_at(0) && !once.redraw_at(8));
    }
}
