//! Adam (Kingma and Ba 2015) exactly as `torch.optim.Adam` computes it (default, non-fused path):
//!
//! ```text
//! t += 1;  m = b1 m + (1 - b1) g;  v = b2 v + (1 - b2) g^2
//! p -= (lr / (1 - b1^t)) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)
//! ```
//!
//! CleanRL passes `eps = 1e-5`; SB3's `ActorCriticPolicy` also sets `eps = 1e-5` when the optimiser is
//! Adam and no `optimizer_kwargs` are given (read from `stable_baselines3/common/policies.py`), so both
//! presets use 1e-5; torch's own default (1e-8) is available through the config. Moments are kept in
//! f64 whatever the parameter precision.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Number of steps taken.
    pub t: u64,
    pub m: Vec<f64>,
    pub v: Vec<f64>,
}

impl Adam {
    pub fn new(num_params: usize, eps: f64) -> Self {
        Self { beta1: 0.9, beta2: 0.999, eps, t: 0, m: vec![0.0; num_params], v: vec![0.0; num_params] }
    }

    /// Starts a step: returns `(step_size, sqrt(1 - b2^t))` for [`Adam::update`].
    pub fn begin_step(&mut self, lr: f64) -> (f64, f64) {
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        (lr / bc1, bc2.sqrt())
    }

    /// Updates parameter `i` with gradient `g` and returns the change to add to the parameter.
    #[inline]
    pub fn delta(&mut self, i: usize, g: f64, step: (f64, f64)) -> f64 {
        let m = self.beta1 * self.m[i] + (1.0 - self.beta1) * g;
        let v = self.beta2 * self.v[i] + (1.0 - self.beta2) * g * g;
        self.m[i] = m;
        self.v[i] = v;
        -step.0 * m / (v.sqrt() / step.1 + self.eps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against the published algorithm (Kingma and Ba 2015, Algorithm 1, with eps added to the
    /// bias-corrected sqrt(v) as torch does), written out independently.
    #[test]
    fn matches_published_update() {
        let grads = [[0.5, -1.0], [0.1, 2.0], [-0.3, 0.0]];
        let (lr, eps) = (1e-2, 1e-5);
        let mut adam = Adam::new(2, eps);
        let mut p = [1.0, -2.0];
        let (mut m, mut v, mut q) = ([0.0f64; 2], [0.0f64; 2], [1.0f64, -2.0]);
        for (t, g) in grads.iter().enumerate() {
            let step = adam.begin_step(lr);
            for i in 0..2 {
                p[i] += adam.delta(i, g[i], step);
                m[i] = 0.9 * m[i] + 0.1 * g[i];
                v[i] = 0.999 * v[i] + 0.001 * g[i] * g[i];
                let mhat = m[i] / (1.0 - 0.9f64.powi(t as i32 + 1));
                let vhat = v[i] / (1.0 - 0.999f64.powi(t as i32 + 1));
                q[i] -= lr * mhat / (vhat.sqrt() + eps);
            }
        }
        for i in 0..2 {
            assert!((p[i] - q[i]).abs() < 1e-14, "{} vs {}", p[i], q[i]);
        }
        // First step moves every coordinate with a nonzero gradient by almost exactly lr.
        let mut a = Adam::new(1, 1e-8);
        let s = a.begin_step(0.1);
        assert!((a.delta(0, 3.0, s) + 0.1).abs() < 1e-8);
    }
}
