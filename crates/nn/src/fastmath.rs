//! Fast transcendentals for the f32 training hot path (libm tanh/exp/log1p measured as half of the
//! Dog-size update). The f64 path and every gradient test use the exact libm forms.
//!
//! * [`tanh_f32`]: odd rational minimax approximation `x P(x^2) / Q(x^2)` (degrees 13/6) on
//!   `|x| <= 7.905`, saturating beyond; max abs error about 1e-7 (tested against f64 `tanh`).
//! * [`exp_fast`], [`ln_fast`]: `exp` and `ln` within 2 ulp of libm, in forms that vectorise.

const TANH_CLAMP: f32 = 7.905_311;
const A1: f32 = 4.893_524_6e-3;
const A3: f32 = 6.372_619_3e-4;
const A5: f32 = 1.485_722_4e-5;
const A7: f32 = 5.122_297e-8;
const A9: f32 = -8.604_672e-11;
const A11: f32 = 2.000_188e-13;
const A13: f32 = -2.760_768_5e-16;
const B0: f32 = 4.893_525e-3;
const B2: f32 = 2.268_434_7e-3;
const B4: f32 = 1.185_347_1e-4;
const B6: f32 = 1.198_258_4e-6;

#[inline(always)]
pub fn tanh_f32(x: f32) -> f32 {
    let x = x.clamp(-TANH_CLAMP, TANH_CLAMP);
    let x2 = x * x;
    let p = x * (A1 + x2 * (A3 + x2 * (A5 + x2 * (A7 + x2 * (A9 + x2 * (A11 + x2 * A13))))));
    let q = B0 + x2 * (B2 + x2 * (B4 + x2 * B6));
    p / q
}

/// `exp(x)` within 2 ulp of libm's (tested on `[-708, 708]`), in a form the compiler vectorises:
/// `x = k ln 2 + r` with `|r| <= ln 2 / 2` (Cody-Waite, fdlibm's split of `ln 2`), `exp(r)` by its
/// Taylor series to `r^13` (truncation below 1e-17), `2^k` written into the exponent bits. `x` is
/// clamped to `[-708, 708]` first (where `exp` is about `3e-308` and `3e307`).
#[inline(always)]
pub fn exp_fast(x: f64) -> f64 {
    // Adding 1.5 * 2^52 rounds to an integer that then sits in the low bits of the mantissa.
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FEE0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3DEA_39EF_3579_3C76);
    const C: [f64; 14] = [
        1.0,
        1.0,
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5_040.0,
        1.0 / 40_320.0,
        1.0 / 362_880.0,
        1.0 / 3_628_800.0,
        1.0 / 39_916_800.0,
        1.0 / 479_001_600.0,
        1.0 / 6_227_020_800.0,
    ];
    let x = x.clamp(-708.0, 708.0);
    let shifted = x * std::f64::consts::LOG2_E + SHIFT;
    let k = shifted - SHIFT;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let mut p = C[13];
    for c in C[..13].iter().rev() {
        p = p * r + c;
    }
    let k_int = shifted.to_bits().wrapping_sub(SHIFT.to_bits()) as i64;
    p * f64::from_bits(((k_int + 1023) as u64) << 52)
}

/// `ln(x)` for positive normal `x`, within 2 ulp of libm's (tested), in a form the compiler
/// vectorises: `x = 2^e f` with `f` in `[sqrt(1/2), sqrt(2))` from the bits, then
/// `ln f = 2 atanh(s)`, `s = (f - 1)/(f + 1)`, `|s| < 0.172`, by its series to `s^23`
/// (truncation below 1e-18), plus `e ln 2` in two parts.
#[inline(always)]
pub fn ln_fast(x: f64) -> f64 {
    const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FEE0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3DEA_39EF_3579_3C76);
    const MANTISSA: u64 = (1 << 52) - 1;
    let bits = x.to_bits();
    let mut e = ((bits >> 52) as i64) - 1023;
    let mut f = f64::from_bits((bits & MANTISSA) | (1023 << 52));
    if f >= std::f64::consts::SQRT_2 {
        f *= 0.5;
        e += 1;
    }
    let s = (f - 1.0) / (f + 1.0);
    let s2 = s * s;
    let mut p = 1.0 / 23.0;
    for n in (0..11).rev() {
        p = p * s2 + 1.0 / (2 * n + 1) as f64;
    }
    let e = e as f64;
    (e * LN2_HI + 2.0 * s * p) + e * LN2_LO
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_tanh_is_accurate() {
        let mut worst = 0.0f64;
        let mut x = -12.0f64;
        while x < 12.0 {
            let e = (tanh_f32(x as f32) as f64 - x.tanh()).abs();
            worst = worst.max(e);
            x += 1e-3;
        }
        assert!(worst < 3e-7, "max error {worst}");
        assert_eq!(tanh_f32(0.0), 0.0);
        assert!(tanh_f32(100.0) <= 1.0 && tanh_f32(-100.0) >= -1.0);
    }

    #[test]
    fn exp_fast_is_within_two_ulp_of_libm() {
        let mut worst = 0.0f64;
        let mut x = 708.0f64;
        while x > -708.0 {
            let (ours, libm) = (exp_fast(x), x.exp());
            worst = worst.max(((ours - libm) / libm).abs());
            x -= 0.000_731;
        }
        assert!(worst <= 2.0 * f64::EPSILON, "max relative error {worst:e}");
        assert_eq!(exp_fast(0.0), 1.0);
        assert_eq!(exp_fast(-0.0), 1.0);
        assert_eq!(exp_fast(-1e-300), 1.0);
        assert!(exp_fast(-1e6) > 0.0 && exp_fast(-1e6) < 1e-307);
        assert!(exp_fast(1e6).is_finite() && exp_fast(1e6) > 1e307);
    }

    #[test]
    fn ln_fast_is_within_two_ulp_of_libm() {
        let mut worst = 0.0f64;
        let mut x = 1e-300f64;
        while x < 1e300 {
            let (ours, libm) = (ln_fast(x), x.ln());
            // Relative to the result, or to 1 where the result is smaller (x near 1).
            worst = worst.max((ours - libm).abs() / libm.abs().max(1.0));
            x *= 1.000_371;
        }
        assert!(worst <= 2.0 * f64::EPSILON, "max error {worst:e}");
        assert_eq!(ln_fast(1.0), 0.0);
        assert_eq!(ln_fast(2.0), std::f64::consts::LN_2);
        // The estimator's range: products of 1 + exp(-2|u|), from 1 to 2^K.
        let mut y = 1.0f64;
        while y < 16.0 {
            assert!((ln_fast(y) - y.ln()).abs() <= 2.0 * f64::EPSILON * y.ln().max(1.0), "ln {y}");
            y += 0.000_37;
        }
    }
}
