//! The Beta policy distribution on [0, 1] (optionally scaled to a box), as used by the bounded
//! Beta control of Table `tab:isolation` (Chou et al. 2017).
//!
//! Besides entropy and moments this provides what a Beta policy head needs: the log-density and its
//! gradients in (alpha, beta), and the entropy gradients, all in closed form via digamma and
//! trigamma. The "effective log-dispersion" of the paper is log of the Beta standard deviation,
//! state-averaged; it is not numerically identical to a Gaussian log sigma.

use crate::GeometryError;
use crate::maps::ActionBox;
use crate::special::{digamma, ln_beta, trigamma};

/// Beta(alpha, beta) on [0, 1], alpha, beta > 0.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct BetaDist {
    pub alpha: f64,
    pub beta: f64,
}

impl BetaDist {
    /// Both concentrations must be finite and positive (no silent fallback, unlike the audited
    /// original code).
    pub fn new(alpha: f64, beta: f64) -> Result<Self, GeometryError> {
        for (name, v) in [("alpha", alpha), ("beta", beta)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(GeometryError::value(format!("Beta {name}"), v, "a finite concentration > 0"));
            }
        }
        Ok(BetaDist { alpha, beta })
    }

    /// alpha / (alpha + beta).
    pub fn mean(&self) -> f64 {
        self.alpha / (self.alpha + self.beta)
    }

    /// alpha beta / ((alpha + beta)^2 (alpha + beta + 1)).
    pub fn variance(&self) -> f64 {
        let s = self.alpha + self.beta;
        self.alpha * self.beta / (s * s * (s + 1.0))
    }

    pub fn std(&self) -> f64 {
        self.variance().sqrt()
    }

    /// Effective log-dispersion: log of the standard deviation on [0, 1],
    /// (log alpha + log beta - 2 log(alpha + beta) - log(alpha + beta + 1)) / 2.
    pub fn log_std(&self) -> f64 {
        let s = self.alpha + self.beta;
        0.5 * (self.alpha.ln() + self.beta.ln() - 2.0 * s.ln() - (s + 1.0).ln())
    }

    /// (d log std / d alpha, d log std / d beta).
    pub fn log_std_grad(&self) -> (f64, f64) {
        let s = self.alpha + self.beta;
        let common = -2.0 / s - 1.0 / (s + 1.0);
        (0.5 * (1.0 / self.alpha + common), 0.5 * (1.0 / self.beta + common))
    }

    /// Differential entropy on [0, 1]:
    /// ln B(a, b) - (a - 1) psi(a) - (b - 1) psi(b) + (a + b - 2) psi(a + b).
    pub fn entropy(&self) -> f64 {
        let (a, b) = (self.alpha, self.beta);
        ln_beta(a, b) - (a - 1.0) * digamma(a) - (b - 1.0) * digamma(b) + (a + b - 2.0) * digamma(a + b)
    }

    /// (dH/dalpha, dH/dbeta) = (-(a - 1) psi1(a) + (a + b - 2) psi1(a + b),
    ///                         -(b - 1) psi1(b) + (a + b - 2) psi1(a + b)).
    pub fn entropy_grad(&self) -> (f64, f64) {
        let (a, b) = (self.alpha, self.beta);
        let t = (a + b - 2.0) * trigamma(a + b);
        (-(a - 1.0) * trigamma(a) + t, -(b - 1.0) * trigamma(b) + t)
    }

    /// log p(x) = (a - 1) log x + (b - 1) log(1 - x) - ln B(a, b) for x in (0, 1). At x = 0 or 1
    /// this is +-inf or the limit, as IEEE arithmetic gives; callers keep x strictly inside.
    pub fn log_density(&self, x: f64) -> f64 {
        (self.alpha - 1.0) * x.ln() + (self.beta - 1.0) * (-x).ln_1p() - ln_beta(self.alpha, self.beta)
    }

    /// (d log p(x)/dalpha, d log p(x)/dbeta) = (log x - psi(a) + psi(a + b), log(1 - x) - psi(b) + psi(a + b)).
    pub fn log_density_grad(&self, x: f64) -> (f64, f64) {
        let ps = digamma(self.alpha + self.beta);
        (x.ln() - digamma(self.alpha) + ps, (-x).ln_1p() - digamma(self.beta) + ps)
    }

    /// The same distribution scaled onto `bx` (a = lo + (hi - lo) x).
    pub fn on_box(self, bx: ActionBox) -> ScaledBeta {
        ScaledBeta { unit: self, target: bx }
    }
}

/// A Beta distribution scaled onto an action box [lo, hi]. Entropy and log-density shift by
/// log(hi - lo); their (alpha, beta) gradients are those of the unit Beta.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ScaledBeta {
    pub unit: BetaDist,
    pub target: ActionBox,
}

impl ScaledBeta {
    pub fn mean(&self) -> f64 {
        self.target.lo + self.target.width() * self.unit.mean()
    }
    pub fn std(&self) -> f64 {
        self.target.width() * self.unit.std()
    }
    pub fn log_std(&self) -> f64 {
        self.target.width().ln() + self.unit.log_std()
    }
    pub fn entropy(&self) -> f64 {
        self.unit.entropy() + self.target.width().ln()
    }
    /// The unit-interval coordinate (a - lo) / (hi - lo) of an action.
    pub fn to_unit(&self, a: f64) -> f64 {
        (a - self.target.lo) / self.target.width()
    }
    pub fn log_density(&self, a: f64) -> f64 {
        self.unit.log_density(self.to_unit(a)) - self.target.width().ln()
    }
    pub fn log_density_grad(&self, a: f64) -> (f64, f64) {
        self.unit.log_density_grad(self.to_unit(a))
    }
}

/// The paper's effective log-dispersion of a Beta policy: the state- and dimension-averaged log
/// of the Beta standard deviation implied by the concentrations (equal-length slices), on the
/// unit interval. Errors on an empty batch or an invalid concentration.
pub fn effective_log_dispersion(alpha: &[f64], beta: &[f64]) -> Result<f64, GeometryError> {
    if alpha.len() != beta.len() || alpha.is_empty() {
        return Err(GeometryError::BadShape {
            what: "Beta concentrations".into(),
            got: alpha.len(),
            expected: format!("a non-empty slice of the same length as beta ({})", beta.len()),
        });
    }
    let mut acc = 0.0;
    for (&a, &b) in alpha.iter().zip(beta) {
        acc += BetaDist::new(a, b)?.log_std();
    }
    Ok(acc / alpha.len() as f64)
}
