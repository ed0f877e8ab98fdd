//! Local-window cross-attention (spec section 2, `attention = "local"`): each triplane query
//! attends only to the voxel tokens in its projected column (XY) or band (XZ, YZ), widened by
//! `local-radius` cells. Equal to global attention with the other logits masked out; an empty
//! window gives 0.
//!
//! Every query has its own window of a few dozen to a few hundred tokens, and each token sits in
//! only `3 (2R + 1)^2` windows, so projecting every token to `[k | v]` (`4 E^2` FLOPs a token)
//! costs far more than the attention itself. The projections are absorbed instead: with `n` the
//! normalised tokens, `q_h . (W_k n)_h = (W_k,h^T q_h) . n` and `sum p v_h = W_v,h (sum p n)`,
//! so each query carries `qk_h = W_k,h^T q_h / sqrt(dh)` (weights only, computed at load),
//! scores and weighted sums run over the `E`-wide normalised rows, and `W_v` is applied once
//! per query at the end. All in f32 for both runtime dtypes.

use std::cell::RefCell;

use rayon::prelude::*;

use flowssc_kernels::Isa;

use super::simd::{LANES, dot, exp, hsum, isa_fn, max, prefetch};

/// Queries per rayon task.
const QUERIES_PER_TASK: usize = 64;

/// Tokens ahead whose rows the score loop prefetches (a window's rows are scattered).
const PREFETCH_AHEAD: usize = 8;

/// The absorbed projections: per query `qk = [heads][E]` and `W_v` `[E, E]` (`[out, in]`).
pub(super) struct Absorbed {
    heads: usize,
    dim: usize,
    qk: Vec<f32>,
    wv: Vec<f32>,
}

impl Absorbed {
    /// From the projected queries `q` `[Nq, E]` and the `to_k` / `to_v` weights `[E, E]`
    /// (`[out, in]`), `heads` heads of `E / heads` channels.
    pub(super) fn new(heads: usize, dim: usize, q: &[f32], wk: &[f32], wv: &[f32]) -> Self {
        let dh = dim / heads;
        let scale = 1.0 / (dh as f64).sqrt();
        let mut qk = vec![0.0f32; q.len() / dim * heads * dim];
        for (q_row, qk_row) in q.chunks_exact(dim).zip(qk.chunks_exact_mut(heads * dim)) {
            for (h, out) in qk_row.chunks_exact_mut(dim).enumerate() {
                for (c, o) in out.iter_mut().enumerate() {
                    let s: f64 = (h * dh..(h + 1) * dh)
                        .map(|j| f64::from(q_row[j]) * f64::from(wk[j * dim + c]))
                        .sum();
                    *o = (s * scale) as f32;
                }
            }
        }
        Absorbed {
            heads,
            dim,
            qk,
            wv: wv.to_vec(),
        }
    }
}

/// Token buckets per triplane cell, for the three planes. Rebuilt every frame into the same
/// buffers (no allocation once they have grown to the largest frame).
#[derive(Default)]
pub(super) struct Windows {
    planes: [Buckets; 3],
    radius: usize,
}

/// Compressed lists of token ids per cell `(a, b)` of one plane.
#[derive(Default)]
struct Buckets {
    sizes: (usize, usize),
    offsets: Vec<usize>,
    fill: Vec<usize>,
    ids: Vec<u32>,
}

/// Per-worker-thread scratch of [`Windows::attend`]: the window's token ids, its scores
/// (`[heads][Nw]`, then the `heads` softmax sums) and the weighted row sums (`[heads][E]`).
/// Grown once per thread, reused every frame.
#[derive(Default)]
struct TaskScratch {
    ids: Vec<u32>,
    scores: Vec<f32>,
    acc: Vec<f32>,
}

thread_local! {
    static TASK_SCRATCH: RefCell<TaskScratch> = RefCell::new(TaskScratch::default());
}

