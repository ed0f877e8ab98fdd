//! AVX2 + FMA f32 microkernels: 6 query rows x 16 keys (12 ymm accumulators) for the scores,
//! 6 rows x 16 output columns for `P V`, an exponent-bits `2^x` for the softmax.

use std::arch::x86_64::*;

use super::KEY_BLOCK;
use super::kernel::{EXP2_F32, Kernel, MR};
use super::x86_avx512::with_rows;

/// The AVX2 + FMA path.
pub(super) struct Avx2;

/// Below this exponent `2^x` is flushed to exactly 0 (keeps `2^n` a normal number).
const FLOOR: f32 = -126.0;

/// `2^x` for `x <= 0`; exactly 0 below [`FLOOR`] (so `-inf` gives 0).
#[target_feature(enable = "avx2,fma")]
#[inline]
fn exp2(x: __m256) -> __m256 {
    let tiny = _mm256_cmp_ps::<_CMP_LT_OQ>(x, _mm256_set1_ps(FLOOR));
    let x = _mm256_max_ps(x, _mm256_set1_ps(FLOOR));
    let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(x);
    let f = _mm256_sub_ps(x, n);
    let mut p = _mm256_set1_ps(EXP2_F32[5]);
    for &c in EXP2_F32[..5].iter().rev() {
        p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(c));
    }
    let bits = _mm256_slli_epi32::<23>(_mm256_add_epi32(
        _mm256_cvtps_epi32(n),
        _mm256_set1_epi32(127),
    ));
    _mm256_andnot_ps(tiny, _mm256_mul_ps(p, _mm256_castsi256_ps(bits)))
}

/// Horizontal reduction of 8 lanes with `op` (pairwise, fixed order).
#[target_feature(enable = "avx2,fma")]
#[inline]
fn reduce(v: __m256, op: impl Fn(__m128, __m128) -> __m128) -> f32 {
    let x = op(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
    let x = op(x, _mm_movehl_ps(x, x));
    let x = op(x, _mm_shuffle_ps::<1>(x, x));
    _mm_cvtss_f32(x)
}

/// Scores of `R` rows against one 16-key panel.
///
/// # Safety
/// `Kernel::scores` contract, for one panel.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn scores_panel<const R: usize>(
    q: *const f32,
    q_row: usize,
    k: *const f32,
    c: __m256,
    bias: *const f32,
    s: *mut f32,
) {
    let mut acc = [[_mm256_setzero_ps(); 2]; R];
    for w in 0..q_row {
        // SAFETY: one panel of `q_row * 16` words and `R` query rows (contract).
        unsafe {
            let kv = [
                _mm256_loadu_ps(k.add(w * 16)),
                _mm256_loadu_ps(k.add(w * 16 + 8)),
            ];
            for (r, row) in acc.iter_mut().enumerate() {
                let b = _mm256_set1_ps(*q.add(r * q_row + w));
                for (a, kt) in row.iter_mut().zip(kv) {
                    *a = _mm256_fmadd_ps(b, kt, *a);
                }
            }
        }
    }
    for (r, row) in acc.iter().enumerate() {
        for (t, a) in row.iter().enumerate() {
            // SAFETY: 16 bias words and `R` score rows of at least 16 words (contract).
            unsafe {
                let x = _mm256_fmadd_ps(*a, c, _mm256_loadu_ps(bias.add(t * 8)));
                _mm256_storeu_ps(s.add(r * KEY_BLOCK + t * 8), x);
            }
        }
    }
}

