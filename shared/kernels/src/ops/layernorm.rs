//! LayerNorm over the last dimension of a `rows x dim` matrix, optionally with an affine
//! (`gamma`, `beta`) or fused with the AdaLN modulate of DiT (`* (1 + scale) + shift`).
//!
//! Numerics: the corrected two-pass algorithm (Chan, Golub and LeVeque). Pass 1 sums the row
//! for a first mean `m`; pass 2 sums the deviations `d = x - m` and their squares; then
//! `mean = m + sum(d) / n` and `var = sum(d^2) / n - (sum(d) / n)^2`. The deviations are nearly
//! exact (`x` and `m` are close), so the mean is accurate to about an ulp of itself even when it
//! is large against the spread, and the variance cannot cancel catastrophically as the one-pass
//! `E[x^2] - E[x]^2` does. Sums run over 4 independent vector accumulators (16 or 8 lanes) in a
//! fixed order. The variance is the biased one (divide by `dim`), as in PyTorch;
//! `rstd = 1 / sqrt(var + eps)`.

use rayon::prelude::*;

use half::bf16;

use super::convert::convert;
use super::{OpsError, check_isa, check_len, checked_elems, rows_per_task};
use crate::Isa;

#[cfg(target_arch = "x86_64")]
use super::vmath::{hsum_avx2, tail_mask16};
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// What LayerNorm does after normalising: `y = (x - mean) * rstd`, then
#[derive(Clone, Copy, Debug)]
pub enum LnAffine<'a> {
    /// nothing (DiT's `elementwise_affine=False`).
    None,
    /// `y * gamma[d] + beta[d]` (PyTorch `LayerNorm` with affine weights).
    Affine {
        /// Per-column weight, `dim` elements.
        gamma: &'a [f32],
        /// Per-column bias, `dim` elements.
        beta: &'a [f32],
    },
    /// `y * (1 + scale[d]) + shift[d]` (DiT's `modulate(norm(x), shift, scale)`).
    Modulate {
        /// Per-column scale, `dim` elements (the `1 +` is applied by the kernel).
        scale: &'a [f32],
        /// Per-column shift, `dim` elements.
        shift: &'a [f32],
    },
}

/// LayerNorm of each row of `x` (`rows x dim`, row-major) into `out` (same shape), with `eps`
/// added to the variance (DiT uses `1e-6`) and the post-normalisation step `affine`.
pub fn layer_norm(
    isa: Isa,
    x: &[f32],
    out: &mut [f32],
    rows: usize,
    dim: usize,
    eps: f32,
    affine: LnAffine<'_>,
) -> Result<(), OpsError> {
    const OP: &str = "layer_norm";
    check_isa(OP, isa)?;
    let n = checked_elems(OP, rows, dim)?;
    check_len(OP, "x", n, x.len())?;
    check_len(OP, "out", n, out.len())?;
    let post = Post::checked(OP, affine, dim)?;
    if n == 0 {
        return Ok(());
    }
    let block = rows_per_task(dim, 1 << 14) * dim;
    out.par_chunks_mut(block)
        .zip(x.par_chunks(block))
        .for_each(|(out_block, x_block)| {
            for (y, xr) in out_block
                .chunks_exact_mut(dim)
                .zip(x_block.chunks_exact(dim))
            {
                row(isa, xr, y, eps, post);
            }
        });
    Ok(())
}

/// Widest row [`layer_norm_bf16`] accepts (its f32 row staging buffer lives on the stack).
pub const LAYER_NORM_BF16_MAX_DIM: usize = 8192;

/// [`layer_norm`] with bf16 output (round to nearest even), e.g. to feed a bf16 GEMM. Each row is
/// normalised in f32 exactly as [`layer_norm`] does and then rounded, so the result is
/// `f32_to_bf16(layer_norm(x))` bit for bit. `dim` must be at most [`LAYER_NORM_BF16_MAX_DIM`].
pub fn layer_norm_bf16(
    isa: Isa,
    x: &[f32],
    out: &mut [bf16],
    rows: usize,
    dim: usize,
    eps: f32,
    affine: LnAffine<'_>,
) -> Result<(), OpsError> {
    const OP: &str = "layer_norm_bf16";
    check_isa(OP, isa)?;
    if dim > LAYER_NORM_BF16_MAX_DIM {
        return Err(OpsError::Dimension {
            op: OP,
            dim: "dim",
            expected: "at most LAYER_NORM_BF16_MAX_DIM (8192)",
            found: dim,
        });
    }
    let n = checked_elems(OP, rows, dim)?;
    check_len(OP, "x", n, x.len())?;
    check_len(OP, "out", n, out.len())?;
    let post = Post::checked(OP, affine, dim)?;
    if n == 0 {
        return Ok(());
    }
    let block = rows_per_task(dim, 1 << 14) * dim;
    out.par_chunks_mut(block)
        .zip(x.par_chunks(block))
        .for_each(|(out_block, x_block)| {
            let mut staged = [0.0f32; LAYER_NORM_BF16_MAX_DIM];
            let staged = &mut staged[..dim];
            for (y, xr) in out_block
                .chunks_exact_mut(dim)
                .zip(x_block.chunks_exact(dim))
            {
                row(isa, xr, staged, eps, post);
                convert(isa, staged, y);
            }
        });
    Ok(())
}

