//! Voxel tokens of the local-window encoder, embedded and normalised straight from tables.
//!
//! A token is `norm_kv(point_embed(fourier(p)) + class_embed[c])` (spec section 2), and the
//! Fourier features of a point are per axis, so the linear `point_embed` splits into one table
//! per axis: `T_x[i] + T_y[j] + T_z[k] + b`. The tables, with `T_z[k] + class_embed[c] + b`
//! for every class, are computed once at load (in f64, rounded once per entry); a token is then
//! two row additions and its LayerNorm: no sin/cos, no GEMM and no token-sized intermediate.

use flowssc_kernels::ops;
use rayon::prelude::*;

use super::centre;
use super::simd::{dot, isa_fn, sum};
use crate::nn::ForwardError;

/// Tokens per rayon task.
const TOKENS_PER_TASK: usize = 2048;

/// Per-axis embedding tables and the `norm_kv` affine of the token pipeline.
pub(super) struct TokenTables {
    dim: usize,
    classes: usize,
    /// `T_x[i]`, `[Gx][E]`.
    x: Vec<f32>,
    /// `T_y[j]`, `[Gy][E]`.
    y: Vec<f32>,
    /// `T_z[k] + class_embed[c] + b`, `[Gz][K][E]`.
    zc: Vec<f32>,
    gamma: Vec<f32>,
    beta: Vec<f32>,
    eps: f32,
}

/// The weights the tables are built from (PyTorch layouts, widened to f32).
pub(super) struct TokenWeights<'a> {
    /// `point_embed.weight` `[E, 6 Fp + 3]`.
    pub point_weight: &'a [f32],
    /// `point_embed.bias` `[E]`.
    pub point_bias: &'a [f32],
    /// `class_embed.weight` `[K, E]`.
    pub class_embed: &'a [f32],
    /// `norm_kv.weight` and `norm_kv.bias` `[E]`.
    pub gamma: &'a [f32],
    /// See `gamma`.
    pub beta: &'a [f32],
}

impl TokenTables {
    /// Tables for a `grid` with `point_freqs` Fourier frequencies and `classes` classes.
    pub(super) fn new(
        grid: [usize; 3],
        point_freqs: usize,
        classes: usize,
        w: &TokenWeights<'_>,
        eps: f32,
    ) -> Result<Self, ForwardError> {
        let dim = w.point_bias.len();
        let width = ops::fourier_embed_dim(3, point_freqs);
        let f = point_freqs;
        // T_a[i][e] = sum over the features of axis a of W[e][idx] feat[idx], in f64.
        let axis_table = |axis: usize| -> Result<Vec<f64>, ForwardError> {
            let n = grid[axis];
            let points: Vec<f32> = (0..n).flat_map(|i| [centre(i, n); 3]).collect();
            let mut feat = vec![0.0; n * width];
            ops::fourier_embed(&points, 3, f, &mut feat)
                .map_err(ForwardError::ops("vae.encoder.point_embed"))?;
            let idx: Vec<usize> = (0..f)
                .map(|k| axis * f + k)
                .chain((0..f).map(|k| 3 * f + axis * f + k))
                .chain([6 * f + axis])
                .collect();
            let mut table = vec![0.0f64; n * dim];
            for (row, fr) in table.chunks_exact_mut(dim).zip(feat.chunks_exact(width)) {
                for (e, t) in row.iter_mut().enumerate() {
                    let wr = &w.point_weight[e * width..(e + 1) * width];
                    *t = idx
                        .iter()
                        .map(|&i| f64::from(wr[i]) * f64::from(fr[i]))
                        .sum();
                }
            }
            Ok(table)
        };
        let round = |t: Vec<f64>| t.into_iter().map(|v| v as f32).collect::<Vec<f32>>();
        let x = round(axis_table(0)?);
        let y = round(axis_table(1)?);
        let tz = axis_table(2)?;
        let mut zc = Vec::with_capacity(grid[2] * classes * dim);
        for tz_row in tz.chunks_exact(dim) {
            for class_row in w.class_embed.chunks_exact(dim).take(classes) {
                for ((&t, &c), &b) in tz_row.iter().zip(class_row).zip(w.point_bias) {
                    zc.push((t + f64::from(c) + f64::from(b)) as f32);
                }
            }
        }
        Ok(TokenTables {
            dim,
            classes,
            x,
            y,
            zc,
            gamma: w.gamma.to_vec(),
            beta: w.beta.to_vec(),
            eps,
        })
    }

    /// `out[t] = norm_kv(token t)` (`[Nt, E]`) for the tokens at voxel `ijk` with class
    /// indices `classes` (below the table's class count; the caller checked).
    pub(super) fn embed(
        &self,
        isa: flowssc_kernels::Isa,
        ijk: &[[u32; 3]],
        classes: &[u8],
        out: &mut [f32],
    ) {
        let e = self.dim;
        out[..ijk.len() * e]
            .par_chunks_mut(TOKENS_PER_TASK * e)
            .zip(ijk.par_chunks(TOKENS_PER_TASK))
            .zip(classes.par_chunks(TOKENS_PER_TASK))
            .for_each(|((out, ijk), classes)| embed_rows(isa, self, ijk, classes, out));
    }
}

isa_fn! {
    /// [`embed_rows_impl`] for the best instruction set.
    fn embed_rows = embed_rows_impl(t: &TokenTables, ijk: &[[u32; 3]], classes: &[u8], out: &mut [f32])
}

/// Embeds and normalises the tokens of one task (the LayerNorm as two passes over the row:
/// mean, then the variance of the deviations).
#[inline(always)]
fn embed_rows_impl(t: &TokenTables, ijk: &[[u32; 3]], classes: &[u8], out: &mut [f32]) {
    let e = t.dim;
    let inv_e = 1.0 / e as f32;
    for ((row, v), &c) in out.chunks_exact_mut(e).zip(ijk).zip(classes) {
        let tx = &t.x[v[0] as usize * e..][..e];
        let ty = &t.y[v[1] as usize * e..][..e];
        let tz = &t.zc[(v[2] as usize * t.classes + usize::from(c)) * e..][..e];
        for (((r, &a), &b), &z) in row.iter_mut().zip(tx).zip(ty).zip(tz) {
            *r = (a + b) + z;
        }
        let mean = sum(row) * inv_e;
        for r in row.iter_mut() {
            *r -= mean;
        }
        let var = dot(row, row) * inv_e;
        let rstd = 1.0 / (var + t.eps).sqrt();
        for ((r, &g), &b) in row.iter_mut().zip(&t.gamma).zip(&t.beta) {
            *r = (*r * rstd).mul_add(g, b);
        }
    }
}
