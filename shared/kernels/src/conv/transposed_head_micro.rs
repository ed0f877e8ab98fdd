//! Microkernels of [`super::TransposedArgmaxHead`]: 16 voxels on the vector lanes, one
//! accumulator per class, so the argmax over classes is a lane-wise compare-and-select and no
//! logit ever leaves the registers.
//!
//! Each kernel accumulates, per lane, the products of the reduction steps in increasing order
//! starting from zero, adds the bias, and keeps the first maximum (a NaN wins over every
//! number, its first occurrence): per lane exactly the arithmetic of the matching
//! [`super::ArgmaxHead`] microkernel (`f32_scalar` / `f32_avx2` / `f32_avx512` /
//! `bf16_scalar` / `bf16_avx512`), so both heads give the same labels bit for bit.

use crate::Isa;

/// Voxels per block (one zmm of f32 lanes).
pub(crate) const LANES: usize = 16;
/// The most classes one register chunk holds.
const MAX_CHUNK: usize = 24;
/// Class storage is padded to a multiple of this (the chunk widths are multiples of it).
pub(crate) const CLASS_ALIGN: usize = 4;

/// One block of 16 voxels against the weights of one child offset.
pub(crate) struct HeadArgs<E> {
    /// Features of the block, `[steps][LANES]` (f32, or bf16 channel pairs in `u32` words).
    pub feat: *const E,
    /// Reduction steps (channels, or channel pairs).
    pub steps: usize,
    /// The child's weights, `[steps][padded_classes]`.
    pub weights: *const E,
    /// Classes to label (`1 ..= 256`).
    pub classes: usize,
    /// Row stride of `weights`: `classes` rounded up to [`CLASS_ALIGN`].
    pub padded_classes: usize,
    /// Bias of every class.
    pub bias: *const f32,
}

/// A head microkernel: the labels of the block's 16 lanes.
pub(crate) type HeadKernel<E> = unsafe fn(&HeadArgs<E>) -> [u8; LANES];

/// The f32 head kernel for `isa`.
pub(crate) fn f32_head_kernel(isa: Isa) -> HeadKernel<f32> {
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 | Isa::Avx512Bf16 => x86::f32_avx512,
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => x86::f32_avx2,
        _ => f32_scalar,
    }
}

/// The bf16-pair head kernel for `isa` (portable below AVX-512 BF16).
pub(crate) fn bf16_head_kernel(isa: Isa) -> HeadKernel<u32> {
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512Bf16 => x86::bf16_avx512,
        _ => bf16_scalar,
    }
}

/// First-maximum update of one lane: `value` replaces `best` when it is larger, or when it is
/// a NaN and `best` is not.
#[inline(always)]
fn update(best: &mut f32, index: &mut u8, value: f32, class: usize) {
    if value > *best || (value.is_nan() && !best.is_nan()) {
        *best = value;
        *index = class as u8;
    }
}

/// The portable kernel body: `step(acc, x, w)` is one lane's multiply-add of a step.
///
/// # Safety
/// `a.feat` must hold `steps * LANES` elements, `a.weights` `steps * padded_classes`, `a.bias`
/// `classes` floats, with `classes <= 256`.
#[inline(always)]
unsafe fn portable<E: Copy>(a: &HeadArgs<E>, step: impl Fn(f32, E, E) -> f32) -> [u8; LANES] {
    let mut best = [f32::NEG_INFINITY; LANES];
    let mut index = [0_u8; LANES];
    let mut acc = [[0.0_f32; LANES]; MAX_CHUNK];
    for c0 in (0..a.classes).step_by(MAX_CHUNK) {
        let n = MAX_CHUNK.min(a.classes - c0);
        for row in acc.iter_mut().take(n) {
            *row = [0.0; LANES];
        }
        for s in 0..a.steps {
            // SAFETY: step `s` of the block and classes `c0 .. c0 + n` of the step's weights
            // are inside the buffers (caller's contract).
            let (x, w) = unsafe {
                (
                    std::slice::from_raw_parts(a.feat.add(s * LANES), LANES),
                    std::slice::from_raw_parts(a.weights.add(s * a.padded_classes + c0), n),
                )
            };
            for (row, &w) in acc.iter_mut().zip(w) {
                for (value, &x) in row.iter_mut().zip(x) {
                    *value = step(*value, x, w);
                }
            }
        }
        for (j, row) in acc.iter().enumerate().take(n) {
            // SAFETY: `c0 + j < classes`.
            let bias = unsafe { *a.bias.add(c0 + j) };
            for lane in 0..LANES {
                update(&mut best[lane], &mut index[lane], row[lane] + bias, c0 + j);
            }
        }
    }
    index
}

