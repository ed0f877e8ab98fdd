//! AVX2 + FMA (+ F16C) microkernel: 6 rows x 16 columns (12 ymm accumulators), one 16-column
//! part of a 32-column weight panel per call. The driver runs part 0 over every row tile of a
//! block, then part 1, so the part's 16 x KC slice of weights stays in L1 across the row tiles.

use std::arch::x86_64::*;

use super::NR;
use super::epilogue::{Activation, GELU_2C, GELU_A};
use super::tile::{Tile, W_BF16, W_F32};

/// Rows per tile.
pub(crate) const MR: usize = 6;
/// Column parts per weight panel (16 columns each).
pub(crate) const PARTS: usize = 2;
/// K block of this path: the part's weights (KC x 16 f32, 16 KiB) and A's tile (6 KiB) fit L1.
pub(crate) const KC: usize = 256;

type Acc = [[__m256; 2]; MR];

/// The microkernel for weights stored as `W` (f32, or bf16 widened in registers).
///
/// # Safety
/// See [`super::tile::Microkernel`]; the CPU must support AVX2, FMA and F16C.
#[target_feature(enable = "avx2,fma,f16c")]
pub(crate) unsafe fn kernel<const W: u8>(t: &Tile) {
    if t.part * 16 < t.cols {
        // SAFETY: forwarded Tile contract; `part` selects columns 16 * part .. 16 * part + 16.
        unsafe { half_tile::<W>(t, t.part) };
    }
}

/// One 6 x 16 half of the tile.
///
/// # Safety
/// Tile's contract.
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn half_tile<const W: u8>(t: &Tile, half: usize) {
    let mut acc: Acc = [[_mm256_setzero_ps(); 2]; MR];
    let scratch = |r: usize, c: usize| r * NR + half * 16 + c * 8;
    // SAFETY: the driver hands a scratch tile of MR x NR f32, A's MR rows of kb f32 (a packed
    // panel, or A in place with every row valid) and a weight slice of kb rows (Tile's
    // contract); every load below stays inside them.
    unsafe {
        if t.load_acc {
            for (r, row) in acc.iter_mut().enumerate() {
                for (c, v) in row.iter_mut().enumerate() {
                    *v = _mm256_loadu_ps(t.acc.add(scratch(r, c)));
                }
            }
        }
        let col = half * 16;
        // Packed panels put a k's MR values side by side (constant displacements from one
        // pointer); A in place has one pointer per row. Either way the loop carries one
        // running offset: stepping a single pointer row by row made a chain of six dependent
        // adds per k, as long as the k's FMAs.
        if t.a_row == 4 && t.a_unit == 4 * MR {
            k_loop::<W, true>(&mut acc, t, col);
        } else {
            k_loop::<W, false>(&mut acc, t, col);
        }
        if !t.last {
            for (r, row) in acc.iter().enumerate() {
                for (c, v) in row.iter().enumerate() {
                    _mm256_storeu_ps(t.acc.add(scratch(r, c)), *v);
                }
            }
            return;
        }
        finish(t, &acc, half);
    }
}

/// `acc += A[.., k] x B[k, col .. col + 16]` over the tile's `kb` (even) steps of K, two at
/// a time (a bf16 pair's low and high halves). `PACKED`: A is a K-major panel (`a_unit = 4 MR`,
/// `a_row = 4`); otherwise rows at `a + r * a_row`, units `a_unit` apart.
///
/// # Safety
/// Tile's contract.
#[target_feature(enable = "avx2,fma,f16c")]
#[inline]
unsafe fn k_loop<const W: u8, const PACKED: bool>(acc: &mut Acc, t: &Tile, col: usize) {
    let hi_mask = _mm256_set1_epi32(0xFFFF_0000_u32 as i32);
    // SAFETY: Tile's contract: A's MR rows of kb units and a weight slice of kb rows.
    unsafe {
        let rows: [*const u8; MR] = std::array::from_fn(|r| t.a.add(r * t.a_row));
        let a_unit = if PACKED { 4 * MR } else { t.a_unit };
        let fma = |acc: &mut Acc, kk: usize, b: [__m256; 2]| {
            for (r, row) in acc.iter_mut().enumerate() {
                let p = if PACKED {
                    t.a.add(kk * 4 * MR + 4 * r)
                } else {
                    rows[r].add(kk * a_unit)
                };
                let av = _mm256_set1_ps((p as *const f32).read_unaligned());
                row[0] = _mm256_fmadd_ps(av, b[0], row[0]);
                row[1] = _mm256_fmadd_ps(av, b[1], row[1]);
            }
        };
        for kk in (0..t.kb).step_by(2) {
            match W {
                W_F32 => {
                    let p = (t.b as *const f32).add(kk * NR + col);
                    fma(acc, kk, [_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8))]);
                    let p = p.add(NR);
                    fma(acc, kk + 1, [_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8))]);
                }
                W_BF16 => {
                    let p = (t.b as *const u16).add(kk * NR + col * 2) as *const __m256i;
                    let (v0, v1) = (_mm256_loadu_si256(p), _mm256_loadu_si256(p.add(1)));
                    let low = |v: __m256i| _mm256_castsi256_ps(_mm256_slli_epi32::<16>(v));
                    let high = |v: __m256i| _mm256_castsi256_ps(_mm256_and_si256(v, hi_mask));
                    fma(acc, kk, [low(v0), low(v1)]);
                    fma(acc, kk + 1, [high(v0), high(v1)]);
                }
                _ => unreachable!("unknown weight selector {W}"),
            }
        }
    }
}

