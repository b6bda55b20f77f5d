//! The canonical evaluator and the paper's audits. "The canonical evaluators, not training-time
//! rolling diagnostics, are the source of record": everything here works on a frozen checkpoint
//! (weights and observation normaliser restored, nothing updated) under the paired seed convention
//! of [`protocol`]. Result schemas: `docs/eval-schema.md`.
//!
//! - [`canonical`]: `bppo eval` — stochastic and deterministic episodes, returns, the four cells on
//!   the stochastic states, realized occupancy, clip incidence, temporal metrics.
//! - [`margins`]: `bppo audit margins` — the four-margin sweep on the canonical state set, with the
//!   5% regression check against `bppo eval`.
//! - [`common_states`]: `bppo audit common-states` — donor x policy P10/P11 matrices.
//! - [`gradients`]: `bppo audit gradients` — frozen-buffer actor-loss gradient decomposition.

pub mod canonical;
pub mod collect;
pub mod common_states;
pub mod error;
pub mod gradients;
pub mod margins;
pub mod protocol;
pub mod results;
pub mod run;
pub mod stats;

pub use error::{EvalError, Result};
pub use run::FrozenRun;
