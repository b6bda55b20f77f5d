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

use crate::pair::UpdateThreads;
use crate::real::Real;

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

    /// Starts a step: returns `(step_size, sqrt(1 - b2^t))` for the update ([`Adam::delta`], [`Adam::step_policy`]).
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
    /// One step over the policy's parameter groups, which lie in the moment vectors in the order
    /// actor, critic, log sigma; every gradient is first scaled by `coef` (the global gradient-norm
    /// clip). Adam is elementwise, so the work is split at the middle of the concatenated vector
    /// between the two update threads without changing any result: the calling thread takes the
    /// first part of the actor, the other thread the rest.
    pub fn step_policy<T: Real>(
        &mut self,
        lr: f64,
        coef: f64,
        (p_actor, g_actor): (&mut [T], &[T]),
        (p_critic, g_critic): (&mut [T], &[T]),
        (p_log_std, g_log_std): (&mut [f64], &[f64]),
        threads: &UpdateThreads,
    ) {
        let step = self.begin_step(lr);
        let hyper = (self.beta1, self.beta2, self.eps);
        let (na, nc) = (g_actor.len(), g_critic.len());
        let split = ((na + nc + g_log_std.len()) / 2).min(na);
        let (m_actor, m_rest) = self.m.split_at_mut(na);
        let (v_actor, v_rest) = self.v.split_at_mut(na);
        let (m_critic, m_log_std) = m_rest.split_at_mut(nc);
        let (v_critic, v_log_std) = v_rest.split_at_mut(nc);
        let (p_first, p_second) = p_actor.split_at_mut(split);
        let (g_first, g_second) = g_actor.split_at(split);
        let (m_first, m_second) = m_actor.split_at_mut(split);
        let (v_first, v_second) = v_actor.split_at_mut(split);
        threads.join(
            || adam_apply(p_first, g_first, m_first, v_first, coef, step, hyper),
            || {
                adam_apply(p_second, g_second, m_second, v_second, coef, step, hyper);
                adam_apply(p_critic, g_critic, m_critic, v_critic, coef, step, hyper);
                adam_apply(p_log_std, g_log_std, m_log_std, v_log_std, coef, step, hyper);
            },
        );
    }
}

/// The Adam update of [`Adam::delta`] over slices (same arithmetic). On x86-64 with AVX2 the same
/// code is compiled for 4-wide vectors; no FMA is enabled, so the results are bit-identical.
#[inline]
fn adam_apply<T: Real>(
    params: &mut [T],
    grads: &[T],
    m: &mut [f64],
    v: &mut [f64],
    coef: f64,
    step: (f64, f64),
    hyper: (f64, f64, f64),
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked above).
            unsafe { adam_apply_avx2(params, grads, m, v, coef, step, hyper) };
            return;
        }
    }
    adam_apply_portable(params, grads, m, v, coef, step, hyper)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn adam_apply_avx2<T: Real>(
    params: &mut [T],
    grads: &[T],
    m: &mut [f64],
    v: &mut [f64],
    coef: f64,
    step: (f64, f64),
    hyper: (f64, f64, f64),
) {
    adam_apply_portable(params, grads, m, v, coef, step, hyper)
}

/// Adam in the parameter precision `T`, as torch keeps `exp_avg`/`exp_avg_sq` in the parameter dtype
/// (moments are stored as f64 but hold `T` values). For f64 this is exactly [`Adam::delta`].
#[inline(always)]
fn adam_apply_portable<T: Real>(
    params: &mut [T],
    grads: &[T],
    m: &mut [f64],
    v: &mut [f64],
    coef: f64,
    step: (f64, f64),
    (b1, b2, eps): (f64, f64, f64),
) {
    // 1 - beta is formed in f64, as torch takes it from a Python float.
    let (one_b1, one_b2) = (T::from_f64(1.0 - b1), T::from_f64(1.0 - b2));
    let (b1, b2, eps, coef) = (T::from_f64(b1), T::from_f64(b2), T::from_f64(eps), T::from_f64(coef));
    let (step_size, bc2_sqrt) = (T::from_f64(step.0), T::from_f64(step.1));
    for (((p, g), m), v) in params.iter_mut().zip(grads).zip(m.iter_mut()).zip(v.iter_mut()) {
        let g = g.mul(coef);
        let mm = b1.mul(T::from_f64(*m)).add(one_b1.mul(g));
        let vv = b2.mul(T::from_f64(*v)).add(one_b2.mul(g.mul(g)));
        *m = mm.to_f64();
        *v = vv.to_f64();
        *p = p.sub(step_size.mul(mm).div(vv.sqrt().div(bc2_sqrt).add(eps)));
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