/// The two bf16 values of a pair word, widened to f32 (exact).
#[inline(always)]
fn bf16_pair(word: u32) -> (f32, f32) {
    (
        f32::from_bits(word << 16),
        f32::from_bits(word & 0xffff_0000),
    )
}

/// Portable f32 kernel (unfused multiply-add, as `f32_scalar`).
///
/// # Safety
/// See [`portable`].
unsafe fn f32_scalar(a: &HeadArgs<f32>) -> [u8; LANES] {
    // SAFETY: forwarded contract.
    unsafe { portable(a, |acc, x, w| acc + x * w) }
}

/// Portable bf16-pair kernel (as `bf16_scalar`).
///
/// # Safety
/// See [`portable`].
unsafe fn bf16_scalar(a: &HeadArgs<u32>) -> [u8; LANES] {
    // SAFETY: forwarded contract.
    unsafe {
        portable(a, |acc, x, w| {
            let ((x_lo, x_hi), (w_lo, w_hi)) = (bf16_pair(x), bf16_pair(w));
            acc + (x_lo * w_lo + x_hi * w_hi)
        })
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{CLASS_ALIGN, HeadArgs, LANES, MAX_CHUNK};
    use std::arch::x86_64::*;

    /// AVX2 + FMA f32 kernel: the block as two halves of 8 lanes, each over the classes in
    /// chunks of at most [`AVX2_CHUNK`] accumulators (one FMA per class and step, the weight
    /// broadcast from memory), the same arithmetic per lane as `portable` with a fused
    /// multiply-add.
    ///
    /// # Safety
    /// See [`super::portable`]; the CPU must support AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn f32_avx2(a: &HeadArgs<f32>) -> [u8; LANES] {
        let mut labels = [0_u8; LANES];
        for half in 0..2 {
            let mut best = _mm256_set1_ps(f32::NEG_INFINITY);
            let mut index = _mm256_setzero_si256();
            let mut c0 = 0;
            while c0 < a.classes {
                let left = (a.classes - c0).div_ceil(CLASS_ALIGN) * CLASS_ALIGN;
                // SAFETY: each chunk reads classes below `c0 + W <= padded_classes` and lanes
                // `8 * half .. 8 * half + 8` of the block's steps.
                unsafe {
                    match left.min(AVX2_CHUNK) {
                        4 => f32_avx2_chunk::<4>(a, half, c0, &mut best, &mut index),
                        8 => f32_avx2_chunk::<8>(a, half, c0, &mut best, &mut index),
                        _ => f32_avx2_chunk::<12>(a, half, c0, &mut best, &mut index),
                    }
                }
                c0 += AVX2_CHUNK;
            }
            let mut lanes = [0_i32; 8];
            // SAFETY: 32 bytes are stored into the 8 x i32 array.
            unsafe { _mm256_storeu_si256(lanes.as_mut_ptr().cast(), index) };
            for (label, &class) in labels[half * 8..half * 8 + 8].iter_mut().zip(&lanes) {
                *label = class as u8;
            }
        }
        labels
    }

    /// Accumulators per class chunk of the AVX2 kernel (12 of the 16 ymm registers).
    const AVX2_CHUNK: usize = 12;

    /// `W` classes from `c0`, lanes `8 * half ..`, of the AVX2 kernel, folded into the running
    /// first maximum in class order.
    ///
    /// # Safety
    /// See [`super::portable`], with `c0 + W <= padded_classes`; the CPU must support AVX2 and
    /// FMA.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn f32_avx2_chunk<const W: usize>(
        a: &HeadArgs<f32>,
        half: usize,
        c0: usize,
        best: &mut __m256,
        index: &mut __m256i,
    ) {
        let mut acc = [_mm256_setzero_ps(); W];
        // SAFETY: the block's steps and the chunk's weights are inside the buffers.
        unsafe {
            for s in 0..a.steps {
                let x = _mm256_loadu_ps(a.feat.add(s * LANES + half * 8));
                let w = a.weights.add(s * a.padded_classes + c0);
                for (j, acc) in acc.iter_mut().enumerate() {
                    *acc = _mm256_fmadd_ps(x, _mm256_set1_ps(*w.add(j)), *acc);
                }
            }
            for (j, acc) in acc.iter().enumerate() {
                let class = c0 + j;
                if class >= a.classes {
                    break;
                }
                let value = _mm256_add_ps(*acc, _mm256_set1_ps(*a.bias.add(class)));
                // `update`'s rule: take a larger value, or a NaN over a number.
                let ordered = _mm256_cmp_ps::<_CMP_ORD_Q>(*best, *best);
                let take = _mm256_and_ps(ordered, _mm256_cmp_ps::<_CMP_NLE_UQ>(value, *best));
                *best = _mm256_blendv_ps(*best, value, take);
                *index = _mm256_castps_si256(_mm256_blendv_ps(
                    _mm256_castsi256_ps(*index),
                    _mm256_castsi256_ps(_mm256_set1_epi32(class as i32)),
                    take,
                ));
            }
        }
    }

    /// Runs `chunk::<W>` over the classes in register chunks of at most [`MAX_CHUNK`], carrying
    /// the running maximum and its class index across chunks.
    macro_rules! chunked {
        ($a:expr, $chunk:ident) => {{
            let a = $a;
            let mut best = _mm512_set1_ps(f32::NEG_INFINITY);
            let mut index = _mm512_setzero_si512();
            let mut c0 = 0;
            while c0 < a.classes {
                let left = (a.classes - c0).div_ceil(CLASS_ALIGN) * CLASS_ALIGN;
                // SAFETY: each chunk reads classes below `c0 + W <= padded_classes`.
                unsafe {
                    match left.min(MAX_CHUNK) {
                        4 => $chunk::<4>(a, c0, &mut best, &mut index),
                        8 => $chunk::<8>(a, c0, &mut best, &mut index),
                        12 => $chunk::<12>(a, c0, &mut best, &mut index),
                        16 => $chunk::<16>(a, c0, &mut best, &mut index),
                        20 => $chunk::<20>(a, c0, &mut best, &mut index),
                        _ => $chunk::<24>(a, c0, &mut best, &mut index),
                    }
                }
                c0 += MAX_CHUNK;
            }
            let mut labels = [0_u8; LANES];
            // SAFETY: 16 bytes are stored into the 16-byte array.
            unsafe { _mm_storeu_si128(labels.as_mut_ptr().cast(), _mm512_cvtepi32_epi8(index)) };
            labels
        }};
    }

    /// The first maximum of two candidates, `a` holding lower class indices than `b`: `b`
    /// where it is larger or a NaN, unless `a` is a NaN already (ties stay with `a`). This is
    /// associative, so a tree of it equals the sequential scan.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn first_max(a: (__m512, __m512i), b: (__m512, __m512i)) -> (__m512, __m512i) {
        let ordered = _mm512_cmp_ps_mask::<_CMP_ORD_Q>(a.0, a.0);
        let take = _mm512_mask_cmp_ps_mask::<_CMP_NLE_UQ>(ordered, b.0, a.0);
        (
            _mm512_mask_mov_ps(a.0, take, b.0),
            _mm512_mask_mov_epi32(a.1, take, b.1),
        )
    }

    /// Adds the bias to the chunk's accumulators and folds them into the running first
    /// maximum, lane by lane: four scans of [`first_max`] (the chunk's quarters, interleaved,
    /// so their dependency chains overlap) joined in class order. Classes at or beyond
    /// `a.classes` are skipped.
    ///
    /// # Safety
    /// The CPU must support AVX-512F; `a.bias` must hold `a.classes` floats.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn fold<const W: usize, E>(
        a: &HeadArgs<E>,
        c0: usize,
        acc: &[__m512; W],
        best: &mut __m512,
        index: &mut __m512i,
    ) {
        let candidate = |j: usize| {
            let class = c0 + j;
            // SAFETY: only called for `class < classes`.
            let bias = _mm512_set1_ps(unsafe { *a.bias.add(class) });
            (_mm512_add_ps(acc[j], bias), _mm512_set1_epi32(class as i32))
        };
        let none = (_mm512_set1_ps(f32::NEG_INFINITY), _mm512_setzero_si512());
        let mut scans = [none; 4];
        let quarter = W / CLASS_ALIGN;
        for j in 0..quarter {
            for (q, scan) in scans.iter_mut().enumerate() {
                if c0 + q * quarter + j < a.classes {
                    *scan = first_max(*scan, candidate(q * quarter + j));
                }
            }
        }
        let [s0, s1, s2, s3] = scans;
        let chunk = first_max(first_max(s0, s1), first_max(s2, s3));
        (*best, *index) = first_max((*best, *index), chunk);
    }

    /// `W` classes from `c0` of the f32 kernel.
    ///
    /// # Safety
    /// See [`super::portable`], with `c0 + W <= padded_classes`; the CPU must support AVX-512F.
    #[target_feature(enable = "avx512f")]
    unsafe fn f32_chunk<const W: usize>(
        a: &HeadArgs<f32>,
        c0: usize,
        best: &mut __m512,
        index: &mut __m512i,
    ) {
        let mut acc = [_mm512_setzero_ps(); W];
        // SAFETY: the block's steps and the chunk's weights are inside the buffers.
        unsafe {
            for s in 0..a.steps {
                let x = _mm512_loadu_ps(a.feat.add(s * LANES));
                let w = a.weights.add(s * a.padded_classes + c0);
                for (j, acc) in acc.iter_mut().enumerate() {
                    *acc = _mm512_fmadd_ps(x, _mm512_set1_ps(*w.add(j)), *acc);
                }
            }
            fold(a, c0, &acc, best, index);
        }
    }

    /// AVX-512 f32 kernel: one FMA per class and step, the weight broadcast from memory.
    ///
    /// # Safety
    /// See [`super::portable`]; the CPU must support AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn f32_avx512(a: &HeadArgs<f32>) -> [u8; LANES] {
        chunked!(a, f32_chunk)
    }

    /// `W` classes from `c0` of the bf16 kernel.
    ///
    /// # Safety
    /// See [`super::portable`], with `c0 + W <= padded_classes`; the CPU must support AVX-512F
    /// and AVX-512 BF16.
    #[target_feature(enable = "avx512f,avx512bf16")]
    unsafe fn bf16_chunk<const W: usize>(
        a: &HeadArgs<u32>,
        c0: usize,
        best: &mut __m512,
        index: &mut __m512i,
    ) {
        let mut acc = [_mm512_setzero_ps(); W];
        // SAFETY: as for `f32_chunk`; the casts reinterpret 16 x u32 as 32 x bf16, the
        // documented pair layout.
        unsafe {
            for s in 0..a.steps {
                let x: __m512bh =
                    std::mem::transmute(_mm512_loadu_si512(a.feat.add(s * LANES).cast()));
                let w = a.weights.add(s * a.padded_classes + c0);
                for (j, acc) in acc.iter_mut().enumerate() {
                    let wj: __m512bh = std::mem::transmute(_mm512_set1_epi32(*w.add(j) as i32));
                    *acc = _mm512_dpbf16_ps(*acc, x, wj);
                }
            }
            fold(a, c0, &acc, best, index);
        }
    }

    /// AVX-512 BF16 kernel: one `vdpbf16ps` per class and channel pair.
    ///
    /// # Safety
    /// See [`super::portable`]; the CPU must support AVX-512F and AVX-512 BF16.
    #[target_feature(enable = "avx512f,avx512bf16")]
    pub unsafe fn bf16_avx512(a: &HeadArgs<u32>) -> [u8; LANES] {
        chunked!(a, bf16_chunk)
    }
}
