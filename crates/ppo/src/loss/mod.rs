//! The PPO minibatch objective and its exact gradient with respect to the network outputs.
//!
//! ```text
//! L = L_clip + vf_coef * L_V - c_ent * mean_s H_s + L_pen
//! L_clip = mean_s max(-A_s r_s, -A_s clip(r_s, 1 - eps, 1 + eps)),  r_s = exp(log p(x_s) - log p_old(x_s))
//! ```
//!
//! * The ratio uses the latent Gaussian density at the stored latent sample (`eq:ratio`); for Beta the
//!   Beta density at the stored `x`.
//! * `A_s` is normalised per minibatch, `(A - mean) / (std + 1e-8)` with the unbiased std, as both
//!   CleanRL and SB3 do.
//! * `L_V = scale * mean_s (V_s - R_s)^2` (`scale` 0.5 in CleanRL, 1 in SB3's `F.mse_loss`) or, with value
//!   clipping (CleanRL), `scale * mean_s max((V - R)^2, (V_old + clip(V - V_old, -c, c) - R)^2)`.
//! * `H_s`: latent entropy H(u) (`eq:latentgrad`), executed entropy H(a) by the K-sample antithetic
//!   estimator (`eq:ha`, appendix estimator), or nothing. For a Beta head both mean the Beta entropy
//!   (on the box they differ by a constant).
//! * `L_pen`: the direct mean penalties `(lambda/2) mean_s sum_i tanh^2 mu_i` or `... mu_i^2`.
//!
//! [`minibatch_loss`] returns `dL/d(actor output)` per state, `dL/d log sigma` and `dL/dV`, and can
//! also return them split into the surrogate, entropy and penalty parts ([`GradientParts`]), which is
//! what the gradient audits of the paper read (Section "Gradient diagnostics").

use crate::error::Result;
use nn::threads::UpdateThreads;
use serde::{Deserialize, Serialize};

use crate::head::ActionHead;
use crate::objective::Objective;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossSettings {
    pub clip_coef: f64,
    pub clip_vloss: bool,
    pub vf_clip_coef: f64,
    pub vf_coef: f64,
    pub value_loss_scale: f64,
    pub norm_adv: bool,
    /// Entropy term and mean penalty, resolved for the head ([`Objective::resolve`]).
    pub objective: Objective,
    /// Use [`crate::fast_entropy::antithetic_executed_entropy_fast`] (the f32 training path).
    #[serde(default)]
    pub fast_math: bool,
}

/// What the rollout recorded for a minibatch's states (state `s` in row `s`), with the entropy
/// estimator's noise drawn for them: the part of a minibatch that no forward pass changes.
#[derive(Clone, Copy)]
pub struct RolloutRows<'a> {
    /// The latent samples (`d` per state).
    pub samples: &'a [f64],
    pub old_logp: &'a [f64],
    pub advantages: &'a [f64],
    pub returns: &'a [f64],
    pub old_values: &'a [f64],
    /// The entropy term's standard normals, `objective.entropy_noise_per_state(d)` per state.
    pub entropy_eps: &'a [f64],
}

/// One minibatch, everything in f64: the current networks' outputs on its states and the
/// rollout's records of them. Row `s` of `actor_out` has `head.actor_outputs()` values.
pub struct Minibatch<'a> {
    pub n: usize,
    pub actor_out: &'a [f64],
    pub log_std: &'a [f64],
    pub values: &'a [f64],
    pub rollout: RolloutRows<'a>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LossStats {
    pub pg_loss: f64,
    pub v_loss: f64,
    /// Mean over states of the entropy in the loss (latent H(u) when the condition has none).
    pub entropy: f64,
    pub entropy_loss: f64,
    pub penalty_loss: f64,
    pub total: f64,
    pub approx_kl: f64,
    pub old_approx_kl: f64,
    pub clip_frac: f64,
}

