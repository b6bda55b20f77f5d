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
//! the parameter precision, as torch keeps `exp_avg`/`exp_avg_sq` in the parameter dtype: the
//! networks' in `T`, log sigma's in f64.

use crate::real::Real;
use crate::simd::{self, Isa};
use crate::threads::UpdateThreads;

#[derive(Clone, Debug, PartialEq)]
pub struct Adam<T: Real> {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Number of steps taken.
    pub t: u64,
    /// First and second moments of the networks' parameters, actor then critic.
    pub m: Vec<T>,
    pub v: Vec<T>,
    /// First and second moments of log sigma.
    pub m_log_std: Vec<f64>,
    pub v_log_std: Vec<f64>,
}

impl<T: Real> Adam<T> {
    /// Zero moments for `net_params` network parameters (actor and critic) and `log_std_params`.
    pub fn new(net_params: usize, log_std_params: usize, eps: f64) -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps,
            t: 0,
            m: vec![T::ZERO; net_params],
            v: vec![T::ZERO; net_params],
            m_log_std: vec![0.0; log_std_params],
            v_log_std: vec![0.0; log_std_params],
        }
    }

    /// Both moments over `[actor, critic, log_std]` in f64 (exact: every value is a `T`), the
    /// layout of a checkpoint's `adam.m` and `adam.v`.
    pub fn moments_f64(&self) -> (Vec<f64>, Vec<f64>) {
        let join = |net: &[T], log_std: &[f64]| net.iter().map(|x| x.to_f64()).chain(log_std.iter().copied()).collect();
        (join(&self.m, &self.m_log_std), join(&self.v, &self.v_log_std))
    }

    /// Sets both moments from the layout of [`Adam::moments_f64`]; `None` when a length differs.
    pub fn set_moments_f64(&mut self, m: &[f64], v: &[f64]) -> Option<()> {
        let (n, total) = (self.m.len(), self.m.len() + self.m_log_std.len());
        if m.len() != total || v.len() != total {
            return None;
        }
        for (dst, src) in [(&mut self.m, &m[..n]), (&mut self.v, &v[..n])] {
            dst.iter_mut().zip(src).for_each(|(d, &s)| *d = T::from_f64(s));
        }
        self.m_log_std.copy_from_slice(&m[n..]);
        self.v_log_std.copy_from_slice(&v[n..]);
        Some(())
    }

    /// Starts a step: returns `(step_size, sqrt(1 - b2^t))` for the update ([`Adam::step_policy`]).
    fn begin_step(&mut self, lr: f64) -> (f64, f64) {
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        (lr / bc1, bc2.sqrt())
    }

    /// One step over the policy's parameter groups, actor, critic and log sigma; every gradient is
    /// first scaled by `coef` (the global gradient-norm clip). Adam is elementwise, so the work is
    /// split at the middle of the concatenated parameters between the two update threads without
    /// changing any result: the calling thread takes the first part of the actor, the other thread
    /// the rest.
    pub fn step_policy(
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
        debug_assert_eq!(self.m.len(), na + nc);
        let (m_actor, m_critic) = self.m.split_at_mut(na);
        let (v_actor, v_critic) = self.v.split_at_mut(na);
        let (m_log_std, v_log_std) = (&mut self.m_log_std, &mut self.v_log_std);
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
    m: &mut [T],
    v: &mut [T],
    coef: f64,
    step: (f64, f64),
    hyper: (f64, f64, f64),
) {
    adam_apply_at(simd::ceiling(), params, grads, m, v, coef, step, hyper)
}