impl Buckets {
    /// Refills the buckets for `sizes` cells from each token's cell, in token order.
    fn rebuild(
        &mut self,
        sizes: (usize, usize),
        cells: impl Iterator<Item = (usize, usize)> + Clone,
    ) {
        let (na, nb) = sizes;
        self.sizes = sizes;
        self.offsets.clear();
        self.offsets.resize(na * nb + 1, 0);
        for (a, b) in cells.clone() {
            self.offsets[a * nb + b + 1] += 1;
        }
        for i in 1..self.offsets.len() {
            self.offsets[i] += self.offsets[i - 1];
        }
        self.fill.clear();
        self.fill.extend_from_slice(&self.offsets);
        self.ids.clear();
        self.ids.resize(self.offsets[na * nb], 0);
        for (token, (a, b)) in cells.enumerate() {
            self.ids[self.fill[a * nb + b]] = token as u32;
            self.fill[a * nb + b] += 1;
        }
    }

    /// Token ids within `radius` cells of `(a, b)`, ascending (the token order of the global
    /// attention), into `out`.
    fn window(&self, a: usize, b: usize, radius: usize, out: &mut Vec<u32>) {
        out.clear();
        let (na, nb) = self.sizes;
        for ca in a.saturating_sub(radius)..(a + radius + 1).min(na) {
            for cb in b.saturating_sub(radius)..(b + radius + 1).min(nb) {
                let cell = ca * nb + cb;
                out.extend_from_slice(&self.ids[self.offsets[cell]..self.offsets[cell + 1]]);
            }
        }
        if radius > 0 {
            out.sort_unstable();
        }
    }
}

impl Windows {
    /// Buckets the tokens at voxel coordinates `ijk` of a `grid` over the `triplane` cells,
    /// reusing the buffers of the previous frame.
    pub(super) fn rebuild(
        &mut self,
        grid: [usize; 3],
        triplane: [usize; 3],
        radius: usize,
        ijk: &[[u32; 3]],
    ) {
        let f = [0, 1, 2].map(|a| grid[a] / triplane[a]);
        let cell = move |v: &[u32; 3], a: usize| v[a] as usize / f[a];
        let [h, w, d] = triplane;
        let [xy, xz, yz] = &mut self.planes;
        // The planes are independent (each built in token order): one rayon task each.
        rayon::join(
            || xy.rebuild((h, w), ijk.iter().map(move |v| (cell(v, 0), cell(v, 1)))),
            || {
                rayon::join(
                    || xz.rebuild((h, d), ijk.iter().map(move |v| (cell(v, 0), cell(v, 2)))),
                    || yz.rebuild((w, d), ijk.iter().map(move |v| (cell(v, 1), cell(v, 2)))),
                )
            },
        );
        self.radius = radius;
    }

    /// `out[q] = attention of query q over its window` for every query (in query order), from
    /// the absorbed projections and the normalised tokens `rows` (`[Nt, E]`).
    pub(super) fn attend(&self, isa: Isa, absorbed: &Absorbed, rows: &[f32], out: &mut [f32]) {
        let dim = absorbed.dim;
        let mut starts = [0usize; 3];
        for p in 1..3 {
            let (na, nb) = self.planes[p - 1].sizes;
            starts[p] = starts[p - 1] + na * nb;
        }
        out.par_chunks_mut(QUERIES_PER_TASK * dim)
            .enumerate()
            .for_each(|(task, out_block)| {
                TASK_SCRATCH.with(|scratch| {
                    let mut scratch = scratch.borrow_mut();
                    let TaskScratch { ids, scores, acc } = &mut *scratch;
                    acc.resize(absorbed.heads * dim, 0.0);
                    for (r, out_row) in out_block.chunks_exact_mut(dim).enumerate() {
                        let query = task * QUERIES_PER_TASK + r;
                        let plane = (0..3).rev().find(|&p| query >= starts[p]).unwrap_or(0);
                        let buckets = &self.planes[plane];
                        let local = query - starts[plane];
                        let (a, b) = (local / buckets.sizes.1, local % buckets.sizes.1);
                        buckets.window(a, b, self.radius, ids);
                        let qk =
                            &absorbed.qk[query * absorbed.heads * dim..][..absorbed.heads * dim];
                        window_attention(isa, absorbed, qk, rows, ids, scores, acc, out_row);
                    }
                })
            });
    }
}