impl LossStats {
    /// Adds `other` field by field (sums over minibatches).
    pub fn add(&mut self, other: &LossStats) {
        self.pg_loss += other.pg_loss;
        self.v_loss += other.v_loss;
        self.entropy += other.entropy;
        self.entropy_loss += other.entropy_loss;
        self.penalty_loss += other.penalty_loss;
        self.total += other.total;
        self.approx_kl += other.approx_kl;
        self.old_approx_kl += other.old_approx_kl;
        self.clip_frac += other.clip_frac;
    }
}

#[derive(Clone, Debug, Default)]
pub struct LossGrads {
    pub d_actor_out: Vec<f64>,
    pub d_log_std: Vec<f64>,
    pub d_values: Vec<f64>,
}

/// The actor-side gradient of the minibatch loss split into its three terms (each including its
/// coefficient and the 1/n of the minibatch mean): `*_out` per state (`n x actor_outputs`, i.e. with
/// respect to mu for the Gaussian heads, and a per-state head's log sigma outputs; to the
/// pre-softplus concentrations for Beta), `*_log_std` with respect to each state's log sigma, summed
/// over states (`d`). The three parts add up to [`LossGrads`] exactly (up to rounding).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GradientParts {
    pub n: usize,
    pub surrogate_out: Vec<f64>,
    pub entropy_out: Vec<f64>,
    pub penalty_out: Vec<f64>,
    pub surrogate_log_std: Vec<f64>,
    pub entropy_log_std: Vec<f64>,
    pub penalty_log_std: Vec<f64>,
}

/// The terms of the loss that depend on one state alone: its log-density at the stored sample
/// and its entropy term, each with its gradients with respect to the actor outputs (`w`) and log
/// sigma (`d`). They are computed for every state before the loss sums them in state order, so
/// the states can be split over the update's two threads without changing a bit of any sum.
#[derive(Clone, Debug, Default)]
pub struct StateTerms {
    /// One row per state: `[log p, d log p / d out, d log p / d log sigma, H, dH / d out,
    /// dH / d log sigma]`.
    rows: Vec<f64>,
    w: usize,
    d: usize,
}

/// One state's [`StateTerms`] row, split into its parts.
struct StateRow<'a> {
    logp: f64,
    logp_out: &'a [f64],
    logp_log_std: &'a [f64],
    entropy: f64,
    entropy_out: &'a [f64],
    entropy_log_std: &'a [f64],
}

impl StateTerms {
    fn stride(&self) -> usize {
        2 * (1 + self.w + self.d)
    }