/// [`adam_apply`] at the level `isa`.
#[allow(clippy::too_many_arguments)]
fn adam_apply_at<T: Real>(
    isa: Isa,
    params: &mut [T],
    grads: &[T],
    m: &mut [T],
    v: &mut [T],
    coef: f64,
    step: (f64, f64),
    hyper: (f64, f64, f64),
) {
    #[cfg(target_arch = "x86_64")]
    {
        if isa.allows(Isa::Avx2) {
            // SAFETY: `allows` found AVX2 on this CPU.
            unsafe { adam_apply_avx2(params, grads, m, v, coef, step, hyper) };
            return;
        }
    }
    let _ = isa;
    adam_apply_portable(params, grads, m, v, coef, step, hyper)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn adam_apply_avx2<T: Real>(
    params: &mut [T],
    grads: &[T],
    m: &mut [T],
    v: &mut [T],
    coef: f64,
    step: (f64, f64),
    hyper: (f64, f64, f64),
) {
    adam_apply_portable(params, grads, m, v, coef, step, hyper)
}

/// Adam in the parameter precision `T`, as torch computes it.
#[inline(always)]
fn adam_apply_portable<T: Real>(
    params: &mut [T],
    grads: &[T],
    m: &mut [T],
    v: &mut [T],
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
        let mm = b1.mul(*m).add(one_b1.mul(g));
        let vv = b2.mul(*v).add(one_b2.mul(g.mul(g)));
        *m = mm;
        *v = vv;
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
        let threads = UpdateThreads::default();
        // The same two parameters once as a network's and once as log sigma.
        let mut adam = Adam::<f64>::new(2, 2, eps);
        let (mut p, mut log_std) = ([1.0, -2.0], [1.0, -2.0]);
        let (mut m, mut v, mut q) = ([0.0f64; 2], [0.0f64; 2], [1.0f64, -2.0]);
        for (t, g) in grads.iter().enumerate() {
            adam.step_policy(lr, 1.0, (&mut p[..], &g[..]), (&mut [], &[]), (&mut log_std[..], &g[..]), &threads);
            for i in 0..2 {
                m[i] = 0.9 * m[i] + 0.1 * g[i];
                v[i] = 0.999 * v[i] + 0.001 * g[i] * g[i];
                let mhat = m[i] / (1.0 - 0.9f64.powi(t as i32 + 1));
                let vhat = v[i] / (1.0 - 0.999f64.powi(t as i32 + 1));
                q[i] -= lr * mhat / (vhat.sqrt() + eps);
            }
        }
        for i in 0..2 {
            assert!((p[i] - q[i]).abs() < 1e-14, "{} vs {}", p[i], q[i]);
            assert_eq!(p[i], log_std[i]);
        }
        // First step moves every coordinate with a nonzero gradient by almost exactly lr.
        let mut a = Adam::<f64>::new(1, 0, 1e-8);
        let mut x = [0.0];
        a.step_policy(0.1, 1.0, (&mut x[..], &[3.0][..]), (&mut [], &[]), (&mut [], &[]), &threads);
        assert!((x[0] + 0.1).abs() < 1e-8);
    }

    /// The f64 view of the moments (a checkpoint's tensors) reads back into the same moments.
    #[test]
    fn moments_round_trip_through_f64() {
        let mut a = Adam::<f32>::new(3, 2, 1e-5);
        let (mut actor, mut critic, mut log_std) = ([0.5f32, -1.0], [2.0f32], [0.0, -0.5]);
        let threads = UpdateThreads::default();
        let grads = ([0.3, -0.1], [1.5], [0.2, 0.4]);
        a.step_policy(
            1e-3,
            0.7,
            (&mut actor[..], &grads.0[..]),
            (&mut critic[..], &grads.1[..]),
            (&mut log_std[..], &grads.2[..]),
            &threads,
        );
        let (m, v) = a.moments_f64();
        assert_eq!(m.len(), 5);
        let mut b = Adam::<f32>::new(3, 2, 1e-5);
        b.t = a.t;
        b.set_moments_f64(&m, &v).unwrap();
        assert_eq!(a, b);
        assert!(b.set_moments_f64(&m[1..], &v).is_none());
    }

    /// Each level this CPU runs, forced, against the portable loop: the same bits, in both
    /// precisions.
    #[test]
    fn every_simd_path_matches_the_portable_one() {
        fn check<T: Real>() {
            let n = 37;
            let value = |i: usize, s: f64| T::from_f64(((i as f64) * s).sin());
            let grads: Vec<T> = (0..n).map(|i| value(i, 0.7)).collect();
            let start = |_| {
                let p: Vec<T> = (0..n).map(|i| value(i, 0.3)).collect();
                let m: Vec<T> = (0..n).map(|i| value(i, 1.1)).collect();
                let v: Vec<T> = (0..n).map(|i| T::from_f64(value(i, 0.9).to_f64().abs())).collect();
                (p, m, v)
            };
            let run = |isa| {
                let (mut p, mut m, mut v) = start(());
                adam_apply_at(isa, &mut p, &grads, &mut m, &mut v, 0.8, (1e-3, 0.3), (0.9, 0.999, 1e-5));
                [p, m, v].map(|xs| xs.iter().map(|x| x.to_f64().to_bits()).collect::<Vec<_>>())
            };
            let portable = run(Isa::Portable);
            for isa in simd::available() {
                assert_eq!(run(isa), portable, "{} at {isa:?}", T::NAME);
            }
        }
        check::<f32>();
        check::<f64>();
    }
}