isa_fn! {
    /// [`window_attention_impl`] for the best instruction set (every path gives the same bits).
    fn window_attention = window_attention_impl(
        absorbed: &Absorbed,
        qk: &[f32],
        rows: &[f32],
        ids: &[u32],
        scores: &mut Vec<f32>,
        acc: &mut [f32],
        out: &mut [f32],
    )
}

/// `out = W_v softmax(qk . n) n` per head over the normalised token rows `ids` of `rows`
/// (`qk` already holds `1 / sqrt(dh)`), softmax in f32 with max subtraction; 0 when `ids` is
/// empty. `scores` (`[heads][Nw]`, then the `heads` sums) and `acc` (`[heads][E]`) are scratch.
/// Two passes over the window's rows: the scores (rows prefetched, they are scattered), then
/// the weighted sums (rows in L1/L2 by then). A one-pass online softmax over 64-token blocks
/// measured 7% slower at edge sizes.
#[inline(always)]
fn window_attention_impl(
    absorbed: &Absorbed,
    qk: &[f32],
    rows: &[f32],
    ids: &[u32],
    scores: &mut Vec<f32>,
    acc: &mut [f32],
    out: &mut [f32],
) {
    let (heads, dim) = (absorbed.heads, absorbed.dim);
    let dh = dim / heads;
    let n = ids.len();
    out.fill(0.0);
    if n == 0 {
        return;
    }
    scores.clear();
    scores.resize(heads * n + heads, 0.0);
    let (scores, sums) = scores.split_at_mut(heads * n);
    // Scores, token-major so each row is read once: scores[h * n + i].
    for (i, &id) in ids.iter().enumerate() {
        if let Some(&ahead) = ids.get(i + PREFETCH_AHEAD) {
            prefetch(&rows[ahead as usize * dim..][..dim]);
        }
        let row = &rows[id as usize * dim..][..dim];
        for (h, qk_h) in qk.chunks_exact(dim).enumerate() {
            scores[h * n + i] = dot(qk_h, row);
        }
    }
    // Softmax per head (unnormalised; the sum divides at the end).
    for (head_scores, sum_out) in scores.chunks_exact_mut(n).zip(sums.iter_mut()) {
        let max = max(head_scores);
        let mut lanes = [0.0f32; LANES];
        let mut chunks = head_scores.chunks_exact_mut(LANES);
        for chunk in &mut chunks {
            for l in 0..LANES {
                chunk[l] = exp(chunk[l] - max);
                lanes[l] += chunk[l];
            }
        }
        for (l, v) in chunks.into_remainder().iter_mut().enumerate() {
            *v = exp(*v - max);
            lanes[l] += *v;
        }
        *sum_out = hsum(lanes);
    }
    // acc_h = sum_i p_hi n_i, token-major again.
    let acc = &mut acc[..heads * dim];
    acc.fill(0.0);
    for (i, &id) in ids.iter().enumerate() {
        let row = &rows[id as usize * dim..][..dim];
        for (h, acc_h) in acc.chunks_exact_mut(dim).enumerate() {
            let p = scores[h * n + i];
            for (a, &x) in acc_h.iter_mut().zip(row) {
                *a = p.mul_add(x, *a);
            }
        }
    }
    // out_h = W_v,h acc_h / sum_h.
    for (h, (out_h, &sum)) in out.chunks_exact_mut(dh).zip(sums.iter()).enumerate() {
        let inv = 1.0 / sum;
        let acc_h = &acc[h * dim..(h + 1) * dim];
        for (j, o) in out_h.iter_mut().enumerate() {
            *o = dot(&absorbed.wv[(h * dh + j) * dim..][..dim], acc_h) * inv;
        }
    }
}

#[cfg(test)]
mod tests {
    use flowssc_kernels::Isa;
    use flowssc_kernels::attention::{Attention, KeyMask, Precision, Tokens, TokensMut};

    use super::{Absorbed, window_attention};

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