    /// Fills every state's row, the first half of the states on this thread and the second on
    /// the helper when `threads` has one.
    fn compute(
        &mut self,
        head: &ActionHead,
        s: &LossSettings,
        mb: &Minibatch<'_>,
        threads: &UpdateThreads,
    ) -> Result<()> {
        (self.w, self.d) = (head.actor_outputs(), head.action_dim());
        let stride = self.stride();
        self.rows.clear();
        self.rows.resize(mb.n * stride, 0.0);
        let half = if threads.is_parallel() { mb.n / 2 } else { mb.n };
        let (first, second) = self.rows.split_at_mut(half * stride);
        let (mut failed_a, mut failed_b) = (None, None);
        threads.join(
            || failed_a = fill_state_rows(head, s, mb, 0, first, stride).err(),
            || failed_b = fill_state_rows(head, s, mb, half, second, stride).err(),
        );
        // Each half stops at its first failure, so this is the error a loop over the states in
        // order meets first.
        match failed_a.or(failed_b) {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn row(&self, k: usize) -> StateRow<'_> {
        let (w, d) = (self.w, self.d);
        let r = &self.rows[k * self.stride()..(k + 1) * self.stride()];
        let (logp, r) = r.split_first().expect("row holds log p");
        let (logp_out, r) = r.split_at(w);
        let (logp_log_std, r) = r.split_at(d);
        let (entropy, r) = r.split_first().expect("row holds H");
        let (entropy_out, entropy_log_std) = r.split_at(w);
        StateRow { logp: *logp, logp_out, logp_log_std, entropy: *entropy, entropy_out, entropy_log_std }
    }
}

/// The rows of states `first..` (as many as `rows` holds).
fn fill_state_rows(
    head: &ActionHead,
    s: &LossSettings,
    mb: &Minibatch<'_>,
    first: usize,
    rows: &mut [f64],
    stride: usize,
) -> Result<()> {
    let (w, d) = (head.actor_outputs(), head.action_dim());
    let obj = &s.objective;
    let noise = obj.entropy_noise_per_state(d);
    for (j, row) in rows.chunks_exact_mut(stride).enumerate() {
        let k = first + j;
        let out = &mb.actor_out[k * w..(k + 1) * w];
        let x = &mb.rollout.samples[k * d..(k + 1) * d];
        let eps = &mb.rollout.entropy_eps[k * noise..(k + 1) * noise];
        let (logp, r) = row.split_first_mut().expect("row holds log p");
        let (logp_out, r) = r.split_at_mut(w);
        let (logp_log_std, r) = r.split_at_mut(d);
        let (entropy, r) = r.split_first_mut().expect("row holds H");
        let (entropy_out, entropy_log_std) = r.split_at_mut(w);
        *logp = head.log_prob_grad(out, mb.log_std, x, logp_out, logp_log_std)?;
        *entropy = head.entropy_grad(obj.entropy, out, mb.log_std, eps, s.fast_math, entropy_out, entropy_log_std)?;
    }
    Ok(())
}

/// Loss value, statistics and gradients of one minibatch (see the module docs), on this thread.
pub fn minibatch_loss(
    head: &ActionHead,
    s: &LossSettings,
    mb: &Minibatch<'_>,
    grads: &mut LossGrads,
    parts: Option<&mut GradientParts>,
) -> Result<LossStats> {
    minibatch_loss_with(head, s, mb, grads, parts, &UpdateThreads::default(), &mut StateTerms::default())
}

/// [`minibatch_loss`] with the per-state terms computed on `threads` into `terms` (reused from
/// minibatch to minibatch); the result is the same to the bit for any thread count.
pub fn minibatch_loss_with(
    head: &ActionHead,
    s: &LossSettings,
    mb: &Minibatch<'_>,
    grads: &mut LossGrads,
    mut parts: Option<&mut GradientParts>,
    threads: &UpdateThreads,
    terms: &mut StateTerms,
) -> Result<LossStats> {
    terms.compute(head, s, mb, threads)?;
    let n = mb.n;
    let d = head.action_dim();
    let w = head.actor_outputs();
    let inv_n = 1.0 / n as f64;
    grads.d_actor_out.clear();
    grads.d_actor_out.resize(n * w, 0.0);
    grads.d_log_std.clear();
    grads.d_log_std.resize(if head.has_state_log_std() { 0 } else { d }, 0.0);
    grads.d_values.clear();
    grads.d_values.resize(n, 0.0);
    if let Some(p) = parts.as_deref_mut() {
        p.n = n;
        for v in [&mut p.surrogate_out, &mut p.entropy_out, &mut p.penalty_out] {
            v.clear();
            v.resize(n * w, 0.0);
        }
        for v in [&mut p.surrogate_log_std, &mut p.entropy_log_std, &mut p.penalty_log_std] {
            v.clear();
            v.resize(d, 0.0);
        }
    }

    // Advantage normalisation (per minibatch, unbiased std).
    let (adv_mean, adv_scale) = if s.norm_adv {
        let m = mb.rollout.advantages.iter().sum::<f64>() * inv_n;
        let var = mb.rollout.advantages.iter().map(|a| (a - m).powi(2)).sum::<f64>() / (n as f64 - 1.0);
        (m, 1.0 / (var.sqrt() + 1e-8))
    } else {
        (0.0, 1.0)
    };

    let mut st = LossStats::default();
    let obj = &s.objective;
    for k in 0..n {
        let out = &mb.actor_out[k * w..(k + 1) * w];
        // Surrogate.
        let row_terms = terms.row(k);
        let (logp, d_out, d_ls) = (row_terms.logp, row_terms.logp_out, row_terms.logp_log_std);
        let logratio = logp - mb.rollout.old_logp[k];
        let ratio = logratio.exp();
        let a = (mb.rollout.advantages[k] - adv_mean) * adv_scale;
        let pg1 = -a * ratio;
        let pg2 = -a * ratio.clamp(1.0 - s.clip_coef, 1.0 + s.clip_coef);
        st.pg_loss += pg1.max(pg2) * inv_n;
        let g_logp = if pg1 >= pg2 { -a * ratio * inv_n } else { 0.0 };
        st.approx_kl += ((ratio - 1.0) - logratio) * inv_n;
        st.old_approx_kl += -logratio * inv_n;
        st.clip_frac += (((ratio - 1.0).abs() > s.clip_coef) as u8 as f64) * inv_n;
        let row = &mut grads.d_actor_out[k * w..(k + 1) * w];
        for j in 0..w {
            row[j] += g_logp * d_out[j];
        }
        head.add_log_std_grad(out, g_logp, d_ls, row, &mut grads.d_log_std);
        if let Some(p) = parts.as_deref_mut() {
            for j in 0..w {
                p.surrogate_out[k * w + j] = g_logp * d_out[j];
            }
            for i in 0..d {
                p.surrogate_log_std[i] += g_logp * d_ls[i];
            }
            head.add_log_std_grad(out, g_logp, d_ls, &mut p.surrogate_out[k * w..(k + 1) * w], &mut []);
        }

        // Entropy: H_s and dH_s/d(out), dH_s/d log sigma.
        let (h, d_out, d_ls) = (row_terms.entropy, row_terms.entropy_out, row_terms.entropy_log_std);
        st.entropy += h * inv_n;
        if obj.entropy_bonus && obj.ent_coef != 0.0 {
            let c = -obj.ent_coef * inv_n;
            for j in 0..w {
                row[j] += c * d_out[j];
            }
            if head.has_latent_gaussian() {
                head.add_log_std_grad(out, c, d_ls, row, &mut grads.d_log_std);
            }
            if let Some(p) = parts.as_deref_mut() {
                for j in 0..w {
                    p.entropy_out[k * w + j] = c * d_out[j];
                }
                if head.has_latent_gaussian() {
                    for i in 0..d {
                        p.entropy_log_std[i] += c * d_ls[i];
                    }
                    head.add_log_std_grad(out, c, d_ls, &mut p.entropy_out[k * w..(k + 1) * w], &mut []);
                }
            }
        }

        // Mean penalty (Gaussian heads; validated by the config).
        if let Some((pen, lambda)) = obj.penalty {
            let mu = &out[..d];
            st.penalty_loss += pen.value(lambda, mu) * inv_n;
            for i in 0..d {
                let g = pen.grad_component(lambda, mu[i]) * inv_n;
                row[i] += g;
                if let Some(p) = parts.as_deref_mut() {
                    p.penalty_out[k * w + i] = g;
                }
            }
        }

        // Value loss.
        let (v, r, v_old) = (mb.values[k], mb.rollout.returns[k], mb.rollout.old_values[k]);
        let e_u = v - r;
        let scale = s.value_loss_scale * inv_n;
        if s.clip_vloss {
            let dv = v - v_old;
            let v_clip = v_old + dv.clamp(-s.vf_clip_coef, s.vf_clip_coef);
            let e_c = v_clip - r;
            if e_u * e_u >= e_c * e_c {
                st.v_loss += scale * e_u * e_u;
                grads.d_values[k] = s.vf_coef * scale * 2.0 * e_u;
            } else {
                st.v_loss += scale * e_c * e_c;
                let pass = (dv.abs() <= s.vf_clip_coef) as u8 as f64;
                grads.d_values[k] = s.vf_coef * scale * 2.0 * e_c * pass;
            }
        } else {
            st.v_loss += scale * e_u * e_u;
            grads.d_values[k] = s.vf_coef * scale * 2.0 * e_u;
        }
    }
    st.entropy_loss = if obj.entropy_bonus { -obj.ent_coef * st.entropy } else { 0.0 };
    st.total = st.pg_loss + s.vf_coef * st.v_loss + st.entropy_loss + st.penalty_loss;
    Ok(st)
}

#[cfg(test)]
mod tests;
