//! AVX-512 f32 microkernels: 6 query rows x 64 keys (24 zmm accumulators) for the scores,
//! 6 rows x 64 output columns for `P V`, a `vscalefps`-based `2^x` for the softmax.

use std::arch::x86_64::*;

use super::KEY_BLOCK;
use super::kernel::{EXP2_F32, EXP2_FLOOR, Kernel, MR, commit_block_sums};

/// The AVX-512 f32 path.
pub(super) struct Avx512;

/// Runs `$body` with `$R` bound to the const `$rows` (1..=MR).
macro_rules! with_rows {
    ($rows:expr, $R:ident => $body:expr) => {
        match $rows {
            1 => {
                const $R: usize = 1;
                $body
            }
            2 => {
                const $R: usize = 2;
                $body
            }
            3 => {
                const $R: usize = 3;
                $body
            }
            4 => {
                const $R: usize = 4;
                $body
            }
            5 => {
                const $R: usize = 5;
                $body
            }
            _ => {
                const $R: usize = 6;
                $body
            }
        }
    };
}
pub(super) use with_rows;

/// Runs `$body` with `$NV` bound to the const `$nv` (1..=4 vectors of 16 columns).
macro_rules! with_vectors {
    ($nv:expr, $NV:ident => $body:expr) => {
        match $nv {
            1 => {
                const $NV: usize = 1;
                $body
            }
            2 => {
                const $NV: usize = 2;
                $body
            }
            3 => {
                const $NV: usize = 3;
                $body
            }
            _ => {
                const $NV: usize = 4;
                $body
            }
        }
    };
}
pub(super) use with_vectors;

/// `2^x` for `x <= 0` (exactly 0 below [`EXP2_FLOOR`], so `-inf` gives 0) with the polynomial
/// `coef` on the reduced argument in `[-0.5, 0.5]`.
#[target_feature(enable = "avx512f")]
#[inline]
pub(super) fn exp2<const D: usize>(x: __m512, coef: &[f32; D]) -> __m512 {
    let x = _mm512_max_ps(x, _mm512_set1_ps(EXP2_FLOOR));
    let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(x);
    let f = _mm512_sub_ps(x, n);
    let mut p = _mm512_set1_ps(coef[D - 1]);
    for &c in coef[..D - 1].iter().rev() {
        p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(c));
    }
    _mm512_scalef_ps(p, n)
}

/// `2^x` for finite `x` (no clamp: far below -126 it is still exactly 0, via `vscalefps`).
#[target_feature(enable = "avx512f")]
#[inline]
pub(super) fn exp2_finite<const D: usize>(x: __m512, coef: &[f32; D]) -> __m512 {
    let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(x);
    let f = _mm512_sub_ps(x, n);
    let mut p = _mm512_set1_ps(coef[D - 1]);
    for &c in coef[..D - 1].iter().rev() {
        p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(c));
    }
    _mm512_scalef_ps(p, n)
}

/// Lane mask of the `width - 16 * (nv - 1)` valid columns of the last of `nv` vectors.
#[inline]
pub(super) fn last_mask(width: usize, nv: usize) -> __mmask16 {
    let rem = width - 16 * (nv - 1);
    ((1u32 << rem) - 1) as __mmask16
}

/// Loads `R x NV` output vectors scaled by `alpha` (the last vector masked by `last`).
///
/// # Safety
/// Rows `0..R` of `o` (`o_stride` apart) must hold the unmasked columns.
#[target_feature(enable = "avx512f")]
#[inline]
pub(super) unsafe fn load_scaled<const R: usize, const NV: usize>(
    o: *const f32,
    o_stride: usize,
    alpha: &[f32; MR],
    last: __mmask16,
) -> [[__m512; NV]; R] {
    std::array::from_fn(|r| {
        let a = _mm512_set1_ps(alpha[r]);
        std::array::from_fn(|c| {
            let mask = if c + 1 == NV { last } else { 0xffff };
            // SAFETY: masked-off lanes are not accessed; the rest is in bounds (contract).
            let x = unsafe { _mm512_maskz_loadu_ps(mask, o.add(r * o_stride + c * 16)) };
            _mm512_mul_ps(x, a)
        })
    })
}

