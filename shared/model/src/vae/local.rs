//! Local-window cross-attention (spec section 2, `attention = "local"`): each triplane query
//! attends only to the voxel tokens in its projected column (XY) or band (XZ, YZ), widened by
//! `local-radius` cells. Equal to global attention with the other logits masked out; an empty
//! window gives 0.

use flowssc_kernels::Isa;
use flowssc_kernels::attention::{Attention, KeyMask, Precision, Tokens, TokensMut};
use rayon::prelude::*;

use crate::nn::ForwardError;

/// Queries per rayon task.
const QUERIES_PER_TASK: usize = 64;

/// Token buckets per triplane cell, for the three planes.
pub(super) struct Windows {
    planes: [Buckets; 3],
    radius: usize,
}

/// Compressed lists of token ids per cell `(a, b)` of one plane.
struct Buckets {
    sizes: (usize, usize),
    offsets: Vec<usize>,
    ids: Vec<u32>,
}

impl Buckets {
    fn new(sizes: (usize, usize), cells: impl Iterator<Item = (usize, usize)> + Clone) -> Self {
        let (na, nb) = sizes;
        let mut offsets = vec![0usize; na * nb + 1];
        for (a, b) in cells.clone() {
            offsets[a * nb + b + 1] += 1;
        }
        for i in 1..offsets.len() {
            offsets[i] += offsets[i - 1];
        }
        let mut fill = offsets.clone();
        let mut ids = vec![0u32; offsets[na * nb]];
        for (token, (a, b)) in cells.enumerate() {
            ids[fill[a * nb + b]] = token as u32;
            fill[a * nb + b] += 1;
        }
        Buckets {
            sizes,
            offsets,
            ids,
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
    /// Buckets the tokens at voxel coordinates `ijk` of a `grid` over the `triplane` cells.
    pub(super) fn new(
        grid: [usize; 3],
        triplane: [usize; 3],
        radius: usize,
        ijk: &[[u32; 3]],
    ) -> Self {
        let f = [0, 1, 2].map(|a| grid[a] / triplane[a]);
        let cell = move |v: &[u32; 3], a: usize| v[a] as usize / f[a];
        let [h, w, d] = triplane;
        let planes = [
            Buckets::new((h, w), ijk.iter().map(move |v| (cell(v, 0), cell(v, 1)))),
            Buckets::new((h, d), ijk.iter().map(move |v| (cell(v, 0), cell(v, 2)))),
            Buckets::new((w, d), ijk.iter().map(move |v| (cell(v, 1), cell(v, 2)))),
        ];
        Windows { planes, radius }
    }

    /// `out[q] = attention of query q over its window` for every query (in query order), with
    /// `q` `[Nq, E]` and `kv` `[Nt, 2E]` (`[k | v]`).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn attend(
        &self,
        isa: Isa,
        heads: usize,
        dim: usize,
        precision: Precision,
        q: &[f32],
        kv: &[f32],
        out: &mut [f32],
    ) -> Result<(), ForwardError> {
        let mut starts = vec![0usize];
        for p in &self.planes {
            starts.push(starts.last().unwrap() + p.sizes.0 * p.sizes.1);
        }
        out.par_chunks_mut(QUERIES_PER_TASK * dim)
            .enumerate()
            .try_for_each(|(task, out_block)| {
                let mut ids = Vec::new();
                let mut gathered = Vec::new();
                let mut workspace = Vec::new();
                for (r, out_row) in out_block.chunks_exact_mut(dim).enumerate() {
                    let query = task * QUERIES_PER_TASK + r;
                    let plane = (0..3).rev().find(|&p| query >= starts[p]).unwrap_or(0);
                    let buckets = &self.planes[plane];
                    let local = query - starts[plane];
                    let (a, b) = (local / buckets.sizes.1, local % buckets.sizes.1);
                    buckets.window(a, b, self.radius, &mut ids);
                    gathered.clear();
                    for &id in &ids {
                        let id = id as usize;
                        gathered.extend_from_slice(&kv[id * 2 * dim..(id + 1) * 2 * dim]);
                    }
                    let problem =
                        Attention::new(heads, dim / heads, 1, ids.len()).with_precision(precision);
                    workspace.resize(problem.workspace_len(isa), 0.0);
                    let v_start = dim.min(gathered.len());
                    problem
                        .run(
                            isa,
                            Tokens::new(&q[query * dim..(query + 1) * dim], dim),
                            Tokens::new(&gathered, 2 * dim),
                            Tokens::new(&gathered[v_start..], 2 * dim),
                            KeyMask::All,
                            TokensMut::new(out_row, dim),
                            &mut workspace,
                        )
                        .map_err(ForwardError::attention("vae.encoder.attn (local)"))?;
                }
                Ok(())
            })
    }
}
