//! AVX-512 microkernels: `R` rows x `P` weight panels of 32 columns (`2 R P` zmm accumulators),
//! f32 / bf16 weights, and the `vdpbf16ps` kernel for bf16 x bf16. The driver runs 6 x 64 tiles
//! (two panels: 6 broadcasts and 4 weight loads per 24 FMAs) and 6 x 32 on a last odd panel.

use std::arch::x86_64::*;

use super::NR;
use super::epilogue::{Activation, GELU_2C, GELU_A};
use super::tile::{Tile, W_BF16, W_F32};

/// Rows per tile.
pub(crate) const MR: usize = 6;
/// Weight panels per full tile.
pub(crate) const PANELS: usize = 2;

/// Accumulators of `R` rows x `P` panels, two zmm (32 columns) per panel.
type Acc<const R: usize, const P: usize> = [[[__m512; 2]; P]; R];

/// The f32-compute microkernel for weights stored as `W` (f32, or bf16 widened in registers),
/// `R` rows by `P` panels.
///
/// # Safety
/// See [`super::tile::Microkernel`]; the CPU must support AVX-512 F/BW/DQ/VL, F16C and FMA.
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,f16c,fma")]
pub(crate) unsafe fn kernel<const W: u8, const R: usize, const P: usize>(t: &Tile) {
    let hi_mask = _mm512_set1_epi32(0xFFFF_0000_u32 as i32);
    // SAFETY: the driver hands a scratch tile of R x P * NR f32, R rows of kb f32 of A and
    // `P` weight slices of kb rows `panel_stride` bytes apart (Tile's contract); every load
    // below stays inside them.
    unsafe {
        let mut acc = start::<R, P>(t);
        prefetch_c(t);
        let mut a = t.a;
        let mut b = t.b;
        let pair_bytes = 2 * NR * if W == W_F32 { 4 } else { 2 };
        let mut ahead = Ahead::new(t, pair_bytes);
        for _ in 0..t.kb / 2 {
            for p in 0..P {
                prefetch_b(ahead.at.wrapping_add(p * t.panel_stride), pair_bytes);
            }
            ahead.step();
            for parity in 0..2 {
                let mut bv = [[_mm512_setzero_ps(); 2]; P];
                for (p, v) in bv.iter_mut().enumerate() {
                    *v = load_b::<W>(b.add(p * t.panel_stride), parity, hi_mask);
                }
                for (r, row) in acc.iter_mut().enumerate() {
                    let av = _mm512_set1_ps((a.add(r * t.a_row) as *const f32).read_unaligned());
                    for (panel, bp) in row.iter_mut().zip(&bv) {
                        panel[0] = _mm512_fmadd_ps(av, bp[0], panel[0]);
                        panel[1] = _mm512_fmadd_ps(av, bp[1], panel[1]);
                    }
                }
                a = a.add(t.a_unit);
            }
            b = b.add(pair_bytes);
        }
        finish::<R, P>(t, &acc);
    }
}

/// The 32 weights of row `2 * pair + parity` of a panel, as two f32 vectors.
///
/// # Safety
/// `b` must point at a K pair of a weight panel stored as `W`.
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,f16c,fma")]
#[inline]
unsafe fn load_b<const W: u8>(b: *const u8, parity: usize, hi_mask: __m512i) -> [__m512; 2] {
    // SAFETY: the pair holds 2 x 32 weights (Tile's contract).
    unsafe {
        match W {
            W_F32 => {
                let p = (b as *const f32).add(parity * NR);
                [_mm512_loadu_ps(p), _mm512_loadu_ps(p.add(16))]
            }
            W_BF16 => {
                let p = b as *const __m512i;
                let (v0, v1) = (_mm512_loadu_si512(p), _mm512_loadu_si512(p.add(1)));
                if parity == 0 {
                    [
                        _mm512_castsi512_ps(_mm512_slli_epi32::<16>(v0)),
                        _mm512_castsi512_ps(_mm512_slli_epi32::<16>(v1)),
                    ]
                } else {
                    [
                        _mm512_castsi512_ps(_mm512_and_si512(v0, hi_mask)),
                        _mm512_castsi512_ps(_mm512_and_si512(v1, hi_mask)),
                    ]
                }
            }
            _ => unreachable!("unknown weight selector {W}"),
        }
    }
}

