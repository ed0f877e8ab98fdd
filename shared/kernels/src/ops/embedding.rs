//! Sinusoidal timestep embedding (DiT) and Fourier point / plane-coordinate embedding
//! (3DShape2VecSet `PointEmbed`, and its 2D analogue for triplane queries).
//!
//! Both are computed in f64 and rounded once to f32, so they are at least as accurate as the
//! PyTorch f32 references (which round `t * freq` / `x * 2^k pi` to f32 before `sin`, an
//! absolute error of up to about `3e-5` for arguments near 400). They are small (a few hundred
//! thousand values per frame) and run the same scalar code on every dispatch path, so they take
//! no [`Isa`](crate::Isa); they are threaded over rows like every other op.

use rayon::prelude::*;

use super::{OpsError, check_len, checked_elems};

/// Rows per rayon task.
const ROWS_PER_TASK: usize = 1024;
/// Fourier frequencies between exact `sin_cos` evaluations; in between, `sin` and `cos` of the
/// doubled angle come from the double-angle formulas (error below `1e-13` after 7 doublings).
const RESEED_EVERY: usize = 8;

/// DiT's `TimestepEmbedder.timestep_embedding`: for each `t` in `timesteps`, writes the `dim`
/// values `[cos(t f_0), ..., cos(t f_{h-1}), sin(t f_0), ..., sin(t f_{h-1})]` with `h = dim / 2`
/// and `f_i = max_period^(-i / h)` (cos first, then sin; DiT uses `max_period = 10000`). An odd
/// `dim` gets a trailing 0, as in DiT. `out` is `[timesteps.len(), dim]`.
pub fn timestep_embedding(
    timesteps: &[f32],
    dim: usize,
    max_period: f32,
    out: &mut [f32],
) -> Result<(), OpsError> {
    const OP: &str = "timestep_embedding";
    check_len(
        OP,
        "out",
        checked_elems(OP, timesteps.len(), dim)?,
        out.len(),
    )?;
    if dim == 0 {
        return Ok(());
    }
    let half = dim / 2;
    let log_period = f64::from(max_period).ln();
    out.par_chunks_mut(ROWS_PER_TASK * dim)
        .zip(timesteps.par_chunks(ROWS_PER_TASK))
        .for_each(|(out_block, t_block)| {
            for (row, &t) in out_block.chunks_exact_mut(dim).zip(t_block) {
                for i in 0..half {
                    let freq = (-log_period * i as f64 / half as f64).exp();
                    let (sin, cos) = (f64::from(t) * freq).sin_cos();
                    row[i] = cos as f32;
                    row[half + i] = sin as f32;
                }
                if dim % 2 == 1 {
                    row[dim - 1] = 0.0;
                }
            }
        });
    Ok(())
}

/// Width of one [`fourier_embed`] row: `2 * dims * n_freqs + dims`.
pub fn fourier_embed_dim(dims: usize, n_freqs: usize) -> usize {
    2 * dims * n_freqs + dims
}

/// Fourier features of `dims`-dimensional points (`points` is `[N, dims]`, coordinates normally
/// in `[-1, 1]`), with frequencies `2^k * pi`, `k = 0..n_freqs`, into `out`
/// (`[N, fourier_embed_dim(dims, n_freqs)]`). Each row is, with `p` the point and `e_k = 2^k pi`:
///
/// `[sin(p_0 e_0), ..., sin(p_0 e_{K-1}), sin(p_1 e_0), ..., sin(p_{D-1} e_{K-1}),
///   cos(p_0 e_0), ..., cos(p_{D-1} e_{K-1}), p_0, ..., p_{D-1}]`
///
/// i.e. index `a * K + k` holds `sin(p_a e_k)`, `D K + a K + k` holds `cos(p_a e_k)`, and
/// `2 D K + a` holds `p_a`. With `dims = 3, n_freqs = 8` this is exactly the 51-wide input of
/// 3DShape2VecSet's `PointEmbed` (`cat([sin(x @ basis), cos(x @ basis), x])`, basis columns
/// grouped per axis); `dims = 2` encodes triplane cell coordinates the same way.
pub fn fourier_embed(
    points: &[f32],
    dims: usize,
    n_freqs: usize,
    out: &mut [f32],
) -> Result<(), OpsError> {
    const OP: &str = "fourier_embed";
    if dims == 0 {
        return Err(OpsError::Dimension {
            op: OP,
            dim: "dims",
            expected: "at least 1",
            found: dims,
        });
    }
    if n_freqs > 60 {
        return Err(OpsError::Dimension {
            op: OP,
            dim: "n_freqs",
            expected: "at most 60 (2^k must stay exact)",
            found: n_freqs,
        });
    }
    if !points.len().is_multiple_of(dims) {
        return Err(OpsError::Dimension {
            op: OP,
            dim: "points.len()",
            expected: "a multiple of dims",
            found: points.len(),
        });
    }
    let width = fourier_embed_dim(dims, n_freqs);
    let n = points.len() / dims;
    check_len(OP, "out", checked_elems(OP, n, width)?, out.len())?;
    if n == 0 {
        return Ok(());
    }
    let cos_base = dims * n_freqs;
    out.par_chunks_mut(ROWS_PER_TASK * width)
        .zip(points.par_chunks(ROWS_PER_TASK * dims))
        .for_each(|(out_block, p_block)| {
            for (row, p) in out_block
                .chunks_exact_mut(width)
                .zip(p_block.chunks_exact(dims))
            {
                for (a, &x) in p.iter().enumerate() {
                    let (mut sin, mut cos) = (0.0f64, 1.0f64);
                    for k in 0..n_freqs {
                        if k % RESEED_EVERY == 0 {
                            // 2^k is exact in f64; the product is rounded once.
                            let arg = f64::from(x) * std::f64::consts::PI * (1u64 << k) as f64;
                            (sin, cos) = arg.sin_cos();
                        } else {
                            // Angle doubling; f64 error grows ~2x per step, reseeded above.
                            (sin, cos) = (2.0 * sin * cos, 1.0 - 2.0 * sin * sin);
                        }
                        row[a * n_freqs + k] = sin as f32;
                        row[cos_base + a * n_freqs + k] = cos as f32;
                    }
                    row[2 * cos_base + a] = x;
                }
            }
        });
    Ok(())
}