    #[test]
    fn absorbed_window_attention_matches_the_dense_kernel_on_the_projected_window() {
        let nt = 41;
        for (heads, dh) in [(1, 1), (1, 8), (2, 3), (4, 16), (3, 17), (8, 9)] {
            let dim = heads * dh;
            let q = values(dim, 1);
            let rows = values(nt * dim, 2);
            // Weights scaled by 1/sqrt(dim) so k and v stay of order 1.
            let s = 1.0 / (dim as f32).sqrt();
            let wk: Vec<f32> = values(dim * dim, 3).iter().map(|v| v * s).collect();
            let wv: Vec<f32> = values(dim * dim, 4).iter().map(|v| v * s).collect();
            let absorbed = Absorbed::new(heads, dim, &q, &wk, &wv);
            // [k | v] of every token, projected explicitly in f64.
            let mut kv = vec![0.0f32; nt * 2 * dim];
            for (t, n) in rows.chunks_exact(dim).enumerate() {
                for j in 0..dim {
                    let proj = |w: &[f32]| -> f32 {
                        (0..dim)
                            .map(|c| f64::from(w[j * dim + c]) * f64::from(n[c]))
                            .sum::<f64>() as f32
                    };
                    kv[t * 2 * dim + j] = proj(&wk);
                    kv[t * 2 * dim + dim + j] = proj(&wv);
                }
            }
            for ids in [
                vec![],
                vec![7],
                vec![0, 40],
                (0..nt as u32).step_by(3).collect(),
                (0..nt as u32).collect::<Vec<_>>(),
            ] {
                let mut gathered = Vec::new();
                for &id in &ids {
                    gathered.extend_from_slice(&kv[id as usize * 2 * dim..][..2 * dim]);
                }
                let problem =
                    Attention::new(heads, dh, 1, ids.len()).with_precision(Precision::F32);
                let mut want = vec![f32::NAN; dim];
                let v_start = dim.min(gathered.len());
                problem
                    .run(
                        Isa::active(),
                        Tokens::new(&q, dim),
                        Tokens::new(&gathered, 2 * dim),
                        Tokens::new(&gathered[v_start..], 2 * dim),
                        KeyMask::All,
                        TokensMut::new(&mut want, dim),
                        &mut vec![0.0; problem.workspace_len(Isa::active())],
                    )
                    .unwrap();
                for isa in Isa::ALL.into_iter().filter(|isa| isa.is_supported()) {
                    let mut ours = vec![f32::NAN; dim];
                    let mut acc = vec![f32::NAN; heads * dim];
                    window_attention(
                        isa,
                        &absorbed,
                        &absorbed.qk,
                        &rows,
                        &ids,
                        &mut Vec::new(),
                        &mut acc,
                        &mut ours,
                    );
                    for (c, (a, b)) in ours.iter().zip(&want).enumerate() {
                        assert!(
                            (a - b).abs() <= 1e-5,
                            "{isa:?} heads {heads} dh {dh} window {}: channel {c}: ours {a}, \
                             kernel {b}",
                            ids.len()
                        );
                    }
                    if ids.is_empty() {
                        assert!(ours.iter().all(|&v| v == 0.0), "an empty window gives 0");
                    }
                }
            }
        }
    }

    #[test]
    fn every_instruction_set_gives_the_same_bits() {
        let (heads, dim, nt) = (4, 64, 300);
        let q = values(dim, 5);
        let rows = values(nt * dim, 6);
        let absorbed = Absorbed::new(heads, dim, &q, &values(dim * dim, 7), &values(dim * dim, 8));
        let ids: Vec<u32> = (0..nt as u32).filter(|i| i % 5 != 2).collect();
        let run = |isa: Isa| {
            let mut out = vec![0.0f32; dim];
            let mut acc = vec![0.0; heads * dim];
            let qk = &absorbed.qk;
            window_attention(
                isa,
                &absorbed,
                qk,
                &rows,
                &ids,
                &mut Vec::new(),
                &mut acc,
                &mut out,
            );
            out.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        };
        let want = run(Isa::Scalar);
        for isa in Isa::ALL.into_iter().filter(|isa| isa.is_supported()) {
            assert_eq!(run(isa), want, "{isa:?}");
        }
    }
}