/// The bf16 x bf16 microkernel (`vdpbf16ps`), `R` rows by `P` panels: A packed as bf16 pairs.
///
/// # Safety
/// See [`super::tile::Microkernel`]; the CPU must support AVX-512 F/BW and `avx512_bf16`.
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,avx512bf16,f16c,fma")]
pub(crate) unsafe fn kernel_dpbf16<const R: usize, const P: usize>(t: &Tile) {
    let a = t.a;
    let pairs = t.kb / 2;
    // SAFETY: as in `kernel`, with A holding R rows of kb bf16 (read as kb / 2 pairs, 4-byte
    // units).
    unsafe {
        let mut acc = start::<R, P>(t);
        prefetch_c(t);
        let mut b = t.b;
        let mut ahead = Ahead::new(t, 128);
        for kp in 0..pairs {
            let mut bv: [[__m512bh; 2]; P] = std::mem::zeroed();
            for (p, v) in bv.iter_mut().enumerate() {
                prefetch_b(ahead.at.wrapping_add(p * t.panel_stride), 128);
                let src = b.add(p * t.panel_stride) as *const __m512i;
                *v = [
                    std::mem::transmute::<__m512i, __m512bh>(_mm512_loadu_si512(src)),
                    std::mem::transmute::<__m512i, __m512bh>(_mm512_loadu_si512(src.add(1))),
                ];
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let unit = a.add(kp * t.a_unit + r * t.a_row) as *const i32;
                let av: __m512bh = std::mem::transmute(_mm512_set1_epi32(unit.read_unaligned()));
                for (panel, bp) in row.iter_mut().zip(&bv) {
                    panel[0] = _mm512_dpbf16_ps(panel[0], av, bp[0]);
                    panel[1] = _mm512_dpbf16_ps(panel[1], av, bp[1]);
                }
            }
            ahead.step();
            b = b.add(128);
        }
        finish::<R, P>(t, &acc);
    }
}

/// How far ahead of the K pair being multiplied the weights are prefetched (16 measured a few
/// percent faster than 6 for weight slices streamed from L2).
const PREFETCH_PAIRS: usize = 16;

/// The weight pair to prefetch: `PREFETCH_PAIRS` ahead of the one being multiplied, wrapping
/// around to the start of the slice near its end, which is where the next row tile of the same
/// panels starts (the slice has left L1 by then).
struct Ahead {
    at: *const u8,
    start: *const u8,
    end: *const u8,
    pair_bytes: usize,
}

impl Ahead {
    fn new(t: &Tile, pair_bytes: usize) -> Self {
        let pairs = t.kb / 2;
        let start = t.b;
        Ahead {
            at: start.wrapping_add((PREFETCH_PAIRS % pairs.max(1)) * pair_bytes),
            start,
            end: start.wrapping_add(pairs * pair_bytes),
            pair_bytes,
        }
    }

    #[inline]
    fn step(&mut self) {
        self.at = self.at.wrapping_add(self.pair_bytes);
        if self.at >= self.end {
            self.at = self.start;
        }
    }
}

/// Prefetches the `pair_bytes` weights at `b` (prefetches never fault).
#[target_feature(enable = "avx512f")]
#[inline]
fn prefetch_b(b: *const u8, pair_bytes: usize) {
    for line in (0..pair_bytes).step_by(64) {
        _mm_prefetch::<_MM_HINT_T0>(b.wrapping_add(line) as *const i8);
    }
}

/// On the last K block, prefetches the tile's rows of C (written by the epilogue), so those
/// stores do not wait for their lines at the end of the tile.
#[inline]
fn prefetch_c(t: &Tile) {
    if !t.last {
        return;
    }
    for r in 0..t.rows {
        let row = t.epi.c.wrapping_add(r * t.epi.ldc) as *const i8;
        for col in (0..t.cols).step_by(16) {
            // SAFETY: a prefetch never faults; (r, col) lies inside the tile's part of C anyway.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(row.wrapping_add(col * 4)) };
        }
    }
}

/// The accumulators a tile starts from: zero, or the ones parked by the previous K block.
///
/// # Safety
/// With `t.load_acc`, `t.acc` must hold R x P * NR f32.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn start<const R: usize, const P: usize>(t: &Tile) -> Acc<R, P> {
    let mut acc = [[[_mm512_setzero_ps(); 2]; P]; R];
    if t.load_acc {
        for (r, row) in acc.iter_mut().enumerate() {
            for (p, panel) in row.iter_mut().enumerate() {
                for (c, v) in panel.iter_mut().enumerate() {
                    // SAFETY: inside the R x P * NR scratch tile.
                    *v = unsafe { _mm512_loadu_ps(t.acc.add((r * P + p) * NR + c * 16)) };
                }
            }
        }
    }
    acc
}

