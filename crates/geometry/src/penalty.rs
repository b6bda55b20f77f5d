//! Direct mean-regularization controls (Section "Direct mean regularization controls"):
//!
//! L_tanh2 = (lambda_tanh2 / 2) E_s[sum_i tanh^2 mu_i(s)],  L_mu2 = (lambda_mu2 / 2) E_s[sum_i mu_i(s)^2],
//!
//! with the batch operation a mean over states and a sum over dimensions, and the coefficient
//! matching rule: the penalty's mean gradient at the 5% threshold mu = u* equals the H(a)
//! entropy-loss mean gradient in the zero-dispersion limit, 2 c_ent tanh u* (= 1.8e-3 at
//! c_ent = 1e-3). Since d/dmu (lambda/2) tanh^2 mu = lambda tanh mu sech^2 mu and
//! d/dmu (lambda/2) mu^2 = lambda mu, this gives lambda_tanh2 = 2 c_ent / sech^2 u* and
//! lambda_mu2 = 2 c_ent tanh u* / u*.

use crate::margin::RangeMargin;

crate::named_enum! {
    /// The two mean penalties.
    pub enum MeanPenalty: "mean penalty" {
        /// (lambda/2) sum_i tanh^2 mu_i.
        Tanh2 = "tanh2",
        /// (lambda/2) sum_i mu_i^2.
        L2 = "l2",
    }
}

impl MeanPenalty {
    /// Per-state penalty (lambda/2) sum_i f(mu_i); the batch loss is its mean over states.
    pub fn value(self, lambda: f64, mu: &[f64]) -> f64 {
        let s: f64 = match self {
            MeanPenalty::Tanh2 => mu.iter().map(|m| m.tanh().powi(2)).sum(),
            MeanPenalty::L2 => mu.iter().map(|m| m * m).sum(),
        };
        0.5 * lambda * s
    }

    /// d/dmu of (lambda/2) f(mu) for one component: lambda tanh mu sech^2 mu or lambda mu.
    #[inline]
    pub fn grad_component(self, lambda: f64, mu: f64) -> f64 {
        match self {
            MeanPenalty::Tanh2 => {
                let t = mu.tanh();
                lambda * t * (1.0 - t * t)
            }
            MeanPenalty::L2 => lambda * mu,
        }
    }

    /// Per-state value and gradient; `grad` (length d) is overwritten. Returns the value.
    pub fn value_and_grad_into(self, lambda: f64, mu: &[f64], grad: &mut [f64]) -> f64 {
        assert_eq!(grad.len(), mu.len(), "grad and mu lengths differ");
        for (g, &m) in grad.iter_mut().zip(mu) {
            *g = self.grad_component(lambda, m);
        }
        self.value(lambda, mu)
    }

    /// The matched coefficient for `c_ent` at `margin` (see [`matched_lambda_tanh2`]).
    pub fn matched_lambda(self, c_ent: f64, margin: RangeMargin) -> f64 {
        let u = margin.latent_threshold();
        let target = executed_entropy_mean_force_zero_dispersion(c_ent, margin);
        match self {
            // grad = lambda tanh u sech^2 u; tanh u = 1 - 2m exactly.
            MeanPenalty::Tanh2 => {
                let t = margin.normalized_threshold();
                target / (t * (1.0 - t * t))
            }
            MeanPenalty::L2 => target / u,
        }
    }
}

/// |d L_ent / d mu| of the H(a) entropy loss at mu = u*(m) with sigma -> 0: 2 c_ent tanh u*
/// (`eq:hamean` with E[tanh u] -> tanh mu). 1.8e-3 for c_ent = 1e-3 at the 5% margin.
pub fn executed_entropy_mean_force_zero_dispersion(c_ent: f64, margin: RangeMargin) -> f64 {
    2.0 * c_ent * margin.normalized_threshold()
}

/// lambda_tanh2 matched to c_ent at the paper's 5% margin: 2 c_ent / sech^2 u* = 2 c_ent / 0.19
/// (0.0105263158 for c_ent = 1e-3).
pub fn matched_lambda_tanh2(c_ent: f64) -> f64 {
    MeanPenalty::Tanh2.matched_lambda(c_ent, RangeMargin::paper_default())
}

/// lambda_mu2 matched to c_ent at the paper's 5% margin: 2 c_ent tanh u* / u*
/// (0.0012226438 for c_ent = 1e-3).
pub fn matched_lambda_l2(c_ent: f64) -> f64 {
    MeanPenalty::L2.matched_lambda(c_ent, RangeMargin::paper_default())
}
