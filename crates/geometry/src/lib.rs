//! Pure math for bounded-action policies (paper: "Where Entropy Is Measured Matters",
//! Section `sec:geometry` and the appendix "Four-sample antithetic estimator for H(a)").
//!
//! * [`maps`]: the action maps `Tanh01`, `Tanh11` (optionally affine to a box) and `Clip`, with the
//!   numerically stable log-Jacobians of the appendix.
//! * [`margin`]: the paper's two margin conventions as distinct types ([`margin::RangeMargin`], a
//!   fraction of the action range, and [`margin::AbsoluteMargin`], a distance from either bound of a
//!   box) that only convert into each other through an explicit call naming the box.
//! * [`entropy`]: latent entropy (`eq:latentgrad`), executed entropy (`eq:ha`) by quadrature
//!   (`eq:hamean`, `eq:havar`) and by the K-sample antithetic estimator.
//! * [`quadrature`]: Gauss-Hermite and adaptive Gauss-Kronrod expectations under a Gaussian.
//! * [`beta`]: the Beta policy distribution (entropy, moments, log-density and gradients).
//! * [`cells`]: the four counterfactual cells P11, P10, P01, P00 (`eq:p11`) and mean statistics.
//! * [`report`]: [`report::GeometryReport`], the one computation of cells, atoms and mean statistics
//!   for a map, a batch and a set of margins.
//! * [`names`]: [`named_enum!`], one name table per user-facing enum.
//! * [`penalty`]: the direct mean penalties L_tanh2, L_mu2 and the coefficient-matching rule.
//! * [`temporal`]: flip rate, near-boundary dwell time and mean absolute first difference.
//! * [`check`]: the appendix's numerical self-check behind `bppo entropy check`.
//! * [`special`]: normal CDF, softplus, digamma/trigamma.

pub mod beta;
pub mod cells;
pub mod check;
pub mod entropy;
pub mod maps;
pub mod margin;
pub mod names;
pub mod penalty;
pub mod quadrature;
pub mod report;
pub mod special;
pub mod temporal;

/// Errors for inputs that cannot describe a policy geometry (wrong shapes, non-finite values,
/// margins outside their domain). Messages name the offending value and what was expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    #[error("{what}: got {got}, expected {expected}")]
    BadValue { what: String, got: String, expected: String },
    #[error("{what}: length {got} does not match {expected}")]
    BadShape { what: String, got: usize, expected: String },
}

impl GeometryError {
    pub(crate) fn value(what: impl Into<String>, got: impl std::fmt::Display, expected: impl Into<String>) -> Self {
        GeometryError::BadValue { what: what.into(), got: got.to_string(), expected: expected.into() }
    }
}