/// Stores `R x NV` output vectors (the last vector masked by `last`).
///
/// # Safety
/// As for [`load_scaled`].
#[target_feature(enable = "avx512f")]
#[inline]
pub(super) unsafe fn store<const R: usize, const NV: usize>(
    acc: &[[__m512; NV]; R],
    o: *mut f32,
    o_stride: usize,
    last: __mmask16,
) {
    for (r, row) in acc.iter().enumerate() {
        for (c, x) in row.iter().enumerate() {
            let mask = if c + 1 == NV { last } else { 0xffff };
            // SAFETY: masked-off lanes are not accessed; the rest is in bounds (contract).
            unsafe { _mm512_mask_storeu_ps(o.add(r * o_stride + c * 16), mask, *x) };
        }
    }
}

/// Dot products of `R` query rows with one group of 64 keys (four 16-key panels).
///
/// # Safety
/// `Kernel::scores` contract, for one group.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn dots<const R: usize>(q: *const f32, q_row: usize, k: *const f32) -> [[__m512; 4]; R] {
    let mut acc = [[_mm512_setzero_ps(); 4]; R];
    let panel = q_row * 16;
    for w in 0..q_row {
        // SAFETY: four panels of `q_row * 16` words and `R` query rows (contract).
        unsafe {
            let kv: [__m512; 4] =
                std::array::from_fn(|t| _mm512_loadu_ps(k.add(t * panel + w * 16)));
            for (r, row) in acc.iter_mut().enumerate() {
                let b = _mm512_set1_ps(*q.add(r * q_row + w));
                for (a, kt) in row.iter_mut().zip(kv) {
                    *a = _mm512_fmadd_ps(b, kt, *a);
                }
            }
        }
    }
    acc
}

/// Writes the scores `c * dot + bias` of one group (`R` rows of 64 keys).
///
/// # Safety
/// 64 bias words and `R` score rows of at least 64 words.
#[target_feature(enable = "avx512f")]
#[inline]
pub(super) unsafe fn store_scores<const R: usize>(
    acc: &[[__m512; 4]; R],
    c: __m512,
    bias: *const f32,
    s: *mut f32,
) {
    for (r, row) in acc.iter().enumerate() {
        for (t, a) in row.iter().enumerate() {
            // SAFETY: 64 bias words and `R` score rows of at least 64 words (contract).
            unsafe {
                let x = _mm512_fmadd_ps(*a, c, _mm512_loadu_ps(bias.add(t * 16)));
                _mm512_storeu_ps(s.add(r * KEY_BLOCK + t * 16), x);
            }
        }
    }
}

/// The fused softmax step of one group: turns the dot products `acc` of `R` rows and 64 keys
/// into `2^(c * dot + bias - base[r])` (polynomial `coef`) and adds them to the row lane sums
/// `lanes`. Without `MASKED` the bias (all 0) is not read and no exponent is `-inf`.
///
/// # Safety
/// `bias` must hold 64 words when `MASKED`.
#[target_feature(enable = "avx512f")]
#[inline]
pub(super) unsafe fn probabilities<const R: usize, const D: usize, const MASKED: bool>(
    acc: &mut [[__m512; 4]; R],
    c: __m512,
    bias: *const f32,
    base: &[f32; MR],
    coef: &[f32; D],
    lanes: &mut [__m512; MR],
) {
    let mut bias_v = [_mm512_setzero_ps(); 4];
    if MASKED {
        for (t, b) in bias_v.iter_mut().enumerate() {
            // SAFETY: 64 bias words (contract).
            *b = unsafe { _mm512_loadu_ps(bias.add(t * 16)) };
        }
    }
    for (r, row) in acc.iter_mut().enumerate() {
        let neg_base = _mm512_set1_ps(-base[r]);
        for (a, b) in row.iter_mut().zip(bias_v) {
            *a = if MASKED {
                let x = _mm512_fmadd_ps(*a, c, b);
                exp2(_mm512_add_ps(x, neg_base), coef)
            } else {
                exp2_finite(_mm512_fmadd_ps(*a, c, neg_base), coef)
            };
            lanes[r] = _mm512_add_ps(lanes[r], *a);
        }
    }
}

