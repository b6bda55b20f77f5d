//! The errors of the networks crate.

/// A value the networks cannot take.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NnError {
    #[error("unknown activation {0:?}; expected \"tanh\" or \"relu\"")]
    Activation(String),
    #[error("BPPO_SIMD = {0:?}: expected \"portable\", \"avx2\", \"avx2-fma\" or \"avx512\"")]
    Simd(String),
}
