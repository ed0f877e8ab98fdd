//! One adaLN-Zero DiT block: modulated LayerNorm -> self-attention -> gated residual, then
//! modulated LayerNorm -> MLP -> gated residual.

use flowssc_kernels::Isa;
use flowssc_kernels::attention::{Attention, KeyMask, Precision, Tokens, TokensMut};
use flowssc_kernels::gemm::{Activation, Epilogue, Residual};
use flowssc_kernels::ops::{self, LnAffine};

use super::{BlockScratch, EPS};
use crate::nn::{ForwardError, Linear, Loader, grow};

/// A DiT block's packed weights.
pub(crate) struct Block {
    name: String,
    heads: usize,
    precision: Precision,
    modulation: Linear,
    qkv: Linear,
    proj: Linear,
    fc1: Linear,
    fc2: Linear,
}

impl Block {
    pub(crate) fn new(
        weights: &Loader<'_>,
        prefix: &str,
        heads: usize,
        precision: Precision,
    ) -> Result<Self, ForwardError> {
        Ok(Block {
            name: prefix.to_string(),
            heads,
            precision,
            modulation: weights.linear(&format!("{prefix}.adaLN_modulation.1"), true)?,
            qkv: weights.linear(&format!("{prefix}.attn.qkv"), true)?,
            proj: weights.linear(&format!("{prefix}.attn.proj"), true)?,
            fc1: weights.linear(&format!("{prefix}.mlp.fc1"), true)?,
            fc2: weights.linear(&format!("{prefix}.mlp.fc2"), true)?,
        })
    }

    /// Updates the token matrix `x` (`[n, dim]`) in place, conditioned on `silu(c)` = `c_act`.
    pub(crate) fn forward(
        &self,
        isa: Isa,
        x: &mut [f32],
        n: usize,
        c_act: &[f32],
        s: &mut BlockScratch,
    ) -> Result<(), ForwardError> {
        let dm = c_act.len();
        let modulation = grow(&mut s.modulation, 6 * dm);
        self.modulation
            .forward(isa, 1, c_act, dm, modulation, 6 * dm, Epilogue::default())?;
        let chunk = |i: usize| &modulation[i * dm..(i + 1) * dm];
        let (sh1, sc1, g1, sh2, sc2, g2) =
            (chunk(0), chunk(1), chunk(2), chunk(3), chunk(4), chunk(5));
        let ln_err = ForwardError::ops;
        // x += g1 * proj(MHSA(qkv(LN(x) (1 + sc1) + sh1)))
        let normed = grow(&mut s.normed, n * dm);
        ops::layer_norm(
            isa,
            x,
            normed,
            n,
            dm,
            EPS,
            LnAffine::Modulate {
                scale: sc1,
                shift: sh1,
            },
        )
        .map_err(ln_err(&self.name))?;
        let qkv = grow(&mut s.qkv, n * 3 * dm);
        self.qkv
            .forward(isa, n, normed, dm, qkv, 3 * dm, Epilogue::default())?;
        let attn = grow(&mut s.attn, n * dm);
        let problem =
            Attention::new(self.heads, dm / self.heads, n, n).with_precision(self.precision);
        let workspace = grow(&mut s.workspace, problem.workspace_len(isa));
        problem
            .run(
                isa,
                Tokens::new(qkv, 3 * dm),
                Tokens::new(&qkv[dm..], 3 * dm),
                Tokens::new(&qkv[2 * dm..], 3 * dm),
                KeyMask::All,
                TokensMut::new(attn, dm),
                workspace,
            )
            .map_err(ForwardError::attention(&self.name))?;
        let gated = Epilogue::default()
            .with_scale_shift(Some(g1), None)
            .with_residual(Residual::InPlace);
        self.proj.forward(isa, n, attn, dm, x, dm, gated)?;
        // x += g2 * fc2(gelu(fc1(LN(x) (1 + sc2) + sh2)))
        ops::layer_norm(
            isa,
            x,
            normed,
            n,
            dm,
            EPS,
            LnAffine::Modulate {
                scale: sc2,
                shift: sh2,
            },
        )
        .map_err(ln_err(&self.name))?;
        let hidden_dim = self.fc1.out_dim();
        let hidden = grow(&mut s.hidden, n * hidden_dim);
        self.fc1.forward(
            isa,
            n,
            normed,
            dm,
            hidden,
            hidden_dim,
            Epilogue::default().with_activation(Activation::GeluTanh),
        )?;
        let gated = Epilogue::default()
            .with_scale_shift(Some(g2), None)
            .with_residual(Residual::InPlace);
        self.fc2.forward(isa, n, hidden, hidden_dim, x, dm, gated)
    }
}
