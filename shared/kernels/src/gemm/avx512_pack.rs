//! AVX-512 BF16 packing of f32 activations: 6 rows rounded to bf16 and interleaved K-major in
//! registers (two rounds of permutes), instead of converting row by row and interleaving
//! 4-byte units one at a time.

use std::arch::x86_64::*;

/// `permutex2var` indices pairing two rows' units 0..8 (`PAIR_LO`) or 8..16 (`PAIR_HI`):
/// lane `i` takes unit `i / 2` of the first row (`i` even) or of the second (`i` odd).
const PAIR_LO: [i32; 16] = pair_index(0);
/// See [`PAIR_LO`].
const PAIR_HI: [i32; 16] = pair_index(8);

const fn pair_index(first: i32) -> [i32; 16] {
    let mut idx = [0; 16];
    let mut i = 0;
    while i < 16 {
        idx[i] = first + (i as i32) / 2 + (i as i32 % 2) * 16;
        i += 1;
    }
    idx
}

/// For output vector `m` of three (8 units of 6 rows as 24 row pairs, pair `g = 3 u + s` of
/// unit `u`, rows `2 s, 2 s + 1`): the indices into (pairs of rows 0-1, pairs of rows 2-3) and
/// into the pairs of rows 4-5, and the mask of the lanes taken from the latter.
const TRIPLE: ([[i64; 8]; 3], [[i64; 8]; 3], [u8; 3]) = triple_index();

const fn triple_index() -> ([[i64; 8]; 3], [[i64; 8]; 3], [u8; 3]) {
    let (mut two, mut third, mut mask) = ([[0; 8]; 3], [[0; 8]; 3], [0u8; 3]);
    let mut m = 0;
    while m < 3 {
        let mut lane = 0;
        while lane < 8 {
            let g = 8 * m + lane;
            let (unit, s) = ((g / 3) as i64, g % 3);
            if s < 2 {
                two[m][lane] = unit + 8 * s as i64;
            } else {
                third[m][lane] = unit;
                mask[m] |= 1 << lane;
            }
            lane += 1;
        }
        m += 1;
    }
    (two, third, mask)
}

/// Rounds the first `32 * c` f32 of 6 rows of A (row `r` at `src[r * lda..]`) to bf16 and
/// stores them as a K-major panel of bf16 pairs (`(u * 6 + r)`-th 4-byte unit of `panel` holds
/// pair `u` of row `r`), for as many whole chunks `c` of 32 columns as `valid` and `panel`
/// hold. Returns the columns done (`32 * c`).
///
/// # Safety
/// The CPU must support AVX-512 F/BW and `avx512_bf16`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512bf16")]
pub(crate) unsafe fn pack6_bf16(src: &[f32], lda: usize, valid: usize, panel: &mut [u32]) -> usize {
    let chunks = (valid / 32).min(panel.len() / 96);
    if chunks == 0 {
        return 0;
    }
    assert!(src.len() >= 5 * lda + chunks * 32);
    // SAFETY: every load reads columns below `32 * chunks <= valid` of rows 0..6, inside `src`
    // (asserted); every store writes units below `16 * chunks` of the panel (96 u32 per chunk).
    unsafe {
        let lo = _mm512_loadu_si512(PAIR_LO.as_ptr() as *const __m512i);
        let hi = _mm512_loadu_si512(PAIR_HI.as_ptr() as *const __m512i);
        let (two, third, mask) = TRIPLE;
        let two = two.map(|v| _mm512_loadu_si512(v.as_ptr() as *const __m512i));
        let third = third.map(|v| _mm512_loadu_si512(v.as_ptr() as *const __m512i));
        for c in 0..chunks {
            let mut rows = [_mm512_setzero_si512(); 6];
            for (r, row) in rows.iter_mut().enumerate() {
                // The next panel's rows, read right after this one (often from memory).
                let next = src.as_ptr().wrapping_add((6 + r) * lda + c * 32) as *const i8;
                _mm_prefetch::<_MM_HINT_T0>(next);
                _mm_prefetch::<_MM_HINT_T0>(next.wrapping_add(64));
                let p = src.as_ptr().add(r * lda + c * 32);
                let bf = _mm512_cvtne2ps_pbh(_mm512_loadu_ps(p.add(16)), _mm512_loadu_ps(p));
                *row = std::mem::transmute::<__m512bh, __m512i>(bf);
            }
            let out = panel.as_mut_ptr().add(c * 96);
            for (half, idx) in [lo, hi].into_iter().enumerate() {
                let q = [
                    _mm512_permutex2var_epi32(rows[0], idx, rows[1]),
                    _mm512_permutex2var_epi32(rows[2], idx, rows[3]),
                    _mm512_permutex2var_epi32(rows[4], idx, rows[5]),
                ];
                for m in 0..3 {
                    let v = _mm512_permutex2var_epi64(q[0], two[m], q[1]);
                    let v = _mm512_mask_permutexvar_epi64(v, mask[m], third[m], q[2]);
                    _mm512_storeu_si512(out.add(48 * half + 16 * m) as *mut __m512i, v);
                }
            }
        }
    }
    chunks * 32
}