/// `o = alpha * o + P V` for `R` rows and 16 output columns (the first `width` of them valid).
///
/// # Safety
/// `Kernel::pv` contract, for one 16-column chunk starting at `v` / `o`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn pv_chunk<const R: usize>(
    p: *const f32,
    v: *const f32,
    dh16: usize,
    n: usize,
    alpha: &[f32; MR],
    o: *mut f32,
    o_stride: usize,
    width: usize,
) {
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let masks: [__m256i; 2] = std::array::from_fn(|c| {
        _mm256_cmpgt_epi32(_mm256_set1_epi32(width as i32 - 8 * c as i32), lanes)
    });
    let mut acc: [[__m256; 2]; R] = std::array::from_fn(|r| {
        let a = _mm256_set1_ps(alpha[r]);
        // SAFETY: masked-off lanes are not accessed; the rest is in bounds (contract).
        std::array::from_fn(|c| unsafe {
            _mm256_mul_ps(_mm256_maskload_ps(o.add(r * o_stride + 8 * c), masks[c]), a)
        })
    });
    for j in 0..n {
        // SAFETY: V row `j < n` holds `dh16 >= 16` words from the chunk, P rows `n` values.
        unsafe {
            let vv = [
                _mm256_loadu_ps(v.add(j * dh16)),
                _mm256_loadu_ps(v.add(j * dh16 + 8)),
            ];
            for (r, row) in acc.iter_mut().enumerate() {
                let b = _mm256_set1_ps(*p.add(r * KEY_BLOCK + j));
                for (a, x) in row.iter_mut().zip(vv) {
                    *a = _mm256_fmadd_ps(b, x, *a);
                }
            }
        }
    }
    for (r, row) in acc.iter().enumerate() {
        for (c, x) in row.iter().enumerate() {
            // SAFETY: masked-off lanes are not accessed; the rest is in bounds (contract).
            unsafe { _mm256_maskstore_ps(o.add(r * o_stride + 8 * c), masks[c], *x) };
        }
    }
}

#[target_feature(enable = "avx2,fma")]
fn row_max_avx2(s: &[f32]) -> f32 {
    let mut m = _mm256_set1_ps(f32::NEG_INFINITY);
    for chunk in s.chunks_exact(8) {
        // SAFETY: `chunk` holds 8 values.
        m = _mm256_max_ps(m, unsafe { _mm256_loadu_ps(chunk.as_ptr()) });
    }
    reduce(m, |a, b| _mm_max_ps(a, b))
}

#[target_feature(enable = "avx2,fma")]
fn exp_row_avx2(s: &mut [f32], base: f32) -> f32 {
    let b = _mm256_set1_ps(base);
    let mut total = _mm256_setzero_ps();
    for chunk in s.chunks_exact_mut(8) {
        // SAFETY: `chunk` holds 8 values.
        unsafe {
            let p = exp2(_mm256_sub_ps(_mm256_loadu_ps(chunk.as_ptr()), b));
            _mm256_storeu_ps(chunk.as_mut_ptr(), p);
            total = _mm256_add_ps(total, p);
        }
    }
    reduce(total, |a, b| _mm_add_ps(a, b))
}

impl Kernel for Avx2 {
    const V_KEYS_PER_ROW: usize = 1;

    unsafe fn scores(
        q: *const f32,
        q_row: usize,
        rows: usize,
        k: *const f32,
        n: usize,
        c: f32,
        bias: *const f32,
        s: *mut f32,
    ) {
        // SAFETY: the caller guarantees AVX2 + FMA and the extents; panel `t` covers keys
        // `16 t .. 16 t + 16 <= n`.
        unsafe {
            let c = _mm256_set1_ps(c);
            with_rows!(rows, R => for t in 0..n / 16 {
                scores_panel::<R>(q, q_row, k.add(t * 16 * q_row), c, bias.add(t * 16), s.add(t * 16));
            })
        }
    }

    unsafe fn row_max(s: *const f32, n: usize) -> f32 {
        // SAFETY: `s` holds `n` values and the CPU has AVX2 (contract).
        unsafe { row_max_avx2(std::slice::from_raw_parts(s, n)) }
    }

    unsafe fn exp_row(s: *mut f32, n: usize, base: f32) -> f32 {
        // SAFETY: `s` holds `n` values and the CPU has AVX2 (contract).
        unsafe { exp_row_avx2(std::slice::from_raw_parts_mut(s, n), base) }
    }

    unsafe fn pv(
        p: *const f32,
        rows: usize,
        v: *const f32,
        head_dim: usize,
        dh16: usize,
        n: usize,
        alpha: &[f32; MR],
        o: *mut f32,
        o_stride: usize,
    ) {
        for d0 in (0..head_dim).step_by(16) {
            let width = 16.min(head_dim - d0);
            // SAFETY: columns `d0 .. d0 + 16` are within `dh16` (packed V), the first `width`
            // within `head_dim` (outputs, masked); the rest is the caller's contract.
            unsafe {
                let (v, o) = (v.add(d0), o.add(d0));
                with_rows!(rows, R => pv_chunk::<R>(p, v, dh16, n, alpha, o, o_stride, width))
            }
        }
    }
}
