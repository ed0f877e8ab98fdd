//! The decoder's last upsampler and label head fused per voxel (spec section 3.5-3.6): a
//! `ConvTranspose3d` (kernel = stride = 2, `Cin -> Cout`), GELU, the `1x1x1 Conv3d` head
//! (`Cout -> K`) and the argmax. Sixteen input voxels are processed at a time, one per f32
//! lane, through all eight children: the `Cin` inputs, the `Cout` child features and the running argmax stay in
//! registers, so neither the full-resolution features (2M voxels x `Cout`) nor the logits ever
//! reach memory. Weights are f32 for both runtime dtypes (the values stored in the file).
//!
//! Channel counts are compile-time constants of the kernel; [`UpsampleHead::new`] returns
//! `None` for the pairs it is not instantiated for, and the decoder then runs the generic
//! transposed-conv and head kernels.

use flowssc_kernels::Isa;
use rayon::prelude::*;

use super::simd::{LANES, gelu_tanh};

/// Children of a voxel (`2 x 2 x 2`).
const TAPS: usize = 8;

/// The fused last upsampler + argmax head, weights re-laid for the kernel.
pub(super) struct UpsampleHead {
    cin: usize,
    cout: usize,
    classes: usize,
    /// `[tap][Cin][Cout]`, tap = `dx * 4 + dy * 2 + dz`.
    up_weight: Vec<f32>,
    up_bias: Vec<f32>,
    /// `[K][Cout]`.
    head_weight: Vec<f32>,
    head_bias: Vec<f32>,
}

/// One run's shapes: the task's input voxels `[Xs][Y][Z][Cin]` and its output labels
/// `[2 Xs][2 Y][2 Z]`.
struct Task<'a> {
    input: &'a [f32],
    yz: [usize; 2],
    labels: &'a mut [u8],
}

impl UpsampleHead {
    /// From `ConvTranspose3d` weights `[Cin, Cout, 2, 2, 2]` + bias `[Cout]` and head weights
    /// `[K, Cout]` + bias `[K]` (PyTorch layouts); `None` when `(Cin, Cout)` has no kernel
    /// instantiation or `K` is not in `1..=256`.
    pub(super) fn new(
        cin: usize,
        cout: usize,
        up_weight: &[f32],
        up_bias: &[f32],
        head_weight: &[f32],
        head_bias: &[f32],
    ) -> Option<Self> {
        let classes = head_bias.len();
        let supported = matches!(
            (cin, cout),
            (8, 8) | (16, 16) | (16, 8) | (32, 16) | (64, 16)
        );
        if !supported
            || !(1..=256).contains(&classes)
            || up_weight.len() != cin * cout * TAPS
            || up_bias.len() != cout
            || head_weight.len() != classes * cout
        {
            return None;
        }
        let mut relaid = vec![0.0; cin * cout * TAPS];
        for c in 0..cin {
            for o in 0..cout {
                for tap in 0..TAPS {
                    relaid[(tap * cin + c) * cout + o] = up_weight[(c * cout + o) * TAPS + tap];
                }
            }
        }
        Some(UpsampleHead {
            cin,
            cout,
            classes,
            up_weight: relaid,
            up_bias: up_bias.to_vec(),
            head_weight: head_weight.to_vec(),
            head_bias: head_bias.to_vec(),
        })
    }

    /// Labels `[2X][2Y][2Z]` of the children of every voxel of `input` (`[X][Y][Z][Cin]` with
    /// `dims`), split over rayon by input x-planes (each voxel's labels depend on it alone).
    pub(super) fn forward(&self, isa: Isa, input: &[f32], dims: [usize; 3], labels: &mut [u8]) {
        let [x, y, z] = dims;
        let plane_in = y * z * self.cin;
        let plane_out = 4 * y * z;
        if x == 0 || plane_in == 0 {
            return;
        }
        // About 2048 input voxels per task.
        let planes = (2048 / (y * z)).clamp(1, x);
        input[..x * plane_in]
            .par_chunks(planes * plane_in)
            .zip(labels[..x * 2 * plane_out].par_chunks_mut(planes * 2 * plane_out))
            .for_each(|(input, labels)| {
                let task = Task {
                    input,
                    yz: [y, z],
                    labels,
                };
                match (self.cin, self.cout) {
                    (8, 8) => dispatch::<8, 8>(isa, self, task),
                    (16, 16) => dispatch::<16, 16>(isa, self, task),
                    (16, 8) => dispatch::<16, 8>(isa, self, task),
                    (32, 16) => dispatch::<32, 16>(isa, self, task),
                    (64, 16) => dispatch::<64, 16>(isa, self, task),
                    _ => unreachable!("new() accepts only the instantiated channel pairs"),
                }
            });
    }
}

