//! Which instruction sets the kernels of this crate (and of `ppo`'s fast entropy estimator) use.
//!
//! Every kernel with a SIMD path asks [`ceiling`] and takes the best path at or below it that the
//! CPU runs. The ceiling is the CPU's own level unless the environment variable `BPPO_SIMD`
//! (`portable`, `avx2`, `avx2-fma`, `avx512`) lowers it; it is read once per process, so every
//! thread of a run takes the same paths. Each kernel also has a function that takes the level as
//! an argument (`*_at`), which the tests use to run every path the CPU has against the portable
//! one on the same inputs.
//!
//! What the paths give:
//! * The elementwise loops (activations, Adam, the fast entropy estimator) are compiled a second
//!   time for AVX2 *without* FMA: the same operations in the same order, so the same bits.
//! * The products (layer products, packed forward passes) are chains of multiply-adds. At
//!   `avx2-fma` and `avx512` each multiply-add is fused, and the AVX-512 kernels give the bits of
//!   the AVX2 + FMA loops (tested). The portable loops round the product and the sum separately;
//!   they agree with the fused paths to rounding (tested), not bit for bit.
//! * matrixmultiply, which does the products the AVX-512 kernel does not, selects its own kernel
//!   at run time (AVX-512, AVX2 + FMA, AVX, or portable); `BPPO_SIMD` does not reach it. Its AVX2 +
//!   FMA kernel stores `+0.0` where the AVX-512 one keeps `-0.0`.
//!
//! So the determinism claim is: the same binary on the same CPU (and the same `BPPO_SIMD`) gives
//! the same bits for any thread count. Across CPUs with different instruction sets, or on
//! aarch64, results agree to rounding only.

use std::sync::OnceLock;

/// An instruction-set level, in increasing order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Isa {
    /// Plain Rust, whatever the compiler makes of it for the baseline target.
    Portable,
    /// AVX2 without FMA (the elementwise loops).
    Avx2,
    /// AVX2 with fused multiply-add (the portable packed loops compiled for FMA).
    Avx2Fma,
    /// AVX-512F (with AVX2 and FMA): the hand-written product kernels.
    Avx512,
}

impl Isa {
    /// Every level, lowest first.
    pub const ALL: [Isa; 4] = [Isa::Portable, Isa::Avx2, Isa::Avx2Fma, Isa::Avx512];

    /// The name `BPPO_SIMD` takes.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Portable => "portable",
            Isa::Avx2 => "avx2",
            Isa::Avx2Fma => "avx2-fma",
            Isa::Avx512 => "avx512",
        }
    }

    /// Parses a `BPPO_SIMD` value.
    pub fn parse(value: &str) -> Result<Isa, crate::NnError> {
        Isa::ALL
            .into_iter()
            .find(|isa| isa.name() == value.trim())
            .ok_or_else(|| crate::NnError::Simd(value.to_string()))
    }

    /// Whether this CPU runs the level's instructions.
    pub fn supported(self) -> bool {
        match self {
            Isa::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2Fma => std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => {
                std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// Whether a kernel that needs `level` may run when the caller allows `self`: allowed, and the
    /// CPU has it. Every `unsafe` call of a `#[target_feature]` kernel is guarded by this.
    pub fn allows(self, level: Isa) -> bool {
        level <= self && level.supported()
    }
}

/// The best level this CPU runs.
pub fn detected() -> Isa {
    Isa::ALL.into_iter().rev().find(|isa| isa.supported()).unwrap_or(Isa::Portable)
}

/// The level set by `BPPO_SIMD`: `Ok(None)` when it is unset or empty.
pub fn requested() -> Result<Option<Isa>, crate::NnError> {
    match std::env::var("BPPO_SIMD") {
        Ok(v) if !v.trim().is_empty() => Isa::parse(&v).map(Some),
        _ => Ok(None),
    }
}

/// The level every kernel runs at: the CPU's, lowered by `BPPO_SIMD` (read once).
///
/// # Panics
/// When `BPPO_SIMD` holds a value that is not a level name (the CLI checks [`requested`] first and
/// exits with the error instead).
pub fn ceiling() -> Isa {
    static CEILING: OnceLock<Isa> = OnceLock::new();
    *CEILING.get_or_init(|| match requested() {
        Ok(Some(isa)) => isa.min(detected()),
        Ok(None) => detected(),
        Err(e) => panic!("{e}"),
    })
}

/// The levels this CPU runs, lowest first (for the tests that compare paths).
pub fn available() -> impl Iterator<Item = Isa> {
    Isa::ALL.into_iter().filter(|isa| isa.supported())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_bad_values_are_refused() {
        for isa in Isa::ALL {
            assert_eq!(Isa::parse(isa.name()).unwrap(), isa);
        }
        let err = Isa::parse("sse9").unwrap_err().to_string();
        assert!(err.contains("\"sse9\"") && err.contains("portable"), "{err}");
    }

    #[test]
    fn a_level_allows_only_what_is_below_it_and_on_the_cpu() {
        assert!(Isa::Portable.allows(Isa::Portable));
        assert!(!Isa::Portable.allows(Isa::Avx2));
        for isa in available() {
            assert!(detected() >= isa);
            assert!(Isa::Avx512.allows(isa));
        }
        assert!(ceiling() <= detected());
    }
}
