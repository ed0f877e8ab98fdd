//! DiT embeddings: the conditioning embedders (frequency embedding -> MLP) and the fixed 2D
//! sin-cos position embedding.

use flowssc_kernels::Isa;
use flowssc_kernels::gemm::{Activation, Epilogue, Residual};
use flowssc_kernels::ops;

use crate::nn::{ForwardError, Linear, Loader};

/// `mlp.2(silu(mlp.0(freq_embed(s))))` (DiT's `TimestepEmbedder`).
pub(crate) struct Embedder {
    freq_dim: usize,
    first: Linear,
    second: Linear,
    freq: Vec<f32>,
    hidden: Vec<f32>,
}

impl Embedder {
    pub(crate) fn new(
        weights: &Loader<'_>,
        prefix: &str,
        freq_dim: usize,
    ) -> Result<Self, ForwardError> {
        let first = weights.linear(&format!("{prefix}.mlp.0"), true)?;
        let hidden = vec![0.0; first.out_dim()];
        Ok(Embedder {
            freq_dim,
            first,
            second: weights.linear(&format!("{prefix}.mlp.2"), true)?,
            freq: vec![0.0; freq_dim],
            hidden,
        })
    }

    /// Writes the embedding of the scalar `s` into `out` (`[dim]`), plus `add` when given.
    pub(crate) fn forward(
        &mut self,
        isa: Isa,
        s: f32,
        out: &mut [f32],
        add: Option<&[f32]>,
    ) -> Result<(), ForwardError> {
        let (freq, hidden) = (&mut self.freq, &mut self.hidden);
        ops::timestep_embedding(&[s], self.freq_dim, 10000.0, freq)
            .map_err(ForwardError::ops("dit embedder"))?;
        let dm = self.first.out_dim();
        self.first.forward(
            isa,
            1,
            freq,
            self.freq_dim,
            hidden,
            dm,
            Epilogue::default().with_activation(Activation::Silu),
        )?;
        let epi = match add {
            Some(data) => Epilogue::default().with_residual(Residual::Matrix { data, ld: dm }),
            None => Epilogue::default(),
        };
        self.second.forward(isa, 1, hidden, dm, out, dm, epi)
    }
}

/// DiT's fixed 2D sin-cos position embedding `[th * tw, dim]`: for token (r, s) the first half
/// embeds the column s and the second half the row r, each as `[sin(q w_i)], [cos(q w_i)]` with
/// `w_i = 10000^(-i / (dim/4))`, computed in f64 and rounded once.
pub fn pos_embed_2d(dim: usize, th: usize, tw: usize) -> Vec<f32> {
    let half = dim / 2;
    let quarter = half / 2;
    let omega: Vec<f64> = (0..quarter)
        .map(|i| 1.0 / 10000f64.powf(i as f64 / (half as f64 / 2.0)))
        .collect();
    let mut out = vec![0.0f32; th * tw * dim];
    for r in 0..th {
        for s in 0..tw {
            let row = &mut out[(r * tw + s) * dim..][..dim];
            for (part, q) in [(0, s), (1, r)] {
                let base = part * half;
                for (i, &w) in omega.iter().enumerate() {
                    let (sin, cos) = (q as f64 * w).sin_cos();
                    row[base + i] = sin as f32;
                    row[base + quarter + i] = cos as f32;
                }
            }
        }
    }
    out
}
