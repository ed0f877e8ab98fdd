//! The triplane DiT refiner (spec section 5): patchified roll-out canvas, adaLN-Zero blocks
//! conditioned on the flow time t and the shortcut step index, unpatchify.

mod block;
mod embed;

use flowssc_kernels::Isa;
use flowssc_kernels::attention::Precision;
use flowssc_kernels::conv::{
    Activation as ConvActivation, ConvSpec, ConvWorkspace, Residual as ConvResidual, ResidualAt,
};
use flowssc_kernels::gemm::Epilogue;
use flowssc_kernels::ops::{self, LnAffine};

use crate::ModelConfig;
use crate::config::RuntimeDtype;
use crate::nn::{Conv, ForwardError, Linear, Loader, grow};
use block::Block;
use embed::Embedder;
pub use embed::pos_embed_2d;

const EPS: f32 = 1e-6;

/// The DiT with packed weights, the fixed position embedding and grow-once scratch.
pub struct Dit {
    triplane: [usize; 3],
    channels: usize,
    dim: usize,
    patch: usize,
    tokens: [usize; 2],
    x_embed: Conv,
    pos_embed: Vec<f32>,
    t_embedder: Embedder,
    d_embedder: Embedder,
    blocks: Vec<Block>,
    final_modulation: Linear,
    final_linear: Linear,
    scratch: Scratch,
}

/// Buffers of one forward pass, grown once.
#[derive(Default)]
struct Scratch {
    input: Vec<f32>,
    x: Vec<f32>,
    cond: Vec<f32>,
    d_emb: Vec<f32>,
    cond_silu: Vec<f32>,
    out: Vec<f32>,
    conv: ConvWorkspace,
    block: BlockScratch,
}

/// Buffers the blocks (and the final layer) reuse.
#[derive(Default)]
pub(crate) struct BlockScratch {
    pub(crate) modulation: Vec<f32>,
    pub(crate) normed: Vec<f32>,
    pub(crate) qkv: Vec<f32>,
    pub(crate) attn: Vec<f32>,
    pub(crate) hidden: Vec<f32>,
    pub(crate) workspace: Vec<f32>,
}