/// [`run`] on the best instruction set (same bits on every path: see `simd.rs`).
fn dispatch<const CIN: usize, const COUT: usize>(isa: Isa, uh: &UpsampleHead, task: Task<'_>) {
    #[cfg(target_arch = "x86_64")]
    {
        match isa {
            Isa::Avx512 | Isa::Avx512Bf16 if isa.is_supported() => {
                // SAFETY: the CPU supports AVX-512 F (checked above).
                return unsafe { x86::run_avx512::<CIN, COUT>(uh, task) };
            }
            Isa::Avx2 if isa.is_supported() => {
                // SAFETY: the CPU supports AVX2 and FMA (checked above).
                return unsafe { x86_avx2::run_avx2::<CIN, COUT>(uh, task) };
            }
            _ => {}
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = isa;
    run::<CIN, COUT>(uh, task)
}

/// The kernel over one task's voxels, [`LANES`] at a time (the last group partial).
#[inline(always)]
fn run<const CIN: usize, const COUT: usize>(uh: &UpsampleHead, task: Task<'_>) {
    let [y, z] = task.yz;
    let (gy, gz) = (2 * y, 2 * z);
    let voxels = task.input.len() / CIN;
    let classes = uh.classes;
    let up_bias = &uh.up_bias[..COUT];
    for g0 in (0..voxels).step_by(LANES) {
        let lanes = LANES.min(voxels - g0);
        // Inputs channel-major (one voxel per lane) and each lane's first child's label index.
        let (xin, base) = load_group::<CIN>(task.input, task.yz, g0, lanes);
        for tap in 0..TAPS {
            let w = &uh.up_weight[tap * CIN * COUT..(tap + 1) * CIN * COUT];
            let mut feat = [[0.0f32; LANES]; COUT];
            for (f, &b) in feat.iter_mut().zip(up_bias) {
                *f = [b; LANES];
            }
            for (c, x) in xin.iter().enumerate() {
                for (o, f) in feat.iter_mut().enumerate() {
                    let wv = w[c * COUT + o];
                    for l in 0..LANES {
                        f[l] = wv.mul_add(x[l], f[l]);
                    }
                }
            }
            for f in feat.iter_mut() {
                for v in f.iter_mut() {
                    *v = gelu_tanh(*v);
                }
            }
            let label = argmax::<COUT>(&feat, &uh.head_weight, &uh.head_bias, classes);
            let (dx, dy, dz) = (tap / 4, (tap / 2) % 2, tap % 2);
            let offset = (dx * gy + dy) * gz + dz;
            for l in 0..lanes {
                task.labels[base[l] + offset] = label[l] as u8;
            }
        }
    }
}

/// The inputs of voxels `g0 .. g0 + lanes` channel-major (one voxel per lane, zeros past
/// `lanes`) and each lane's first child's index in the task's labels.
#[inline(always)]
fn load_group<const CIN: usize>(
    input: &[f32],
    [y, z]: [usize; 2],
    g0: usize,
    lanes: usize,
) -> ([[f32; LANES]; CIN], [usize; LANES]) {
    let mut xin = [[0.0f32; LANES]; CIN];
    let mut base = [0usize; LANES];
    let (mut i, mut j, mut k) = (g0 / (y * z), (g0 / z) % y, g0 % z);
    for l in 0..lanes {
        let row = &input[(g0 + l) * CIN..(g0 + l + 1) * CIN];
        for (c, &v) in row.iter().enumerate() {
            xin[c][l] = v;
        }
        base[l] = (4 * i * y + 2 * j) * 2 * z + 2 * k;
        k += 1;
        if k == z {
            (j, k) = (j + 1, 0);
            if j == y {
                (i, j) = (i + 1, 0);
            }
        }
    }
    (xin, base)
}

/// Per lane, the first class with the largest logit `bias[k] + sum_o w[k][o] feat[o]`, as f32
/// (ties to the lowest class; a NaN logit never wins, where `torch.argmax` would pick it: only
/// NaN features, which finite inputs and weights do not produce, can tell the two apart).
/// Four classes at a time, so the four FMA chains overlap.
#[inline(always)]
fn argmax<const COUT: usize>(
    feat: &[[f32; LANES]; COUT],
    weight: &[f32],
    bias: &[f32],
    classes: usize,
) -> [f32; LANES] {
    let mut best = [f32::NEG_INFINITY; LANES];
    let mut arg = [0.0f32; LANES];
    let mut update = |logit: &[f32; LANES], k: usize| {
        for l in 0..LANES {
            let wins = logit[l] > best[l];
            arg[l] = if wins { k as f32 } else { arg[l] };
            best[l] = if wins { logit[l] } else { best[l] };
        }
    };
    let mut k = 0;
    while k + 4 <= classes {
        let mut logits = [[0.0f32; LANES]; 4];
        for (j, lg) in logits.iter_mut().enumerate() {
            *lg = [bias[k + j]; LANES];
        }
        for (o, f) in feat.iter().enumerate() {
            for (j, lg) in logits.iter_mut().enumerate() {
                let wv = weight[(k + j) * COUT + o];
                for l in 0..LANES {
                    lg[l] = wv.mul_add(f[l], lg[l]);
                }
            }
        }
        for (j, lg) in logits.iter().enumerate() {
            update(lg, k + j);
        }
        k += 4;
    }
    while k < classes {
        let mut lg = [bias[k]; LANES];
        for (o, f) in feat.iter().enumerate() {
            let wv = weight[k * COUT + o];
            for l in 0..LANES {
                lg[l] = wv.mul_add(f[l], lg[l]);
            }
        }
        update(&lg, k);
        k += 1;
    }
    arg
}

/// The head's weight rows of classes `k .. k + N` (`[K][COUT]` weights) as fixed-size
/// arrays, so that the loops over the features unroll without bounds checks.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn head_rows<const COUT: usize, const N: usize>(weight: &[f32], k: usize) -> [&[f32; COUT]; N] {
    std::array::from_fn(|j| {
        weight[(k + j) * COUT..][..COUT]
            .try_into()
            .expect("COUT weights per class")
    })
}

/// Where the children `dz = 0, 1` of one `(dx, dy)` pair of a group of voxels go.
#[cfg(target_arch = "x86_64")]
struct ChildLabels<'a> {
    /// Each lane's first child's index in the task's labels.
    base: &'a [usize; LANES],
    /// Valid lanes of the group.
    lanes: usize,
    /// The pair's offset from a lane's first child.
    offset: usize,
    /// The z-rows hold whole groups (`Z % 16 == 0`): the group's 32 children are consecutive.
    whole_rows: bool,
}