/// Reduces the first `rows` lane sums and commits them to `sums` (see [`commit_block_sums`]).
#[target_feature(enable = "avx512f")]
#[inline]
pub(super) fn finish_sums(rows: usize, lanes: &[__m512; MR], sums: &mut [f32; MR]) -> bool {
    let block: [f32; MR] = std::array::from_fn(|r| _mm512_reduce_add_ps(lanes[r]));
    commit_block_sums(rows, &block, sums)
}

/// `o = alpha * o + P V` for `R` rows and `NV` vectors of output columns.
///
/// # Safety
/// `Kernel::pv` contract, for one column chunk starting at `v` / `o`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn pv_chunk<const R: usize, const NV: usize>(
    p: *const f32,
    v: *const f32,
    dh16: usize,
    n: usize,
    alpha: &[f32; MR],
    o: *mut f32,
    o_stride: usize,
    last: __mmask16,
) {
    // SAFETY: the chunk's columns of rows `0..R` are in bounds (contract).
    let mut acc = unsafe { load_scaled::<R, NV>(o, o_stride, alpha, last) };
    for j in 0..n {
        // SAFETY: V row `j < n` holds `dh16` words, P rows hold `n` values (contract).
        unsafe {
            let vv: [__m512; NV] =
                std::array::from_fn(|c| _mm512_loadu_ps(v.add(j * dh16 + c * 16)));
            for (r, row) in acc.iter_mut().enumerate() {
                let b = _mm512_set1_ps(*p.add(r * KEY_BLOCK + j));
                for (a, x) in row.iter_mut().zip(vv) {
                    *a = _mm512_fmadd_ps(b, x, *a);
                }
            }
        }
    }
    // SAFETY: as for the load.
    unsafe { store::<R, NV>(&acc, o, o_stride, last) };
}

#[target_feature(enable = "avx512f")]
fn row_max_avx512(s: &[f32]) -> f32 {
    let mut m = _mm512_set1_ps(f32::NEG_INFINITY);
    for chunk in s.chunks_exact(16) {
        // SAFETY: `chunk` holds 16 values.
        m = _mm512_max_ps(m, unsafe { _mm512_loadu_ps(chunk.as_ptr()) });
    }
    _mm512_reduce_max_ps(m)
}

#[target_feature(enable = "avx512f")]
fn exp_row_avx512(s: &mut [f32], base: f32) -> f32 {
    let b = _mm512_set1_ps(base);
    let mut total = _mm512_setzero_ps();
    for chunk in s.chunks_exact_mut(16) {
        // SAFETY: `chunk` holds 16 values.
        unsafe {
            let x = _mm512_sub_ps(_mm512_loadu_ps(chunk.as_ptr()), b);
            let p = exp2(x, &EXP2_F32);
            _mm512_storeu_ps(chunk.as_mut_ptr(), p);
            total = _mm512_add_ps(total, p);
        }
    }
    _mm512_reduce_add_ps(total)
}

/// [`Kernel::scores`] for `R` rows.
///
/// # Safety
/// `Kernel::scores` contract.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f")]
unsafe fn scores_rows<const R: usize>(
    q: *const f32,
    q_row: usize,
    k: *const f32,
    n: usize,
    c: f32,
    bias: *const f32,
    s: *mut f32,
) {
    let c = _mm512_set1_ps(c);
    for g in 0..n / 64 {
        // SAFETY: group `g` covers keys `64 g .. 64 g + 64 <= n` (contract).
        unsafe {
            let acc = dots::<R>(q, q_row, k.add(g * 64 * q_row));
            store_scores::<R>(&acc, c, bias.add(g * 64), s.add(g * 64));
        }
    }
}

