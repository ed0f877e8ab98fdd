//! Vector math shared by the ops kernels: `exp` for AVX2 and AVX-512, horizontal reductions,
//! and the portable `2^n` that the auto-vectorised `exp`s of the conv epilogue and the VAE use.
//!
//! `exp` uses the classic range reduction `x = n ln2 + r`, `|r| <= ln2 / 2`, with `ln2` split in
//! a high and a low part, and a degree-6 polynomial for `e^r` (coefficients of the Cephes `expf`
//! minimax fit); the result is within about 2 ulp of the true value for inputs that neither
//! overflow nor underflow. NaN inputs give NaN.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// `log2(e)`.
const LOG2E: f32 = std::f32::consts::LOG2_E;
/// High part of `ln 2` (exact in few bits so `n * LN2_HI` is exact).
const LN2_HI: f32 = 355.0 / 512.0;
/// Low part: `ln 2 - LN2_HI`.
const LN2_LO: f32 = -2.121_944_400_546_905_8e-4_f64 as f32;
/// Polynomial coefficients for `(e^r - 1 - r) / r^2`, highest degree first.
const EXP_POLY: [f32; 6] = [
    1.987_569_150_0e-4_f64 as f32,
    1.398_199_950_7e-3_f64 as f32,
    8.333_451_907_3e-3_f64 as f32,
    4.166_579_589_4e-2_f64 as f32,
    1.666_666_545_9e-1_f64 as f32,
    5.000_000_120_1e-1_f64 as f32,
];
/// Largest input whose `2^n` scaling stays finite without `scalef` (AVX2 path).
const EXP_HI: f32 = 88.0;
/// Smallest input whose `2^n` stays a normal number (AVX2 path); below it the result is 0.
const EXP_LO: f32 = -87.0;

/// `2^n` for an integral `n` in `[-126, 127]`, built from its exponent bits without a
/// float-to-int conversion: adding `1.5 * 2^23` puts `n` in the low mantissa bits (exact for
/// `|n| < 2^22`), so the result equals `f32::from_bits(((n as i32 + 127) as u32) << 23)`. Rust's
/// saturating `as i32` keeps LLVM from vectorising the epilogue loops (it checks every lane for
/// NaN); this form is plain integer arithmetic on the bits. A NaN `n` gives some finite or
/// infinite power of two, and the caller's NaN polynomial keeps the product NaN.
#[inline(always)]
pub fn pow2_of_integer(n: f32) -> f32 {
    const SHIFTER: f32 = 12_582_912.0; // 1.5 * 2^23
    let biased = (n + SHIFTER).to_bits().wrapping_sub(SHIFTER.to_bits());
    f32::from_bits(biased.wrapping_add(127) << 23)
}

/// `e^x` on 16 lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub(crate) fn exp_avx512(x: __m512) -> __m512 {
    // `min/max(bound, x)` return `x` when it is NaN, so NaN propagates.
    let x = _mm512_min_ps(_mm512_set1_ps(100.0), x);
    let x = _mm512_max_ps(_mm512_set1_ps(-110.0), x);
    let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
        _mm512_mul_ps(x, _mm512_set1_ps(LOG2E)),
    );
    let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(LN2_HI), x);
    let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(LN2_LO), r);
    let mut p = _mm512_set1_ps(EXP_POLY[0]);
    for &c in &EXP_POLY[1..] {
        p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(c));
    }
    let r2 = _mm512_mul_ps(r, r);
    let y = _mm512_fmadd_ps(p, r2, _mm512_add_ps(r, _mm512_set1_ps(1.0)));
    // scalef multiplies by 2^n with correct overflow to inf and underflow to 0.
    _mm512_scalef_ps(y, n)
}

/// `e^x` on 8 lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(crate) fn exp_avx2(x_in: __m256) -> __m256 {
    // Lanes below EXP_LO flush to 0; the unordered compare keeps NaN lanes (NaN propagates).
    let keep = _mm256_cmp_ps::<_CMP_NLT_UQ>(x_in, _mm256_set1_ps(EXP_LO));
    let x = _mm256_min_ps(_mm256_set1_ps(EXP_HI), x_in);
    let x = _mm256_max_ps(_mm256_set1_ps(EXP_LO), x);
    let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_ps(
        x,
        _mm256_set1_ps(LOG2E),
    ));
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_HI), x);
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_LO), r);
    let mut p = _mm256_set1_ps(EXP_POLY[0]);
    for &c in &EXP_POLY[1..] {
        p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(c));
    }
    let r2 = _mm256_mul_ps(r, r);
    let y = _mm256_fmadd_ps(p, r2, _mm256_add_ps(r, _mm256_set1_ps(1.0)));
    // n is in [-126, 127] after the clamp: build 2^n from its exponent bits.
    let bits = _mm256_slli_epi32::<23>(_mm256_add_epi32(
        _mm256_cvtps_epi32(n),
        _mm256_set1_epi32(127),
    ));
    _mm256_and_ps(_mm256_mul_ps(y, _mm256_castsi256_ps(bits)), keep)
}

/// Sum of the 8 lanes, in a fixed order.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(crate) fn hsum_avx2(v: __m256) -> f32 {
    let quad = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
    let pair = _mm_add_ps(quad, _mm_movehl_ps(quad, quad));
    let one = _mm_add_ss(pair, _mm_shuffle_ps::<0b01>(pair, pair));
    _mm_cvtss_f32(one)
}

/// Maximum of the 8 lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(crate) fn hmax_avx2(v: __m256) -> f32 {
    let quad = _mm_max_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
    let pair = _mm_max_ps(quad, _mm_movehl_ps(quad, quad));
    let one = _mm_max_ss(pair, _mm_shuffle_ps::<0b01>(pair, pair));
    _mm_cvtss_f32(one)
}

/// Mask with the lowest `n` of 16 lanes set (`n <= 16`).
pub(crate) fn tail_mask16(n: usize) -> u16 {
    debug_assert!(n <= 16);
    ((1u32 << n) - 1) as u16
}

#[cfg(test)]
mod tests {
    use super::pow2_of_integer;

    #[test]
    fn pow2_of_integer_matches_the_exponent_bits() {
        for n in -126..=127 {
            let want = f32::from_bits(((n + 127) as u32) << 23);
            assert_eq!(pow2_of_integer(n as f32).to_bits(), want.to_bits(), "n={n}");
        }
    }
}