/// The post-normalisation step: `y * (mul (+ 1)) + add`.
#[derive(Clone, Copy)]
struct Post<'a> {
    mul: Option<&'a [f32]>,
    add: Option<&'a [f32]>,
    mul_one: bool,
}

impl<'a> Post<'a> {
    /// The step for `affine`, after checking its vectors have `dim` elements.
    fn checked(op: &'static str, affine: LnAffine<'a>, dim: usize) -> Result<Self, OpsError> {
        // y * mul + add, with `mul_one` adding 1 to `mul` (modulate).
        Ok(match affine {
            LnAffine::None => Post {
                mul: None,
                add: None,
                mul_one: false,
            },
            LnAffine::Affine { gamma, beta } => {
                check_len(op, "gamma", dim, gamma.len())?;
                check_len(op, "beta", dim, beta.len())?;
                Post {
                    mul: Some(gamma),
                    add: Some(beta),
                    mul_one: false,
                }
            }
            LnAffine::Modulate { scale, shift } => {
                check_len(op, "scale", dim, scale.len())?;
                check_len(op, "shift", dim, shift.len())?;
                Post {
                    mul: Some(scale),
                    add: Some(shift),
                    mul_one: true,
                }
            }
        })
    }
}

/// `(mean, rstd)` from the first mean `m` and the sums of deviations from it and their squares.
fn finish_stats(m: f32, sum_d: f32, sum_sq: f32, dim: f32, eps: f32) -> (f32, f32) {
    let shift = sum_d / dim;
    let var = (sum_sq / dim - shift * shift).max(0.0);
    (m + shift, 1.0 / (var + eps).sqrt())
}

