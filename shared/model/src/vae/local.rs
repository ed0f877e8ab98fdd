//! Local-window cross-attention (spec section 2, `attention = "local"`): each triplane query
//! attends only to the voxel tokens in its projected column (XY) or band (XZ, YZ), widened by
//! `local-radius` cells. Equal to global attention with the other logits masked out; an empty
//! window gives 0.
//!
//! Every query has its own window of a few dozen to a few hundred tokens, so the work is one
//! `1 x Nw` attention per query: memory-bound (each `[k | v]` row is used once per window, by
//! one query). It is computed here directly from the `[k | v]` rows of the window's token ids,
//! in f32 for both runtime dtypes, with no gather, packing or bf16 conversion per query (those
//! cost more than the arithmetic: 3x the encoder time at edge sizes through the dense kernel).

use std::cell::RefCell;

use rayon::prelude::*;

/// Queries per rayon task.
const QUERIES_PER_TASK: usize = 64;

/// `sum a[i] b[i]` with 8 independent partial sums (vectorisable), then the remainder.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            lanes[l] += x[l] * y[l];
        }
    }
    let mut sum = ((lanes[0] + lanes[1]) + (lanes[2] + lanes[3]))
        + ((lanes[4] + lanes[5]) + (lanes[6] + lanes[7]));
    for (x, y) in ra.iter().zip(rb) {
        sum += x * y;
    }
    sum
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

/// Per-worker-thread scratch of [`Windows::attend`]: the window's token ids and its scores
/// (`[heads][Nw]`, then the `heads` softmax sums). Grown once per thread, reused every frame.
#[derive(Default)]
struct TaskScratch {
    ids: Vec<u32>,
    scores: Vec<f32>,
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
        xy.rebuild((h, w), ijk.iter().map(move |v| (cell(v, 0), cell(v, 1))));
        xz.rebuild((h, d), ijk.iter().map(move |v| (cell(v, 0), cell(v, 2))));
        yz.rebuild((w, d), ijk.iter().map(move |v| (cell(v, 1), cell(v, 2))));
        self.radius = radius;
    }

    /// `out[q] = attention of query q over its window` for every query (in query order), with
    /// `q` `[Nq, E]` and `kv` `[Nt, 2E]` (`[k | v]`), `heads` heads of `E / heads` channels.
    pub(super) fn attend(&self, heads: usize, dim: usize, q: &[f32], kv: &[f32], out: &mut [f32]) {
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
                    let TaskScratch { ids, scores } = &mut *scratch;
                    for (r, out_row) in out_block.chunks_exact_mut(dim).enumerate() {
                        let query = task * QUERIES_PER_TASK + r;
                        let plane = (0..3).rev().find(|&p| query >= starts[p]).unwrap_or(0);
                        let buckets = &self.planes[plane];
                        let local = query - starts[plane];
                        let (a, b) = (local / buckets.sizes.1, local % buckets.sizes.1);
                        buckets.window(a, b, self.radius, ids);
                        let q_row = &q[query * dim..(query + 1) * dim];
                        window_attention(heads, q_row, kv, ids, scores, out_row);
                    }
                })
            });
    }
}

/// `out = softmax(q k^T / sqrt(dh)) v` per head over the tokens `ids` of `kv` (`[Nt, 2E]` rows
/// `[k | v]`), softmax in f32 with max subtraction; 0 when `ids` is empty. `scores` is scratch.
fn window_attention(
    heads: usize,
    q: &[f32],
    kv: &[f32],
    ids: &[u32],
    scores: &mut Vec<f32>,
    out: &mut [f32],
) {
    let dim = q.len();
    let dh = dim / heads;
    let n = ids.len();
    out.fill(0.0);
    if n == 0 {
        return;
    }
    let scale = 1.0 / (dh as f32).sqrt();
    scores.clear();
    scores.resize(heads * n + heads, 0.0);
    let (scores, sums) = scores.split_at_mut(heads * n);
    // Scores, token-major so each k row is read once: scores[h * n + i].
    for (i, &id) in ids.iter().enumerate() {
        let k = &kv[id as usize * 2 * dim..][..dim];
        for h in 0..heads {
            let range = h * dh..(h + 1) * dh;
            scores[h * n + i] = dot(&q[range.clone()], &k[range]) * scale;
        }
    }
    // Softmax per head (unnormalised; the sum divides at the end).
    for (row, sum_out) in scores.chunks_exact_mut(n).zip(sums.iter_mut()) {
        let max = row.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
        let mut sum = 0.0f32;
        for v in row.iter_mut() {
            *v = (*v - max).exp();
            sum += *v;
        }
        *sum_out = sum;
    }
    // Weighted sum of the v rows, token-major again.
    for (i, &id) in ids.iter().enumerate() {
        let v = &kv[id as usize * 2 * dim + dim..][..dim];
        for h in 0..heads {
            let p = scores[h * n + i];
            for (o, &x) in out[h * dh..(h + 1) * dh]
                .iter_mut()
                .zip(&v[h * dh..(h + 1) * dh])
            {
                *o += p * x;
            }
        }
    }
    for (head_out, &sum) in out.chunks_exact_mut(dh).zip(sums.iter()) {
        let inv = 1.0 / sum;
        for o in head_out {
            *o *= inv;
        }
    }
}

#[cfg(test)]
mod tests {
    use flowssc_kernels::Isa;
    use flowssc_kernels::attention::{Attention, KeyMask, Precision, Tokens, TokensMut};

    use super::window_attention;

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
    fn window_attention_matches_the_dense_kernel_on_the_gathered_window() {
        let isa = Isa::active();
        let nt = 41;
        for (heads, dh) in [(1, 1), (1, 8), (2, 3), (4, 16), (3, 17), (8, 9)] {
            let dim = heads * dh;
            let q = values(dim, 1);
            let kv = values(nt * 2 * dim, 2);
            for ids in [
                vec![],
                vec![7],
                vec![0, 40],
                (0..nt as u32).step_by(3).collect(),
                (0..nt as u32).collect::<Vec<_>>(),
            ] {
                let mut ours = vec![f32::NAN; dim];
                window_attention(heads, &q, &kv, &ids, &mut Vec::new(), &mut ours);
                let mut gathered = Vec::new();
                for &id in &ids {
                    gathered.extend_from_slice(&kv[id as usize * 2 * dim..][..2 * dim]);
                }
                let problem =
                    Attention::new(heads, dh, 1, ids.len()).with_precision(Precision::F32);
                let mut workspace = vec![0.0; problem.workspace_len(isa)];
                let mut want = vec![f32::NAN; dim];
                let v_start = dim.min(gathered.len());
                problem
                    .run(
                        isa,
                        Tokens::new(&q, dim),
                        Tokens::new(&gathered, 2 * dim),
                        Tokens::new(&gathered[v_start..], 2 * dim),
                        KeyMask::All,
                        TokensMut::new(&mut want, dim),
                        &mut workspace,
                    )
                    .unwrap();
                for (c, (a, b)) in ours.iter().zip(&want).enumerate() {
                    assert!(
                        (a - b).abs() <= 1e-5,
                        "heads {heads} dh {dh} window {}: channel {c}: ours {a}, kernel {b}",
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
