//! f32 -> bf16 conversion with round-to-nearest-even, for ops that emit bf16 activations.
//!
//! On [`Isa::Avx512Bf16`] this is `vcvtneps2bf16` (which also treats denormal inputs as zero);
//! elsewhere `half::bf16::from_f32` (round to nearest even, NaN stays NaN). For normal and zero
//! inputs both give the same bits.

use half::bf16;

use super::{OpsError, check_isa, check_len};
use crate::Isa;

#[cfg(target_arch = "x86_64")]
use super::vmath::tail_mask16;
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// Converts `src` into `dst` (same length), rounding to nearest even.
pub fn f32_to_bf16(isa: Isa, src: &[f32], dst: &mut [bf16]) -> Result<(), OpsError> {
    const OP: &str = "f32_to_bf16";
    check_isa(OP, isa)?;
    check_len(OP, "dst", src.len(), dst.len())?;
    convert(isa, src, dst);
    Ok(())
}

/// [`f32_to_bf16`] without the checks (`isa` supported, equal lengths).
pub(super) fn convert(isa: Isa, src: &[f32], dst: &mut [bf16]) {
    debug_assert_eq!(src.len(), dst.len());
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the caller checked that this CPU supports AVX-512 BF16.
        Isa::Avx512Bf16 => unsafe { convert_avx512bf16(src, dst) },
        _ => {
            for (d, &s) in dst.iter_mut().zip(src) {
                *d = bf16::from_f32(s);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16,avx512vl")]
fn convert_avx512bf16(src: &[f32], dst: &mut [bf16]) {
    let n = src.len().min(dst.len());
    let (s, d) = (src.as_ptr(), dst.as_mut_ptr().cast::<u16>());
    let mut i = 0;
    while i < n {
        let mask = tail_mask16((n - i).min(16));
        // SAFETY: lanes at or beyond `n` are masked off on both the load and the store; `bf16`
        // is a `repr(transparent)` u16, so the 16-bit lanes are the bf16 values.
        unsafe {
            let v = _mm512_maskz_loadu_ps(mask, s.add(i));
            let h: __m256i = std::mem::transmute(_mm512_cvtneps_pbh(v));
            _mm256_mask_storeu_epi16(d.add(i).cast(), mask, h);
        }
        i += 16;
    }
}