fn row(isa: Isa, x: &[f32], y: &mut [f32], eps: f32, post: Post<'_>) {
    match isa {
        Isa::Scalar => row_scalar(x, y, eps, post),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `layer_norm` checked that this CPU supports the path's features.
        Isa::Avx2 => unsafe { row_avx2(x, y, eps, post) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Isa::Avx512 | Isa::Avx512Bf16 => unsafe { row_avx512(x, y, eps, post) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => row_scalar(x, y, eps, post),
    }
}

fn row_scalar(x: &[f32], y: &mut [f32], eps: f32, post: Post<'_>) {
    let dim = x.len() as f32;
    let m = x.iter().sum::<f32>() / dim;
    let (sum_d, sum_sq) = x.iter().fold((0.0f32, 0.0f32), |(s, q), &v| {
        let d = v - m;
        (s + d, q + d * d)
    });
    let (mean, rstd) = finish_stats(m, sum_d, sum_sq, dim, eps);
    let one = if post.mul_one { 1.0 } else { 0.0 };
    for (d, (o, &v)) in y.iter_mut().zip(x).enumerate() {
        let mut r = (v - mean) * rstd;
        if let Some(mul) = post.mul {
            r *= mul[d] + one;
        }
        if let Some(add) = post.add {
            r += add[d];
        }
        *o = r;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn row_avx512(x: &[f32], y: &mut [f32], eps: f32, post: Post<'_>) {
    let dim = x.len();
    let xp = x.as_ptr();
    // Loads lanes [i, i + 16) of the row; past its end (the last chunk only) masked, reading 0.
    // Full chunks use plain loads and stores: AMD's masked stores are slow (Zen 5: LayerNorm
    // at 12 GB/s with every chunk masked, below the AVX2 path's 20).
    let load = |p: *const f32, i: usize| {
        if dim - i >= 16 {
            // SAFETY: `i + 16 <= dim`, inside the row.
            unsafe { _mm512_loadu_ps(p.add(i)) }
        } else {
            let mask = tail_mask16(dim - i);
            // SAFETY: lanes at or beyond `dim` are masked off and not read.
            unsafe { _mm512_maskz_loadu_ps(mask, p.add(i)) }
        }
    };
    let mut acc = [_mm512_setzero_ps(); 4];
    let mut i = 0;
    while i < dim {
        acc[(i / 16) % 4] = _mm512_add_ps(acc[(i / 16) % 4], load(xp, i));
        i += 16;
    }
    let sum = _mm512_add_ps(_mm512_add_ps(acc[0], acc[1]), _mm512_add_ps(acc[2], acc[3]));
    let m = _mm512_reduce_add_ps(sum) / dim as f32;
    let mv = _mm512_set1_ps(m);
    let mut acc_d = [_mm512_setzero_ps(); 4];
    let mut acc_sq = [_mm512_setzero_ps(); 4];
    let mut i = 0;
    while i < dim {
        let mask = tail_mask16((dim - i).min(16));
        let dev = _mm512_maskz_sub_ps(mask, load(xp, i), mv);
        let k = (i / 16) % 4;
        acc_d[k] = _mm512_add_ps(acc_d[k], dev);
        acc_sq[k] = _mm512_fmadd_ps(dev, dev, acc_sq[k]);
        i += 16;
    }
    let sum4 = |a: [__m512; 4]| {
        _mm512_reduce_add_ps(_mm512_add_ps(
            _mm512_add_ps(a[0], a[1]),
            _mm512_add_ps(a[2], a[3]),
        ))
    };
    let (mean, rstd) = finish_stats(m, sum4(acc_d), sum4(acc_sq), dim as f32, eps);
    let meanv = _mm512_set1_ps(mean);
    let rstd = _mm512_set1_ps(rstd);
    let one = _mm512_set1_ps(if post.mul_one { 1.0 } else { 0.0 });
    let yp = y.as_mut_ptr();
    let mut i = 0;
    while i < dim {
        let mask = tail_mask16((dim - i).min(16));
        let mut r = _mm512_mul_ps(_mm512_sub_ps(load(xp, i), meanv), rstd);
        if let Some(mul) = post.mul {
            r = _mm512_mul_ps(r, _mm512_add_ps(load(mul.as_ptr(), i), one));
        }
        if let Some(add) = post.add {
            r = _mm512_add_ps(r, load(add.as_ptr(), i));
        }
        if dim - i >= 16 {
            // SAFETY: `y` has `dim` elements and `i + 16 <= dim`.
            unsafe { _mm512_storeu_ps(yp.add(i), r) };
        } else {
            // SAFETY: `y` has `dim` elements; lanes at or beyond `dim` are masked off.
            unsafe { _mm512_mask_storeu_ps(yp.add(i), mask, r) };
        }
        i += 16;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn row_avx2(x: &[f32], y: &mut [f32], eps: f32, post: Post<'_>) {
    let dim = x.len();
    let full = dim - dim % 8;
    let load = |s: &[f32], i: usize| {
        // SAFETY: callers pass `i + 8 <= full <= s.len()`.
        unsafe { _mm256_loadu_ps(s.as_ptr().add(i)) }
    };
    let mut acc = [_mm256_setzero_ps(); 4];
    for i in (0..full).step_by(8) {
        acc[(i / 8) % 4] = _mm256_add_ps(acc[(i / 8) % 4], load(x, i));
    }
    let sum = _mm256_add_ps(_mm256_add_ps(acc[0], acc[1]), _mm256_add_ps(acc[2], acc[3]));
    let m = (hsum_avx2(sum) + x[full..].iter().sum::<f32>()) / dim as f32;
    let mv = _mm256_set1_ps(m);
    let mut acc_d = [_mm256_setzero_ps(); 4];
    let mut acc_sq = [_mm256_setzero_ps(); 4];
    for i in (0..full).step_by(8) {
        let dev = _mm256_sub_ps(load(x, i), mv);
        let k = (i / 8) % 4;
        acc_d[k] = _mm256_add_ps(acc_d[k], dev);
        acc_sq[k] = _mm256_fmadd_ps(dev, dev, acc_sq[k]);
    }
    let sum4 = |a: [__m256; 4]| {
        hsum_avx2(_mm256_add_ps(
            _mm256_add_ps(a[0], a[1]),
            _mm256_add_ps(a[2], a[3]),
        ))
    };
    let (tail_d, tail_sq) = x[full..].iter().fold((0.0f32, 0.0f32), |(s, q), &v| {
        let d = v - m;
        (s + d, q + d * d)
    });
    let (sum_d, sum_sq) = (sum4(acc_d) + tail_d, sum4(acc_sq) + tail_sq);
    let (mean, rstd_s) = finish_stats(m, sum_d, sum_sq, dim as f32, eps);
    let meanv = _mm256_set1_ps(mean);
    let rstd = _mm256_set1_ps(rstd_s);
    let one_s = if post.mul_one { 1.0 } else { 0.0 };
    let one = _mm256_set1_ps(one_s);
    for i in (0..full).step_by(8) {
        let mut r = _mm256_mul_ps(_mm256_sub_ps(load(x, i), meanv), rstd);
        if let Some(mul) = post.mul {
            r = _mm256_mul_ps(r, _mm256_add_ps(load(mul, i), one));
        }
        if let Some(add) = post.add {
            r = _mm256_add_ps(r, load(add, i));
        }
        // SAFETY: `i + 8 <= full <= y.len()`.
        unsafe { _mm256_storeu_ps(y.as_mut_ptr().add(i), r) };
    }
    for d in full..dim {
        let mut r = (x[d] - mean) * rstd_s;
        if let Some(mul) = post.mul {
            r *= mul[d] + one_s;
        }
        if let Some(add) = post.add {
            r += add[d];
        }
        y[d] = r;
    }
}
