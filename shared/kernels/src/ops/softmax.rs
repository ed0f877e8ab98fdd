//! Numerically stable softmax over the rows of a `rows x cols` matrix, in place.
//!
//! Per row: `m = max(x)`, `e = exp(x - m)` (so every exponent is `<= 0` and nothing overflows),
//! `x = e / sum(e)`. The sum is at least 1 (the maximum contributes `e^0`), so the division is
//! safe. A row containing `+inf` or NaN yields NaN in that row.

use rayon::prelude::*;

use super::{OpsError, check_isa, check_len, checked_elems, rows_per_task};
use crate::Isa;

#[cfg(target_arch = "x86_64")]
use super::vmath::{exp_avx2, exp_avx512, hmax_avx2, hsum_avx2, tail_mask16};
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// Softmax of every row of `x` (`rows x cols`, row-major), in place.
pub fn softmax_rows(isa: Isa, x: &mut [f32], rows: usize, cols: usize) -> Result<(), OpsError> {
    const OP: &str = "softmax_rows";
    check_isa(OP, isa)?;
    let n = checked_elems(OP, rows, cols)?;
    check_len(OP, "x", n, x.len())?;
    if n == 0 {
        return Ok(());
    }
    let block = rows_per_task(cols, 1 << 14) * cols;
    x.par_chunks_mut(block).for_each(|rows_block| {
        for r in rows_block.chunks_exact_mut(cols) {
            row(isa, r);
        }
    });
    Ok(())
}

fn row(isa: Isa, x: &mut [f32]) {
    match isa {
        Isa::Scalar => row_scalar(x),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `softmax_rows` checked that this CPU supports the path's features.
        Isa::Avx2 => unsafe { row_avx2(x) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Isa::Avx512 | Isa::Avx512Bf16 => unsafe { row_avx512(x) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => row_scalar(x),
    }
}

fn row_scalar(x: &mut [f32]) {
    let max = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0f32;
    for v in x.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    let inv = 1.0 / sum;
    for v in x.iter_mut() {
        *v *= inv;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn row_avx512(x: &mut [f32]) {
    let n = x.len();
    let p = x.as_mut_ptr();
    let mut maxv = _mm512_set1_ps(f32::NEG_INFINITY);
    let mut i = 0;
    while i < n {
        let mask = tail_mask16((n - i).min(16));
        // SAFETY: lanes at or beyond `n` are masked off and not read.
        let v = unsafe { _mm512_maskz_loadu_ps(mask, p.add(i)) };
        maxv = _mm512_mask_max_ps(maxv, mask, maxv, v);
        i += 16;
    }
    let maxv = _mm512_set1_ps(_mm512_reduce_max_ps(maxv));
    let mut sum = _mm512_setzero_ps();
    let mut i = 0;
    while i < n {
        let mask = tail_mask16((n - i).min(16));
        // SAFETY: masked lanes beyond `n` are neither read nor written.
        unsafe {
            let v = _mm512_maskz_loadu_ps(mask, p.add(i));
            let e = _mm512_maskz_mov_ps(mask, exp_avx512(_mm512_sub_ps(v, maxv)));
            sum = _mm512_add_ps(sum, e);
            _mm512_mask_storeu_ps(p.add(i), mask, e);
        }
        i += 16;
    }
    let inv = _mm512_set1_ps(1.0 / _mm512_reduce_add_ps(sum));
    let mut i = 0;
    while i < n {
        let mask = tail_mask16((n - i).min(16));
        // SAFETY: masked lanes beyond `n` are neither read nor written.
        unsafe {
            let v = _mm512_maskz_loadu_ps(mask, p.add(i));
            _mm512_mask_storeu_ps(p.add(i), mask, _mm512_mul_ps(v, inv));
        }
        i += 16;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn row_avx2(x: &mut [f32]) {
    let n = x.len();
    let full = n - n % 8;
    let p = x.as_mut_ptr();
    let mut maxv = _mm256_set1_ps(f32::NEG_INFINITY);
    for i in (0..full).step_by(8) {
        // SAFETY: `i + 8 <= full <= n`.
        maxv = _mm256_max_ps(maxv, unsafe { _mm256_loadu_ps(p.add(i)) });
    }
    let max = x[full..].iter().copied().fold(hmax_avx2(maxv), f32::max);
    let maxv = _mm256_set1_ps(max);
    let mut sum = _mm256_setzero_ps();
    for i in (0..full).step_by(8) {
        // SAFETY: `i + 8 <= full <= n`.
        unsafe {
            let e = exp_avx2(_mm256_sub_ps(_mm256_loadu_ps(p.add(i)), maxv));
            sum = _mm256_add_ps(sum, e);
            _mm256_storeu_ps(p.add(i), e);
        }
    }
    let mut tail_sum = 0.0f32;
    if full < n {
        let mut buf = [f32::NEG_INFINITY; 8];
        buf[..n - full].copy_from_slice(&x[full..]);
        // SAFETY: `buf` has 8 elements (the padding lanes are discarded).
        unsafe {
            let e = exp_avx2(_mm256_sub_ps(_mm256_loadu_ps(buf.as_ptr()), maxv));
            _mm256_storeu_ps(buf.as_mut_ptr(), e);
        }
        x[full..].copy_from_slice(&buf[..n - full]);
        tail_sum = buf[..n - full].iter().sum();
    }
    let inv_s = 1.0 / (hsum_avx2(sum) + tail_sum);
    let inv = _mm256_set1_ps(inv_s);
    for i in (0..full).step_by(8) {
        // SAFETY: `i + 8 <= full <= n`.
        unsafe { _mm256_storeu_ps(p.add(i), _mm256_mul_ps(_mm256_loadu_ps(p.add(i)), inv)) };
    }
    for v in &mut x[full..] {
        *v *= inv_s;
    }
}