/// Parks the accumulators (not the last K block) or applies the epilogue and writes C.
///
/// # Safety
/// Tile's contract.
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,fma")]
unsafe fn finish<const R: usize, const P: usize>(t: &Tile, acc: &Acc<R, P>) {
    // SAFETY: stores stay inside the scratch tile; C, residual and per-column vectors are only
    // touched through masks limited to the tile's valid rows and columns.
    unsafe {
        if !t.last {
            for (r, row) in acc.iter().enumerate() {
                for (p, panel) in row.iter().enumerate() {
                    for (c, v) in panel.iter().enumerate() {
                        _mm512_storeu_ps(t.acc.add((r * P + p) * NR + c * 16), *v);
                    }
                }
            }
            return;
        }
        let e = &t.epi;
        for p in 0..P {
            for c in 0..2 {
                let col = p * NR + c * 16;
                let mask = col_mask(t.cols.saturating_sub(col));
                if mask == 0 {
                    continue;
                }
                let column = |v: *const f32, default: f32| {
                    if v.is_null() {
                        _mm512_set1_ps(default)
                    } else {
                        _mm512_maskz_loadu_ps(mask, v.add(col))
                    }
                };
                let bias = column(e.bias, 0.0);
                let scale = column(e.scale, 1.0);
                let shift = column(e.shift, 0.0);
                for (r, row) in acc.iter().enumerate().take(t.rows) {
                    let mut v = activate(e.act, _mm512_add_ps(row[p][c], bias));
                    v = _mm512_fmadd_ps(v, scale, shift);
                    if !e.res.is_null() {
                        let res = _mm512_maskz_loadu_ps(mask, e.res.add(r * e.res_ld + col));
                        v = _mm512_add_ps(res, v);
                    }
                    let dst = e.c.add(r * e.ldc + col);
                    if mask == 0xFFFF {
                        _mm512_storeu_ps(dst, v);
                    } else {
                        _mm512_mask_storeu_ps(dst, mask, v);
                    }
                }
            }
        }
    }
}

/// The mask of the first `cols` (clamped to 16) lanes.
fn col_mask(cols: usize) -> __mmask16 {
    if cols >= 16 {
        0xFFFF
    } else {
        ((1u32 << cols) - 1) as __mmask16
    }
}

/// The activation on 16 lanes.
#[target_feature(enable = "avx512f,avx512dq,fma")]
#[inline]
pub(super) fn activate(act: Activation, x: __m512) -> __m512 {
    match act {
        Activation::None => x,
        Activation::Relu => _mm512_max_ps(x, _mm512_setzero_ps()),
        Activation::Silu => _mm512_mul_ps(x, sigmoid(x)),
        Activation::GeluTanh => {
            let x3 = _mm512_mul_ps(_mm512_mul_ps(x, x), x);
            let u = _mm512_fmadd_ps(_mm512_set1_ps(GELU_A), x3, x);
            _mm512_mul_ps(x, sigmoid(_mm512_mul_ps(_mm512_set1_ps(GELU_2C), u)))
        }
    }
}

/// `1 / (1 + exp(-x))` on 16 lanes.
#[target_feature(enable = "avx512f,avx512dq,fma")]
#[inline]
fn sigmoid(x: __m512) -> __m512 {
    let one = _mm512_set1_ps(1.0);
    _mm512_div_ps(
        one,
        _mm512_add_ps(one, exp(_mm512_sub_ps(_mm512_setzero_ps(), x))),
    )
}

/// `exp(x)` on 16 lanes (relative error about 2 ulp); overflows to +inf above ~88.7 and
/// underflows to 0 below ~-103 (inputs are clamped to [-110, 110] so the reduction stays exact).
#[target_feature(enable = "avx512f,avx512dq,fma")]
#[inline]
fn exp(x: __m512) -> __m512 {
    let x = _mm512_min_ps(
        _mm512_max_ps(x, _mm512_set1_ps(-110.0)),
        _mm512_set1_ps(110.0),
    );
    let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
        _mm512_mul_ps(x, _mm512_set1_ps(std::f32::consts::LOG2_E)),
    );
    let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693_145_75), x);
    let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(1.428_606_8e-6), r);
    let mut p = _mm512_set1_ps(1.0 / 720.0);
    for coeff in [1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
        p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(coeff));
    }
    _mm512_scalef_ps(p, n)
}

/// Converts a row of f32 to bf16 (round to nearest even), for packing A.
///
/// # Safety
/// The CPU must support `avx512_bf16`; `dst` must be at least as long as `src`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512bf16")]
pub(crate) unsafe fn f32_to_bf16_row(src: &[f32], dst: &mut [u16]) {
    assert!(dst.len() >= src.len());
    let mut i = 0;
    while i < src.len() {
        let n = (src.len() - i).min(16);
        let mask = col_mask(n);
        // SAFETY: full chunks stay within `src[i..i + 16]` / `dst[i..i + 16]`, the masks keep
        // the tail's loads and stores within `src[i..i + n]` and `dst[i..i + n]`.
        unsafe {
            let (from, to) = (src.as_ptr().add(i), dst.as_mut_ptr().add(i));
            if n == 16 {
                let h: __m256i = std::mem::transmute(_mm512_cvtneps_pbh(_mm512_loadu_ps(from)));
                _mm256_storeu_si256(to as *mut __m256i, h);
            } else {
                let v = _mm512_maskz_loadu_ps(mask, from);
                let h: __m256i = std::mem::transmute(_mm512_cvtneps_pbh(v));
                _mm256_mask_storeu_epi16(to as *mut i16, mask, h);
            }
        }
        i += n;
    }
}
