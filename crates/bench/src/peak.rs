//! The cores' f32 fused multiply-add peak, measured: the limit `bppo bench train` holds the
//! update's arithmetic against (its FLOP count over this rate is the time the update would take
//! if every operation ran at the peak).

use std::time::Instant;

use nn::simd::{self, Isa};

/// Independent accumulators: enough to cover the FMA latency on two ports.
const ACCUMULATORS: usize = 12;
/// Rounds per timed chunk.
const ROUNDS: usize = 20_000;

/// FLOP/s (two per fused multiply-add) of `threads` threads each running independent f32 FMAs at
/// the widest level [`simd::ceiling`] allows, for about `seconds`.
pub fn fma_peak(threads: usize, seconds: f64) -> f64 {
    let isa = simd::ceiling();
    std::thread::scope(|s| {
        let workers: Vec<_> = (0..threads.max(1))
            .map(|_| {
                s.spawn(move || {
                    let start = Instant::now();
                    let mut flops = 0.0;
                    while start.elapsed().as_secs_f64() < seconds {
                        flops += chunk(isa);
                    }
                    flops / start.elapsed().as_secs_f64()
                })
            })
            .collect();
        workers.into_iter().map(|w| w.join().expect("a peak thread panicked")).sum()
    })
}

/// The level the peak was measured at.
pub fn peak_isa() -> Isa {
    let isa = simd::ceiling();
    [Isa::Avx512, Isa::Avx2Fma].into_iter().find(|&l| isa.allows(l)).unwrap_or(Isa::Portable)
}

fn chunk(isa: Isa) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if isa.allows(Isa::Avx512) {
            // SAFETY: `allows` found AVX-512F on this CPU.
            return unsafe { x86::avx512() };
        }
        if isa.allows(Isa::Avx2Fma) {
            // SAFETY: `allows` found AVX2 and FMA on this CPU.
            return unsafe { x86::avx2_fma() };
        }
    }
    let _ = isa;
    let mut acc = [0f32; ACCUMULATORS];
    for _ in 0..ROUNDS {
        for x in acc.iter_mut() {
            *x = x.mul_add(0.999_999, 1e-7);
        }
    }
    std::hint::black_box(acc);
    (ROUNDS * ACCUMULATORS * 2) as f64
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{ACCUMULATORS, ROUNDS};
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx512f")]
    pub(super) fn avx512() -> f64 {
        let (a, b) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-7));
        let mut acc = [_mm512_setzero_ps(); ACCUMULATORS];
        for _ in 0..ROUNDS {
            for x in acc.iter_mut() {
                *x = _mm512_fmadd_ps(*x, a, b);
            }
        }
        std::hint::black_box(acc);
        (ROUNDS * ACCUMULATORS * 16 * 2) as f64
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn avx2_fma() -> f64 {
        let (a, b) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
        let mut acc = [_mm256_setzero_ps(); ACCUMULATORS];
        for _ in 0..ROUNDS {
            for x in acc.iter_mut() {
                *x = _mm256_fmadd_ps(*x, a, b);
            }
        }
        std::hint::black_box(acc);
        (ROUNDS * ACCUMULATORS * 8 * 2) as f64
    }
}
