//! AVX-512 BF16 microkernels: both products on `vdpbf16ps` (two bf16 multiply-adds per f32
//! lane), the probabilities rounded to bf16 pairs with `vcvtne2ps2bf16`, f32 softmax.

use std::arch::x86_64::*;

use super::KEY_BLOCK;
use super::kernel::{EXP2_BF16, Kernel, MR};
use super::x86_avx512::{
    avx512_kernel, exp2, finish_sums, last_mask, load_scaled, probabilities, store, store_scores,
    with_rows, with_vectors,
};

/// The AVX-512 BF16 path (bf16-pair packed operands).
pub(super) struct Bf16;

/// A vector of 16 bf16 pairs loaded from packed words.
///
/// # Safety
/// `p` must hold 16 words.
#[target_feature(enable = "avx512f,avx512bf16")]
#[inline]
unsafe fn load_pairs(p: *const f32) -> __m512bh {
    // SAFETY: 16 readable words (contract); both types are 64 plain bytes.
    unsafe { std::mem::transmute::<__m512, __m512bh>(_mm512_loadu_ps(p)) }
}

/// One bf16 pair word broadcast to all lanes.
#[target_feature(enable = "avx512f,avx512bf16")]
#[inline]
fn broadcast_pair(word: f32) -> __m512bh {
    // SAFETY: both types are 64 plain bytes.
    unsafe { std::mem::transmute::<__m512, __m512bh>(_mm512_set1_ps(word)) }
}

/// Dot products of `R` query rows with one group of 64 keys (four 16-key panels of dimension
/// pairs).
///
/// # Safety
/// `Kernel::scores` contract, for one group.
#[target_feature(enable = "avx512f,avx512bf16")]
#[inline]
unsafe fn dots<const R: usize>(q: *const f32, q_row: usize, k: *const f32) -> [[__m512; 4]; R] {
    let mut acc = [[_mm512_setzero_ps(); 4]; R];
    let panel = q_row * 16;
    for w in 0..q_row {
        // SAFETY: four panels of `q_row * 16` words and `R` query rows (contract).
        unsafe {
            let kv: [__m512bh; 4] = std::array::from_fn(|t| load_pairs(k.add(t * panel + w * 16)));
            for (r, row) in acc.iter_mut().enumerate() {
                let b = broadcast_pair(*q.add(r * q_row + w));
                for (a, kt) in row.iter_mut().zip(kv) {
                    *a = _mm512_dpbf16_ps(*a, b, kt);
                }
            }
        }
    }
    acc
}

/// `o = alpha * o + P V` for `R` rows and `NV` vectors of output columns, over `n / 2` key pairs.
///
/// # Safety
/// `Kernel::pv` contract, for one column chunk starting at `v` / `o`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bf16")]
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
    for jp in 0..n / 2 {
        // SAFETY: packed V row `jp < n / 2` holds `dh16` words, P rows `n / 2` pair words.
        unsafe {
            let vv: [__m512bh; NV] = std::array::from_fn(|c| load_pairs(v.add(jp * dh16 + c * 16)));
            for (r, row) in acc.iter_mut().enumerate() {
                let b = broadcast_pair(*p.add(r * KEY_BLOCK + jp));
                for (a, x) in row.iter_mut().zip(vv) {
                    *a = _mm512_dpbf16_ps(*a, b, x);
                }
            }
        }
    }
    // SAFETY: as for the load.
    unsafe { store::<R, NV>(&acc, o, o_stride, last) };
}

#[target_feature(enable = "avx512f,avx512bf16")]
fn row_max_bf16(s: &[f32]) -> f32 {
    let mut m = _mm512_set1_ps(f32::NEG_INFINITY);
    for chunk in s.chunks_exact(16) {
        // SAFETY: `chunk` holds 16 values.
        m = _mm512_max_ps(m, unsafe { _mm512_loadu_ps(chunk.as_ptr()) });
    }
    _mm512_reduce_max_ps(m)
}

/// Probabilities of 32 keys at a time, written back as 16 bf16-pair words at the row's front
/// (word `i` is written after values `2 i, 2 i + 1` were read, so in place is safe).
#[target_feature(enable = "avx512f,avx512bf16")]
fn exp_row_bf16(s: &mut [f32], base: f32) -> f32 {
    let b = _mm512_set1_ps(base);
    let mut total = _mm512_setzero_ps();
    let ptr = s.as_mut_ptr();
    for i in 0..s.len() / 32 {
        // SAFETY: values `32 i .. 32 i + 32` are in `s`; words `16 i .. 16 i + 16` precede them
        // or were already read.
        unsafe {
            let lo = exp2(
                _mm512_sub_ps(_mm512_loadu_ps(ptr.add(32 * i)), b),
                &EXP2_BF16,
            );
            let hi = exp2(
                _mm512_sub_ps(_mm512_loadu_ps(ptr.add(32 * i + 16)), b),
                &EXP2_BF16,
            );
            total = _mm512_add_ps(total, _mm512_add_ps(lo, hi));
            let pairs = _mm512_cvtne2ps_pbh(hi, lo);
            _mm512_storeu_ps(
                ptr.add(16 * i),
                std::mem::transmute::<__m512bh, __m512>(pairs),
            );
        }
    }
    _mm512_reduce_add_ps(total)
}

/// [`Kernel::scores`] for `R` rows.
///
/// # Safety
/// `Kernel::scores` contract.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bf16")]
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
#[target_feature(enable = "avx512f,avx512bf16")]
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
        // SAFETY: group `g` covers keys `64 g .. 64 g + 64 <= n`, whose 32 probability pair
        // words go to words `32 g ..` of each row (contract).
        unsafe {
            let mut acc = dots::<R>(q, q_row, k.add(g * 64 * q_row));
            let bias = bias.add(g * 64);
            probabilities::<R, 4, MASKED>(&mut acc, c, bias, base, &EXP2_BF16, &mut lanes);
            for (r, p) in acc.iter().enumerate() {
                let row = s.add(r * KEY_BLOCK + g * 32);
                let (lo, hi) = (
                    _mm512_cvtne2ps_pbh(p[1], p[0]),
                    _mm512_cvtne2ps_pbh(p[3], p[2]),
                );
                _mm512_storeu_ps(row, std::mem::transmute::<__m512bh, __m512>(lo));
                _mm512_storeu_ps(row.add(16), std::mem::transmute::<__m512bh, __m512>(hi));
            }
        }
    }
    finish_sums(R, &lanes, sums)
}

avx512_kernel!(Bf16, 2, row_max_bf16, exp_row_bf16);