impl Dit {
    /// Builds the DiT from `dit.*`.
    pub fn new(cfg: &ModelConfig, weights: &Loader<'_>) -> Result<Self, ForwardError> {
        let m = &cfg.dit;
        let c = cfg.triplane.channels;
        let spec = ConvSpec::conv2d(2 * c, m.dim, [m.patch; 2], [m.patch; 2], [0, 0]);
        let x_embed = weights.conv("dit.x_embed", spec, ConvActivation::None)?;
        let tokens = cfg.token_grid();
        let precision = match weights.dtype() {
            RuntimeDtype::F32 => Precision::F32,
            RuntimeDtype::Bf16 => Precision::Bf16,
        };
        let blocks = (0..m.depth)
            .map(|i| Block::new(weights, &format!("dit.blocks.{i}"), m.heads, precision))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Dit {
            triplane: cfg.triplane.size,
            channels: c,
            dim: m.dim,
            patch: m.patch,
            tokens,
            x_embed,
            pos_embed: pos_embed_2d(m.dim, tokens[0], tokens[1]),
            t_embedder: Embedder::new(weights, "dit.t_embedder", m.freq_dim)?,
            d_embedder: Embedder::new(weights, "dit.d_embedder", m.freq_dim)?,
            blocks,
            final_modulation: weights.linear("dit.final_layer.adaLN_modulation.1", true)?,
            final_linear: weights.linear("dit.final_layer.linear", true)?,
            scratch: Scratch::default(),
        })
    }

    /// Canvas size `[H + D, W + D]`.
    pub fn canvas(&self) -> [usize; 2] {
        let [h, w, d] = self.triplane;
        [h + d, w + d]
    }

    /// The velocity `out` (`[Sh, Sw, C]`) at the noisy canvas `x` given the coarse canvas
    /// `cond`, flow time `t` in [0, 1] and step index `dt_base` (log2 of the step count).
    /// The corner of `out` is 0.
    pub fn forward(
        &mut self,
        isa: Isa,
        x: &[f32],
        cond: &[f32],
        t: f32,
        dt_base: f32,
        out: &mut [f32],
    ) -> Result<(), ForwardError> {
        let [sh, sw] = self.canvas();
        let c = self.channels;
        let cells = sh * sw;
        for (what, len) in [
            ("dit x", x.len()),
            ("dit cond", cond.len()),
            ("dit out", out.len()),
        ] {
            if len != cells * c {
                return Err(ForwardError::Input {
                    what,
                    expected: format!("{} values ([{sh}, {sw}, {c}])", cells * c),
                    found: len.to_string(),
                });
            }
        }
        let dm = self.dim;
        let n = self.tokens[0] * self.tokens[1];
        let s = &mut self.scratch;
        // Patch embedding of [x | cond] plus the fixed position embedding.
        let input = grow(&mut s.input, cells * 2 * c);
        for ((row, xr), cr) in input
            .chunks_exact_mut(2 * c)
            .zip(x.chunks_exact(c))
            .zip(cond.chunks_exact(c))
        {
            row[..c].copy_from_slice(xr);
            row[c..].copy_from_slice(cr);
        }
        let tok = grow(&mut s.x, n * dm);
        let pos = ConvResidual {
            data: &self.pos_embed,
            at: ResidualAt::AfterActivation,
        };
        self.x_embed
            .forward(isa, input, [1, sh, sw], Some(pos), tok, &mut s.conv)?;
        // Conditioning: t_embedder(1000 t) + d_embedder(dt_base), then SiLU once for all.
        let d_emb = grow(&mut s.d_emb, dm);
        self.d_embedder.forward(isa, dt_base, d_emb, None)?;
        let cvec = grow(&mut s.cond, dm);
        self.t_embedder
            .forward(isa, t * 1000.0, cvec, Some(d_emb))?;
        let c_act = grow(&mut s.cond_silu, dm);
        c_act.copy_from_slice(cvec);
        ops::silu_in_place(isa, c_act).map_err(ForwardError::ops("dit conditioning"))?;
        let c_act = &s.cond_silu[..dm];
        for block in &self.blocks {
            block.forward(isa, &mut s.x[..n * dm], n, c_act, &mut s.block)?;
        }
        // Final layer: linear(LN(x) (1 + scale) + shift), then unpatchify.
        let b = &mut s.block;
        let modulation = grow(&mut b.modulation, 2 * dm);
        self.final_modulation.forward(
            isa,
            1,
            c_act,
            dm,
            modulation,
            2 * dm,
            Epilogue::default(),
        )?;
        let (shift, scale) = modulation.split_at(dm);
        let normed = grow(&mut b.normed, n * dm);
        ops::layer_norm(
            isa,
            &s.x[..n * dm],
            normed,
            n,
            dm,
            EPS,
            LnAffine::Modulate { scale, shift },
        )
        .map_err(ForwardError::ops("dit.final_layer"))?;
        let p = self.patch;
        let width = p * p * c;
        let y = grow(&mut s.out, n * width);
        self.final_linear
            .forward(isa, n, normed, dm, y, width, Epilogue::default())?;
        let [h, w, _] = self.triplane;
        let tw = self.tokens[1];
        for (token, row) in y.chunks_exact(width).enumerate() {
            let (r, sc) = (token / tw, token % tw);
            for pi in 0..p {
                for pj in 0..p {
                    let (cr, cc) = (r * p + pi, sc * p + pj);
                    let dst = &mut out[(cr * sw + cc) * c..][..c];
                    if cr >= h && cc >= w {
                        dst.fill(0.0);
                    } else {
                        dst.copy_from_slice(&row[(pi * p + pj) * c..][..c]);
                    }
                }
            }
        }
        Ok(())
    }
}