/// Stores the labels of the children `dz = 0` (`even`) and `dz = 1` (`odd`) of a group's
/// sixteen voxels (one byte per lane): interleaved in one 32-byte store when the rows hold
/// whole groups, byte by byte otherwise. SSE2 only (every x86_64).
#[cfg(target_arch = "x86_64")]
fn store_pair(
    labels: &mut [u8],
    at: &ChildLabels<'_>,
    [even, odd]: [std::arch::x86_64::__m128i; 2],
) {
    use std::arch::x86_64::*;
    let first = at.base[0] + at.offset;
    if at.whole_rows {
        let out = &mut labels[first..first + 2 * LANES];
        // SAFETY: `out` is 32 bytes (the slice above is bounds-checked); SSE2 is part of x86_64.
        unsafe {
            let ptr = out.as_mut_ptr().cast::<__m128i>();
            _mm_storeu_si128(ptr, _mm_unpacklo_epi8(even, odd));
            _mm_storeu_si128(ptr.add(1), _mm_unpackhi_epi8(even, odd));
        }
    } else {
        let mut bytes = [[0u8; LANES]; 2];
        // SAFETY: each row of `bytes` is 16 bytes; SSE2 is part of x86_64.
        unsafe {
            _mm_storeu_si128(bytes[0].as_mut_ptr().cast(), even);
            _mm_storeu_si128(bytes[1].as_mut_ptr().cast(), odd);
        }
        for (dz, row) in bytes.iter().enumerate() {
            for l in 0..at.lanes {
                labels[at.base[l] + at.offset + dz] = row[l];
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    //! The kernel in AVX-512 intrinsics: the same operations in the same order as the portable
    //! [`super::run`] (so the same bits), with the sixteen lanes in one register.

    use std::arch::x86_64::*;

    use super::{ChildLabels, LANES, TAPS, Task, UpsampleHead, head_rows, load_group, store_pair};

    /// `e^x` as [`crate::vae::simd`]'s `exp`, on 16 lanes (`scalef` is the exact `2^n` scaling).
    #[target_feature(enable = "avx512f")]
    fn exp(x: __m512) -> __m512 {
        use crate::vae::simd::{EXP_POLY as POLY, LN2_HI, LN2_LO};
        let x = _mm512_max_ps(
            _mm512_min_ps(x, _mm512_set1_ps(88.0)),
            _mm512_set1_ps(-87.0),
        );
        let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
            _mm512_mul_ps(x, _mm512_set1_ps(std::f32::consts::LOG2_E)),
        );
        let r = _mm512_fmadd_ps(n, _mm512_set1_ps(-LN2_HI), x);
        let r = _mm512_fmadd_ps(n, _mm512_set1_ps(-LN2_LO), r);
        let mut p = _mm512_set1_ps(POLY[0]);
        for &c in &POLY[1..] {
            p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(c));
        }
        let y = _mm512_fmadd_ps(
            p,
            _mm512_mul_ps(r, r),
            _mm512_add_ps(r, _mm512_set1_ps(1.0)),
        );
        _mm512_scalef_ps(y, n)
    }

    /// [`crate::vae::simd`]'s `gelu_tanh` on 16 lanes.
    #[target_feature(enable = "avx512f")]
    fn gelu(x: __m512) -> __m512 {
        const TWO_SQRT_2_OVER_PI: f32 = 2.0 * 0.797_884_6;
        let cubic = _mm512_fmadd_ps(
            _mm512_set1_ps(0.044_715),
            _mm512_mul_ps(x, x),
            _mm512_set1_ps(1.0),
        );
        let z = _mm512_mul_ps(_mm512_mul_ps(_mm512_set1_ps(TWO_SQRT_2_OVER_PI), x), cubic);
        let e = exp(_mm512_sub_ps(_mm512_setzero_ps(), z));
        _mm512_div_ps(x, _mm512_add_ps(_mm512_set1_ps(1.0), e))
    }

    /// The labels of one child (`tap`) of the sixteen voxels in `xin` as bytes: the
    /// transposed-conv features, GELU, and the head's argmax (classes four at a time, then one
    /// at a time, in the same order as [`super::argmax`]).
    #[target_feature(enable = "avx512f")]
    fn tap_labels<const CIN: usize, const COUT: usize>(
        uh: &UpsampleHead,
        xin: &[__m512; CIN],
        tap: usize,
    ) -> __m128i {
        let classes = uh.classes;
        let (hw, hb) = (&uh.head_weight[..classes * COUT], &uh.head_bias[..classes]);
        let w = &uh.up_weight[tap * CIN * COUT..(tap + 1) * CIN * COUT];
        let mut feat: [__m512; COUT] = std::array::from_fn(|o| _mm512_set1_ps(uh.up_bias[o]));
        for (c, x) in xin.iter().enumerate() {
            let wc = &w[c * COUT..(c + 1) * COUT];
            for (f, &wv) in feat.iter_mut().zip(wc) {
                *f = _mm512_fmadd_ps(_mm512_set1_ps(wv), *x, *f);
            }
        }
        for f in feat.iter_mut() {
            *f = gelu(*f);
        }
        let mut best = _mm512_set1_ps(f32::NEG_INFINITY);
        let mut arg = _mm512_setzero_ps();
        let mut update = |logit: __m512, k: usize| {
            let wins = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(logit, best);
            best = _mm512_mask_mov_ps(best, wins, logit);
            arg = _mm512_mask_mov_ps(arg, wins, _mm512_set1_ps(k as f32));
        };
        let mut k = 0;
        while k + 4 <= classes {
            let rows = head_rows::<COUT, 4>(hw, k);
            let mut logits: [__m512; 4] = std::array::from_fn(|j| _mm512_set1_ps(hb[k + j]));
            for (o, f) in feat.iter().enumerate() {
                for (lg, row) in logits.iter_mut().zip(rows) {
                    *lg = _mm512_fmadd_ps(_mm512_set1_ps(row[o]), *f, *lg);
                }
            }
            for (j, lg) in logits.into_iter().enumerate() {
                update(lg, k + j);
            }
            k += 4;
        }
        while k < classes {
            let [row] = head_rows::<COUT, 1>(hw, k);
            let mut lg = _mm512_set1_ps(hb[k]);
            for (f, &wv) in feat.iter().zip(row) {
                lg = _mm512_fmadd_ps(_mm512_set1_ps(wv), *f, lg);
            }
            update(lg, k);
            k += 1;
        }
        // Class indices are below 256, so the truncating narrow equals `as u8`.
        _mm512_cvtepi32_epi8(_mm512_cvttps_epi32(arg))
    }

    /// [`super::run`] with each `[f32; 16]` in a register.
    ///
    /// When a z-row holds a whole number of groups (`Z % 16 == 0`, the decoder's usual case),
    /// the sixteen voxels of a group are consecutive in z, so the children `dz = 0` and
    /// `dz = 1` of a `(dx, dy)` pair fill 32 consecutive labels: they are interleaved and
    /// stored at once instead of byte by byte.
    ///
    /// # Safety
    /// The CPU must support AVX-512 F.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn run_avx512<const CIN: usize, const COUT: usize>(
        uh: &UpsampleHead,
        task: Task<'_>,
    ) {
        let [y, z] = task.yz;
        let (gy, gz) = (2 * y, 2 * z);
        let voxels = task.input.len() / CIN;
        let whole_rows = z % LANES == 0;
        for g0 in (0..voxels).step_by(LANES) {
            let lanes = LANES.min(voxels - g0);
            let (xin, base) = load_group::<CIN>(task.input, task.yz, g0, lanes);
            // SAFETY: each row of `xin` is 16 f32.
            let xin: [__m512; CIN] =
                std::array::from_fn(|c| unsafe { _mm512_loadu_ps(xin[c].as_ptr()) });
            for pair in 0..TAPS / 2 {
                let (dx, dy) = (pair / 2, pair % 2);
                let offset = (dx * gy + dy) * gz;
                let even = tap_labels::<CIN, COUT>(uh, &xin, 2 * pair);
                let odd = tap_labels::<CIN, COUT>(uh, &xin, 2 * pair + 1);
                let children = ChildLabels {
                    base: &base,
                    lanes,
                    offset,
                    whole_rows,
                };
                store_pair(task.labels, &children, [even, odd]);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86_avx2 {
    //! The kernel in AVX2 + FMA intrinsics: the same operations in the same order as the
    //! portable [`super::run`] (so the same bits), the sixteen lanes as two halves of eight.

    use std::arch::x86_64::*;

    use super::{ChildLabels, LANES, TAPS, Task, UpsampleHead, head_rows, load_group, store_pair};

    /// `e^x` as [`crate::vae::simd`]'s `exp`, on 8 lanes (the `2^n` factor built exactly from
    /// its exponent bits, as there).
    #[target_feature(enable = "avx2,fma")]
    fn exp(x: __m256) -> __m256 {
        use crate::vae::simd::{EXP_POLY as POLY, LN2_HI, LN2_LO};
        let x = _mm256_max_ps(
            _mm256_min_ps(x, _mm256_set1_ps(88.0)),
            _mm256_set1_ps(-87.0),
        );
        let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
            _mm256_mul_ps(x, _mm256_set1_ps(std::f32::consts::LOG2_E)),
        );
        let r = _mm256_fmadd_ps(n, _mm256_set1_ps(-LN2_HI), x);
        let r = _mm256_fmadd_ps(n, _mm256_set1_ps(-LN2_LO), r);
        let mut p = _mm256_set1_ps(POLY[0]);
        for &c in &POLY[1..] {
            p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(c));
        }
        let y = _mm256_fmadd_ps(
            p,
            _mm256_mul_ps(r, r),
            _mm256_add_ps(r, _mm256_set1_ps(1.0)),
        );
        let pow2 = _mm256_slli_epi32::<23>(_mm256_add_epi32(
            _mm256_cvtps_epi32(n),
            _mm256_set1_epi32(127),
        ));
        _mm256_mul_ps(y, _mm256_castsi256_ps(pow2))
    }

    /// [`crate::vae::simd`]'s `gelu_tanh` on 8 lanes.
    #[target_feature(enable = "avx2,fma")]
    fn gelu(x: __m256) -> __m256 {
        const TWO_SQRT_2_OVER_PI: f32 = 2.0 * 0.797_884_6;
        let cubic = _mm256_fmadd_ps(
            _mm256_set1_ps(0.044_715),
            _mm256_mul_ps(x, x),
            _mm256_set1_ps(1.0),
        );
        let z = _mm256_mul_ps(_mm256_mul_ps(_mm256_set1_ps(TWO_SQRT_2_OVER_PI), x), cubic);
        let e = exp(_mm256_sub_ps(_mm256_setzero_ps(), z));
        _mm256_div_ps(x, _mm256_add_ps(_mm256_set1_ps(1.0), e))
    }

    /// Output channels per block of the transposed conv: eight accumulators, the input and
    /// the broadcast weight fit the sixteen ymm registers (all sixteen channels at once spilled
    /// on every FMA).
    const BLOCK: usize = 8;

    /// The labels (as i32) of one child (`tap`) of the eight voxels in `xin`: the
    /// transposed-conv features, GELU, and the head's argmax (classes four at a time, then one
    /// at a time), in the order of [`super::run`] and [`super::argmax`].
    ///
    /// `feat` is scratch for the `COUT` features (each channel's sum over the inputs in input
    /// order, as there).
    #[target_feature(enable = "avx2,fma")]
    fn tap_labels<const CIN: usize, const COUT: usize>(
        uh: &UpsampleHead,
        xin: &[__m256; CIN],
        tap: usize,
        feat: &mut [__m256; COUT],
    ) -> __m256i {
        let classes = uh.classes;
        let (hw, hb) = (&uh.head_weight[..classes * COUT], &uh.head_bias[..classes]);
        let w = &uh.up_weight[tap * CIN * COUT..(tap + 1) * CIN * COUT];
        for o0 in (0..COUT).step_by(BLOCK) {
            let mut acc: [__m256; BLOCK] =
                std::array::from_fn(|o| _mm256_set1_ps(uh.up_bias[o0 + o]));
            for (c, x) in xin.iter().enumerate() {
                let wc: &[f32; BLOCK] = w[c * COUT + o0..][..BLOCK].try_into().unwrap();
                for (a, &wv) in acc.iter_mut().zip(wc) {
                    *a = _mm256_fmadd_ps(_mm256_set1_ps(wv), *x, *a);
                }
            }
            for (f, a) in feat[o0..o0 + BLOCK].iter_mut().zip(acc) {
                *f = gelu(a);
            }
        }
        let mut best = _mm256_set1_ps(f32::NEG_INFINITY);
        let mut arg = _mm256_setzero_ps();
        let mut update = |logit: __m256, k: usize| {
            let wins = _mm256_cmp_ps::<_CMP_GT_OQ>(logit, best);
            best = _mm256_blendv_ps(best, logit, wins);
            arg = _mm256_blendv_ps(arg, _mm256_set1_ps(k as f32), wins);
        };
        let mut k = 0;
        while k + 4 <= classes {
            let rows = head_rows::<COUT, 4>(hw, k);
            let mut logits: [__m256; 4] = std::array::from_fn(|j| _mm256_set1_ps(hb[k + j]));
            for (o, f) in feat.iter().enumerate() {
                for (lg, row) in logits.iter_mut().zip(rows) {
                    *lg = _mm256_fmadd_ps(_mm256_set1_ps(row[o]), *f, *lg);
                }
            }
            for (j, lg) in logits.into_iter().enumerate() {
                update(lg, k + j);
            }
            k += 4;
        }
        while k < classes {
            let [row] = head_rows::<COUT, 1>(hw, k);
            let mut lg = _mm256_set1_ps(hb[k]);
            for (f, &wv) in feat.iter().zip(row) {
                lg = _mm256_fmadd_ps(_mm256_set1_ps(wv), *f, lg);
            }
            update(lg, k);
            k += 1;
        }
        _mm256_cvttps_epi32(arg)
    }

    /// Sixteen i32 labels (below 256) as sixteen bytes, in order.
    #[target_feature(enable = "avx2")]
    fn narrow(lo: __m256i, hi: __m256i) -> __m128i {
        // packs interleaves 128-bit lanes: [lo 0-3, hi 0-3 | lo 4-7, hi 4-7] -> reorder.
        let words = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packs_epi32(lo, hi));
        _mm_packus_epi16(
            _mm256_castsi256_si128(words),
            _mm256_extracti128_si256::<1>(words),
        )
    }

    /// [`super::run`] with each half of a `[f32; 16]` in a register.
    ///
    /// When a z-row holds a whole number of groups (`Z % 16 == 0`, the decoder's usual case),
    /// the children `dz = 0` and `dz = 1` of a `(dx, dy)` pair fill 32 consecutive labels:
    /// they are interleaved and stored at once, as on the AVX-512 path.
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn run_avx2<const CIN: usize, const COUT: usize>(
        uh: &UpsampleHead,
        task: Task<'_>,
    ) {
        let [y, z] = task.yz;
        let (gy, gz) = (2 * y, 2 * z);
        let voxels = task.input.len() / CIN;
        let whole_rows = z % LANES == 0;
        let mut feat = [_mm256_setzero_ps(); COUT];
        for g0 in (0..voxels).step_by(LANES) {
            let lanes = LANES.min(voxels - g0);
            let (xin, base) = load_group::<CIN>(task.input, task.yz, g0, lanes);
            let halves: [[__m256; CIN]; 2] = std::array::from_fn(|h| {
                std::array::from_fn(|c| {
                    // SAFETY: each row of `xin` is 16 f32; half h reads the 8 from 8 h.
                    unsafe { _mm256_loadu_ps(xin[c].as_ptr().add(8 * h)) }
                })
            });
            for pair in 0..TAPS / 2 {
                let (dx, dy) = (pair / 2, pair % 2);
                let offset = (dx * gy + dy) * gz;
                let [even, odd] = std::array::from_fn(|dz| {
                    let [lo, hi] = std::array::from_fn(|h| {
                        tap_labels::<CIN, COUT>(uh, &halves[h], 2 * pair + dz, &mut feat)
                    });
                    narrow(lo, hi)
                });
                let children = ChildLabels {
                    base: &base,
                    lanes,
                    offset,
                    whole_rows,
                };
                store_pair(task.labels, &children, [even, odd]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use flowssc_kernels::Isa;

    use super::{TAPS, UpsampleHead};

    /// Deterministic values in [-1, 1).
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
            })
            .collect()
    }

    /// f64 reference: per child, the logits of `head(gelu(convT(x)))`.
    fn reference_logits(
        (cin, cout, classes): (usize, usize, usize),
        w: (&[f32], &[f32], &[f32], &[f32]),
        x: &[f32],
        tap: usize,
    ) -> Vec<f64> {
        let (up_w, up_b, head_w, head_b) = w;
        let feat: Vec<f64> = (0..cout)
            .map(|o| {
                let a: f64 = f64::from(up_b[o])
                    + (0..cin)
                        .map(|c| f64::from(x[c]) * f64::from(up_w[(c * cout + o) * TAPS + tap]))
                        .sum::<f64>();
                let u = 0.797_884_560_802_865_4 * (a + 0.044_715 * a * a * a);
                0.5 * a * (1.0 + u.tanh())
            })
            .collect();
        (0..classes)
            .map(|k| {
                f64::from(head_b[k])
                    + (0..cout)
                        .map(|o| f64::from(head_w[k * cout + o]) * feat[o])
                        .sum::<f64>()
            })
            .collect()
    }

    #[test]
    fn labels_match_an_f64_reference_at_odd_shapes() {
        for (cin, cout) in [(8, 8), (16, 16), (16, 8), (32, 16), (64, 16)] {
            for classes in [1, 3, 4, 5, 20] {
                for dims in [[1, 1, 1], [2, 3, 5], [3, 4, 4], [1, 17, 1], [2, 5, 7]] {
                    let up_w = values(cin * cout * TAPS, 1);
                    let up_b = values(cout, 2);
                    let head_w = values(classes * cout, 3);
                    let head_b = values(classes, 4);
                    let uh = UpsampleHead::new(cin, cout, &up_w, &up_b, &head_w, &head_b)
                        .expect("an instantiated channel pair");
                    let [x, y, z] = dims;
                    let input: Vec<f32> =
                        values(x * y * z * cin, 5).iter().map(|v| 2.0 * v).collect();
                    for isa in Isa::ALL.into_iter().filter(|isa| isa.is_supported()) {
                        let mut labels = vec![255u8; 8 * x * y * z];
                        uh.forward(isa, &input, dims, &mut labels);
                        for v in 0..x * y * z {
                            let (i, j, k) = (v / (y * z), (v / z) % y, v % z);
                            for tap in 0..TAPS {
                                let (dx, dy, dz) = (tap / 4, (tap / 2) % 2, tap % 2);
                                let out = ((2 * i + dx) * 2 * y + 2 * j + dy) * 2 * z + 2 * k + dz;
                                let logits = reference_logits(
                                    (cin, cout, classes),
                                    (&up_w[..], &up_b[..], &head_w[..], &head_b[..]),
                                    &input[v * cin..(v + 1) * cin],
                                    tap,
                                );
                                let ours = usize::from(labels[out]);
                                let best = logits.iter().cloned().fold(f64::MIN, f64::max);
                                // Ours must be the maximum, up to f32 rounding of near-ties.
                                assert!(
                                    ours < classes && logits[ours] >= best - 1e-4,
                                    "{isa:?} {cin}->{cout}->{classes} {dims:?} voxel {v} tap \
                                     {tap}: label {ours}, logits {logits:?}"
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn every_instruction_set_gives_the_same_labels_and_unsupported_pairs_are_refused() {
        let (cin, cout, classes) = (16, 16, 20);
        let uh = UpsampleHead::new(
            cin,
            cout,
            &values(cin * cout * TAPS, 6),
            &values(cout, 7),
            &values(classes * cout, 8),
            &values(classes, 9),
        )
        .unwrap();
        // z = 16 and 32: whole groups per z-row (the paired store); z = 13: groups across rows.
        for dims in [[3, 9, 16], [2, 3, 32], [2, 5, 13]] {
            let input = values(dims.iter().product::<usize>() * cin, 10);
            let run = |isa: Isa| {
                let mut labels = vec![0u8; 8 * dims.iter().product::<usize>()];
                uh.forward(isa, &input, dims, &mut labels);
                labels
            };
            let want = run(Isa::Scalar);
            assert!(want.iter().any(|&l| l != want[0]), "several classes occur");
            for isa in Isa::ALL.into_iter().filter(|isa| isa.is_supported()) {
                assert_eq!(run(isa), want, "{isa:?} {dims:?}");
            }
        }
        assert!(
            UpsampleHead::new(12, 16, &[0.0; 12 * 16 * 8], &[0.0; 16], &[0.0; 16], &[0.0])
                .is_none()
        );
    }
}
