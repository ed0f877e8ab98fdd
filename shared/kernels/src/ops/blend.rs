//! SIMD blends of bilinear taps for [`super::triplane`]: `out[ch] (+)= sum_t w_t * cell_t[ch]`.

#[cfg(target_arch = "x86_64")]
use super::vmath::tail_mask16;
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// Most taps a blend takes (the triplane's 12).
pub(super) const MAX_TAPS: usize = 12;

/// The 12-tap triplane blend for `16 * V` channels, fully unrolled: even taps of each plane into
/// one set of accumulators, odd taps into another, then their sum (the same order as
/// [`blend_avx512`] uses for 64-channel blocks).
///
/// # Safety
/// The CPU supports AVX-512F; for every plane `p` and tap `(off, _)` of `corners[p]`,
/// `bases[p].add(off)` is valid for reading `16 * V` f32; `out` has `16 * V` elements.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn blend12_avx512<const V: usize>(
    bases: [*const f32; 3],
    corners: &[[(usize, f32); 4]; 3],
    out: &mut [f32],
) {
    let mut a = [_mm512_setzero_ps(); V];
    let mut b = [_mm512_setzero_ps(); V];
    for (taps, base) in corners.iter().zip(bases) {
        for (t, &(off, w)) in taps.iter().enumerate() {
            let w = _mm512_set1_ps(w);
            let acc = if t % 2 == 0 { &mut a } else { &mut b };
            for (k, v) in acc.iter_mut().enumerate() {
                // SAFETY: the caller guarantees `16 * V` readable f32 at `base + off`.
                let x = unsafe { _mm512_loadu_ps(base.add(off + 16 * k)) };
                *v = _mm512_fmadd_ps(w, x, *v);
            }
        }
    }
    for k in 0..V {
        // SAFETY: `out` has `16 * V` elements (caller contract).
        unsafe { _mm512_storeu_ps(out.as_mut_ptr().add(16 * k), _mm512_add_ps(a[k], b[k])) };
    }
}

/// Channels per register block of the AVX-512 blend (4 zmm, summed over two accumulator sets).
const BLOCK_512: usize = 64;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub(super) fn blend_avx512(taps: &[(&[f32], f32)], out: &mut [f32], accumulate: bool) {
    debug_assert!(taps.len() <= MAX_TAPS && taps.iter().all(|t| t.0.len() == out.len()));
    let mut weights = [_mm512_setzero_ps(); MAX_TAPS];
    for (w, &(_, tw)) in weights.iter_mut().zip(taps) {
        *w = _mm512_set1_ps(tw);
    }
    let n = out.len();
    let o = out.as_mut_ptr();
    let mut i = 0;
    // Blocks of 64 channels: even taps into `a`, odd taps into `b` (8 independent FMA chains
    // hide the FMA latency), then `a + b`.
    while i + BLOCK_512 <= n {
        let mut a = [_mm512_setzero_ps(); 4];
        let mut b = [_mm512_setzero_ps(); 4];
        if accumulate {
            for (k, v) in a.iter_mut().enumerate() {
                // SAFETY: `i + 64 <= n = out.len()`.
                *v = unsafe { _mm512_loadu_ps(o.add(i + 16 * k)) };
            }
        }
        for (pair, w) in taps.chunks(2).zip(weights.chunks(2)) {
            for (t, (&(cell, _), w)) in pair.iter().zip(w).enumerate() {
                let acc = if t == 0 { &mut a } else { &mut b };
                for (k, v) in acc.iter_mut().enumerate() {
                    // SAFETY: every cell has `n >= i + 64` elements.
                    let x = unsafe { _mm512_loadu_ps(cell.as_ptr().add(i + 16 * k)) };
                    *v = _mm512_fmadd_ps(*w, x, *v);
                }
            }
        }
        for k in 0..4 {
            // SAFETY: `i + 64 <= n = out.len()`.
            unsafe { _mm512_storeu_ps(o.add(i + 16 * k), _mm512_add_ps(a[k], b[k])) };
        }
        i += BLOCK_512;
    }
    // The remaining channels, 16 at a time.
    while i < n {
        let mask = tail_mask16((n - i).min(16));
        // SAFETY: every cell and `out` have `n` elements; lanes at or beyond `n` are masked off.
        unsafe {
            let mut acc = if accumulate {
                _mm512_maskz_loadu_ps(mask, o.add(i))
            } else {
                _mm512_setzero_ps()
            };
            for (w, &(cell, _)) in weights.iter().zip(taps) {
                acc = _mm512_fmadd_ps(*w, _mm512_maskz_loadu_ps(mask, cell.as_ptr().add(i)), acc);
            }
            _mm512_mask_storeu_ps(o.add(i), mask, acc);
        }
        i += 16;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(super) fn blend_avx2(taps: &[(&[f32], f32)], out: &mut [f32], accumulate: bool) {
    debug_assert!(taps.len() <= MAX_TAPS && taps.iter().all(|t| t.0.len() == out.len()));
    let mut weights = [_mm256_setzero_ps(); MAX_TAPS];
    for (w, &(_, tw)) in weights.iter_mut().zip(taps) {
        *w = _mm256_set1_ps(tw);
    }
    let n = out.len();
    let full = n - n % 8;
    for i in (0..full).step_by(8) {
        // SAFETY: every cell and `out` have `n >= i + 8` elements.
        unsafe {
            let mut acc = if accumulate {
                _mm256_loadu_ps(out.as_ptr().add(i))
            } else {
                _mm256_setzero_ps()
            };
            for (w, &(cell, _)) in weights.iter().zip(taps) {
                acc = _mm256_fmadd_ps(*w, _mm256_loadu_ps(cell.as_ptr().add(i)), acc);
            }
            _mm256_storeu_ps(out.as_mut_ptr().add(i), acc);
        }
    }
    for ch in full..n {
        let mut acc = if accumulate { out[ch] } else { 0.0 };
        for &(cell, w) in taps {
            acc = w.mul_add(cell[ch], acc);
        }
        out[ch] = acc;
    }
}