/// [`Kernel::scores_exp`] for `R` rows.
///
/// # Safety
/// `Kernel::scores_exp` contract.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f")]
unsafe fn scores_exp_rows<const R: usize, const MASKED: bool>(
    q: *const f32,
    q_row: usize,
    k: *const f32,
    n: usize,
    c: f32,
    bias: *const f32,
    base: &[f32; MR],
    sums: &mut [f32; MR],
    s: *mut f32,
) -> bool {
    let c = _mm512_set1_ps(c);
    let mut lanes = [_mm512_setzero_ps(); MR];
    for g in 0..n / 64 {
        // SAFETY: group `g` covers keys `64 g .. 64 g + 64 <= n` (contract).
        unsafe {
            let mut acc = dots::<R>(q, q_row, k.add(g * 64 * q_row));
            let bias = bias.add(g * 64);
            probabilities::<R, 6, MASKED>(&mut acc, c, bias, base, &EXP2_F32, &mut lanes);
            for (r, row) in acc.iter().enumerate() {
                for (t, p) in row.iter().enumerate() {
                    _mm512_storeu_ps(s.add(r * KEY_BLOCK + g * 64 + t * 16), *p);
                }
            }
        }
    }
    finish_sums(R, &lanes, sums)
}

/// The [`Kernel`] impl of an AVX-512 path (f32 here, bf16 pairs in `x86_bf16.rs`): the same
/// row and vector dispatch over the invoking module's own `scores_rows`, `scores_exp_rows` and
/// `pv_chunk`, and the given row-max and exp-row functions.
macro_rules! avx512_kernel {
    ($path:ty, $v_keys_per_row:expr, $row_max:ident, $exp_row:ident) => {
        impl Kernel for $path {
            const V_KEYS_PER_ROW: usize = $v_keys_per_row;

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
                // SAFETY: the caller guarantees the path's CPU features and the extents; group `g`
                // covers keys `64 g .. 64 g + 64 <= n`.
                unsafe { with_rows!(rows, R => scores_rows::<R>(q, q_row, k, n, c, bias, s)) }
            }

            unsafe fn scores_exp(
                q: *const f32,
                q_row: usize,
                rows: usize,
                k: *const f32,
                n: usize,
                c: f32,
                bias: *const f32,
                masked: bool,
                base: &[f32; MR],
                sums: &mut [f32; MR],
                s: *mut f32,
            ) -> bool {
                // SAFETY: the caller guarantees the CPU features and the extents.
                unsafe {
                    if masked {
                        with_rows!(rows, R => scores_exp_rows::<R, true>(q, q_row, k, n, c, bias, base, sums, s))
                    } else {
                        with_rows!(rows, R => scores_exp_rows::<R, false>(q, q_row, k, n, c, bias, base, sums, s))
                    }
                }
            }

            unsafe fn row_max(s: *const f32, n: usize) -> f32 {
                // SAFETY: `s` holds `n` values and the CPU has the path's features (contract).
                unsafe { $row_max(std::slice::from_raw_parts(s, n)) }
            }

            unsafe fn exp_row(s: *mut f32, n: usize, base: f32) -> f32 {
                // SAFETY: `s` holds `n` values and the CPU has the path's features (contract).
                unsafe { $exp_row(std::slice::from_raw_parts_mut(s, n), base) }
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
                for d0 in (0..head_dim).step_by(64) {
                    let width = 64.min(head_dim - d0);
                    let nv = width.div_ceil(16);
                    let last = last_mask(width, nv);
                    // SAFETY: columns `d0 .. d0 + width` are within `head_dim` (outputs) and `dh16`
                    // (packed V); the rest is the caller's contract.
                    unsafe {
                        let (v, o) = (v.add(d0), o.add(d0));
                        with_rows!(rows, R => with_vectors!(nv, NV => {
                            pv_chunk::<R, NV>(p, v, dh16, n, alpha, o, o_stride, last)
                        }))
                    }
                }
            }
        }
    };
}
pub(super) use avx512_kernel;

avx512_kernel!(Avx512, 1, row_max_avx512, exp_row_avx512);