/// Applies the epilogue to one half tile and writes C.
///
/// # Safety
/// Tile's contract.
#[target_feature(enable = "avx2,fma")]
unsafe fn finish(t: &Tile, acc: &Acc, half: usize) {
    let e = &t.epi;
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let masks: [__m256i; 2] = std::array::from_fn(|c| {
        let first = (half * 16 + c * 8) as i32;
        _mm256_cmpgt_epi32(_mm256_set1_epi32(t.cols as i32 - first), lanes)
    });
    // SAFETY: C, residual and per-column vectors are only touched through masks limited to the
    // tile's valid rows and columns.
    // Masked loads and stores only at the right edge of C: AMD's masked stores cost about ten
    // times a plain one.
    let full = t.cols >= half * 16 + 16;
    // SAFETY: as above; `full` means all 16 columns of this half are valid.
    unsafe {
        let load = |p: *const f32, c: usize| {
            if full {
                _mm256_loadu_ps(p)
            } else {
                _mm256_maskload_ps(p, masks[c])
            }
        };
        let column = |p: *const f32, c: usize, default: f32| {
            if p.is_null() {
                _mm256_set1_ps(default)
            } else {
                load(p.add(half * 16 + c * 8), c)
            }
        };
        let bias = [column(e.bias, 0, 0.0), column(e.bias, 1, 0.0)];
        let scale = [column(e.scale, 0, 1.0), column(e.scale, 1, 1.0)];
        let shift = [column(e.shift, 0, 0.0), column(e.shift, 1, 0.0)];
        for (r, row) in acc.iter().enumerate().take(t.rows) {
            for c in 0..2 {
                let offset = half * 16 + c * 8;
                let mut v = activate(e.act, _mm256_add_ps(row[c], bias[c]));
                v = _mm256_fmadd_ps(v, scale[c], shift[c]);
                if !e.res.is_null() {
                    v = _mm256_add_ps(load(e.res.add(r * e.res_ld + offset), c), v);
                }
                let out = e.c.add(r * e.ldc + offset);
                if full {
                    _mm256_storeu_ps(out, v);
                } else {
                    _mm256_maskstore_ps(out, masks[c], v);
                }
            }
        }
    }
}

/// The activation on 8 lanes.
#[target_feature(enable = "avx2,fma")]
#[inline]
pub(super) fn activate(act: Activation, x: __m256) -> __m256 {
    match act {
        Activation::None => x,
        Activation::Relu => _mm256_max_ps(x, _mm256_setzero_ps()),
        Activation::Silu => _mm256_mul_ps(x, sigmoid(x)),
        Activation::GeluTanh => {
            let x3 = _mm256_mul_ps(_mm256_mul_ps(x, x), x);
            let u = _mm256_fmadd_ps(_mm256_set1_ps(GELU_A), x3, x);
            _mm256_mul_ps(x, sigmoid(_mm256_mul_ps(_mm256_set1_ps(GELU_2C), u)))
        }
    }
}

/// `1 / (1 + exp(-x))` on 8 lanes.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn sigmoid(x: __m256) -> __m256 {
    let one = _mm256_set1_ps(1.0);
    _mm256_div_ps(
        one,
        _mm256_add_ps(one, exp(_mm256_sub_ps(_mm256_setzero_ps(), x))),
    )
}

/// `exp(x)` on 8 lanes (relative error about 2 ulp); +inf above 88, 0 below -87.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn exp(x: __m256) -> __m256 {
    let (lo, hi) = (_mm256_set1_ps(-87.0), _mm256_set1_ps(88.0));
    let overflow = _mm256_cmp_ps::<_CMP_GT_OQ>(x, hi);
    let underflow = _mm256_cmp_ps::<_CMP_LT_OQ>(x, lo);
    let x = _mm256_min_ps(_mm256_max_ps(x, lo), hi);
    let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_ps(
        x,
        _mm256_set1_ps(std::f32::consts::LOG2_E),
    ));
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693_145_75), x);
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(1.428_606_8e-6), r);
    let mut p = _mm256_set1_ps(1.0 / 720.0);
    for coeff in [1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
        p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(coeff));
    }
    let pow2 = _mm256_slli_epi32::<23>(_mm256_add_epi32(
        _mm256_cvtps_epi32(n),
        _mm256_set1_epi32(127),
    ));
    let e = _mm256_mul_ps(p, _mm256_castsi256_ps(pow2));
    let e = _mm256_blendv_ps(e, _mm256_set1_ps(f32::INFINITY), overflow);
    _mm256_andnot_ps(underflow, e)
}
