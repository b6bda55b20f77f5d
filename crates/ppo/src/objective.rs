//! What the actor loss optimises besides the clipped surrogate, resolved once per run for its head.
//!
//! A [`Condition`] names an experiment (`latent`, `none`, `executed`, `tanh2-penalty`,
//! `l2-penalty`); [`Objective::resolve`] turns it, with the head's rules, into
//!
//! * the per-state [`EntropyTerm`] that is measured (and reported in the metrics),
//! * whether `-c_ent * mean_s H_s` enters the loss (`entropy_bonus`), and
//! * the direct mean penalty with its coefficient (matched to `c_ent` unless given, `eq:lambda`).
//!
//! The rules of a head alone live in [`HeadKind`]; how a condition reads for a head is
//! [`EntropyTerm::for_head`] here: a Beta head measures its own entropy whichever entropy
//! condition is named (on the box the latent and executed entropies of a Beta policy differ by a
//! constant), a clip head has no executed entropy (clipping is not invertible), and the mean
//! penalties act on a Gaussian mean. The loss, the trainer and the gradient audit read the resolved
//! objective and never look at the head kind themselves.

use geometry::penalty::{MeanPenalty, matched_lambda_l2, matched_lambda_tanh2};
use serde::{Deserialize, Serialize};

use crate::head_kind::HeadKind;

pub use crate::error::ObjectiveError;

geometry::named_enum! {
    /// The experimental conditions of the paper by name.
    pub enum Condition: "condition" {
        /// H(u) with `ent_coef`.
        Latent = "latent",
        /// No entropy term.
        None = "none",
        /// H(a), K-sample antithetic estimator, with `ent_coef`.
        Executed = "executed",
        /// No entropy; `(lambda/2) E_s sum_i tanh^2 mu_i`.
        Tanh2Penalty = "tanh2-penalty",
        /// No entropy; `(lambda/2) E_s sum_i mu_i^2`.
        L2Penalty = "l2-penalty",
    }
}

geometry::named_enum! {
    /// Which entropy a condition puts into the actor loss.
    pub enum EntropyKind: "entropy kind" {
        None = "none",
        Latent = "latent",
        Executed = "executed",
    }
}

impl Condition {
    /// How every table, figure and summary names the condition: the paper's names.
    pub fn display_name(self) -> &'static str {
        match self {
            Condition::Latent => "H(u)",
            Condition::None => "No entropy",
            Condition::Executed => "H(a)",
            Condition::Tanh2Penalty => "Tanh² mean penalty",
            Condition::L2Penalty => "Pre-tanh L2",
        }
    }

    /// The entropy this condition asks for.
    pub fn entropy(self) -> EntropyKind {
        match self {
            Condition::Latent => EntropyKind::Latent,
            Condition::Executed => EntropyKind::Executed,
            Condition::None | Condition::Tanh2Penalty | Condition::L2Penalty => EntropyKind::None,
        }
    }

    /// The direct mean penalty of this condition.
    pub fn penalty(self) -> Option<MeanPenalty> {
        match self {
            Condition::Tanh2Penalty => Some(MeanPenalty::Tanh2),
            Condition::L2Penalty => Some(MeanPenalty::L2),
            _ => None,
        }
    }
}

/// The entropy of one state's policy, as a head measures it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum EntropyTerm {
    /// H(u) of the latent Gaussian: `sum_i log sigma_i + const` (`eq:latentgrad`), gradient 1 on
    /// every log sigma and exactly 0 on mu.
    Latent,
    /// H(a) by the K-sample antithetic estimator of the appendix (`eq:ha`), with pathwise gradients
    /// through the stable log-Jacobian.
    Executed { samples: usize },
    /// The Beta entropy on [0, 1].
    Beta,
}

impl EntropyTerm {
    /// The entropy this head measures when a condition asks for `kind`, and whether it enters the
    /// loss. A Beta head measures the Beta entropy for every kind (latent and executed coincide up
    /// to a constant on the box); the Gaussian heads measure H(u) when no entropy is asked for, so
    /// that the metrics always report it; a clip head has no executed entropy.
    pub fn for_head(head: HeadKind, kind: EntropyKind, samples: usize) -> Result<(EntropyTerm, bool), ObjectiveError> {
        Ok(match (head, kind) {
            (HeadKind::Beta, k) => (EntropyTerm::Beta, k != EntropyKind::None),
            (HeadKind::Clip, EntropyKind::Executed) => return Err(ObjectiveError::ExecutedEntropyOfClip),
            (_, EntropyKind::Executed) => (EntropyTerm::Executed { samples }, true),
            (_, EntropyKind::Latent) => (EntropyTerm::Latent, true),
            (_, EntropyKind::None) => (EntropyTerm::Latent, false),
        })
    }

    /// Standard normals the term needs per state of a `d`-dimensional policy (`K/2` antithetic
    /// halves per dimension for the executed estimator, none otherwise).
    pub fn noise_per_state(self, d: usize) -> usize {
        match self {
            EntropyTerm::Executed { samples } => samples / 2 * d,
            EntropyTerm::Latent | EntropyTerm::Beta => 0,
        }
    }
}

/// The non-surrogate part of the actor loss (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Objective {
    pub entropy: EntropyTerm,
    /// Whether `-ent_coef * mean_s H_s` is part of the loss.
    pub entropy_bonus: bool,
    pub ent_coef: f64,
    /// The mean penalty and its coefficient lambda.
    pub penalty: Option<(MeanPenalty, f64)>,
}

impl Objective {
    /// `penalty_coef`: lambda, or `None` for the coefficient matched to `ent_coef`.
    pub fn resolve(
        condition: Condition,
        head: HeadKind,
        ent_coef: f64,
        executed_samples: usize,
        penalty_coef: Option<f64>,
    ) -> Result<Objective, ObjectiveError> {
        if executed_samples < 2 || !executed_samples.is_multiple_of(2) {
            return Err(ObjectiveError::OddSamples(executed_samples));
        }
        Self::check(condition, head)?;
        let (entropy, entropy_bonus) = EntropyTerm::for_head(head, condition.entropy(), executed_samples)?;
        let penalty = condition.penalty().map(|p| {
            let matched = match p {
                MeanPenalty::Tanh2 => matched_lambda_tanh2(ent_coef),
                MeanPenalty::L2 => matched_lambda_l2(ent_coef),
            };
            (p, penalty_coef.unwrap_or(matched))
        });
        Ok(Objective { entropy, entropy_bonus, ent_coef, penalty })
    }

    /// Whether a condition exists for a head at all (whatever the coefficients): a clip head has no
    /// executed entropy, a Beta head no mean penalty.
    pub fn check(condition: Condition, head: HeadKind) -> Result<(), ObjectiveError> {
        EntropyTerm::for_head(head, condition.entropy(), 2)?;
        if condition.penalty().is_some() && !head.has_latent_gaussian() {
            return Err(ObjectiveError::PenaltyOnBeta(condition.name()));
        }
        Ok(())
    }

    /// Standard normals the entropy term needs per state.
    pub fn entropy_noise_per_state(&self, d: usize) -> usize {
        self.entropy.noise_per_state(d)
    }
}
