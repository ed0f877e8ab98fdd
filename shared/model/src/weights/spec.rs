//! The list of every tensor a config expects: names (= PyTorch state-dict keys) and shapes.

use crate::config::ModelConfig;

/// What a tensor is, which decides how it is randomly initialised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TensorRole {
    /// Linear or Conv weight `[out, in, k...]`; `gain` scales `1/sqrt(fan_in)`.
    Weight {
        /// Multiplier of the `1/sqrt(fan_in)` standard deviation.
        gain: f32,
    },
    /// ConvTranspose3d weight `[in, out, k...]` (fan-in = in channels).
    TransposedWeight,
    /// Embedding table `[num, dim]`.
    Embedding,
    /// Bias of a Linear or Conv; `class0_offset` is added to element 0 (label heads).
    Bias {
        /// Offset added to element 0 (label heads: `init.empty-bias`), else 0.
        class0_offset: f32,
    },
    /// LayerNorm scale (around 1).
    NormWeight,
    /// LayerNorm shift (around 0).
    NormBias,
    /// Per-channel latent mean.
    LatentMean,
    /// Per-channel latent std (positive).
    LatentStd,
}

/// One expected tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorSpec {
    /// State-dict key, e.g. `dit.blocks.0.attn.qkv.weight`.
    pub name: String,
    /// Shape in PyTorch layout.
    pub shape: Vec<usize>,
    /// Initialisation role.
    pub role: TensorRole,
}

impl TensorSpec {
    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// Gain of the adaLN modulation and final linear layers (zero-initialised by a trainer).
const ZERO_INIT_GAIN: f32 = 1.0;

#[derive(Default)]
struct Builder(Vec<TensorSpec>);

impl Builder {
    fn push(&mut self, name: String, shape: Vec<usize>, role: TensorRole) {
        self.0.push(TensorSpec { name, shape, role });
    }

    fn linear(&mut self, name: &str, out: usize, inp: usize, bias: bool) {
        self.linear_gain(name, out, inp, bias, 1.0);
    }

    fn linear_gain(&mut self, name: &str, out: usize, inp: usize, bias: bool, gain: f32) {
        self.push(
            format!("{name}.weight"),
            vec![out, inp],
            TensorRole::Weight { gain },
        );
        if bias {
            self.bias(name, out, 0.0);
        }
    }

    fn bias(&mut self, name: &str, out: usize, class0_offset: f32) {
        self.push(
            format!("{name}.bias"),
            vec![out],
            TensorRole::Bias { class0_offset },
        );
    }

    fn conv(&mut self, name: &str, out: usize, inp: usize, kernel: &[usize]) {
        let mut shape = vec![out, inp];
        shape.extend_from_slice(kernel);
        self.push(
            format!("{name}.weight"),
            shape,
            TensorRole::Weight { gain: 1.0 },
        );
        self.bias(name, out, 0.0);
    }

    fn conv_transpose(&mut self, name: &str, inp: usize, out: usize, k: usize, class0: f32) {
        self.push(
            format!("{name}.weight"),
            vec![inp, out, k, k, k],
            TensorRole::TransposedWeight,
        );
        self.bias(name, out, class0);
    }

    fn layer_norm(&mut self, name: &str, dim: usize) {
        self.push(format!("{name}.weight"), vec![dim], TensorRole::NormWeight);
        self.push(format!("{name}.bias"), vec![dim], TensorRole::NormBias);
    }
}

/// Every tensor the config expects, in a fixed order (the order `init` draws them in).
pub fn expected_tensors(cfg: &ModelConfig) -> Vec<TensorSpec> {
    let mut b = Builder::default();
    vae_tensors(&mut b, cfg);
    coarse_tensors(&mut b, cfg);
    dit_tensors(&mut b, cfg);
    b.0
}

fn vae_tensors(b: &mut Builder, cfg: &ModelConfig) {
    let c = cfg.triplane.channels;
    let k = cfg.grid.classes;
    let e = &cfg.vae.encoder;
    let dim = e.dim;
    b.push("vae.latent_mean".into(), vec![c], TensorRole::LatentMean);
    b.push("vae.latent_std".into(), vec![c], TensorRole::LatentStd);
    let p = "vae.encoder";
    b.push(
        format!("{p}.class_embed.weight"),
        vec![k, dim],
        TensorRole::Embedding,
    );
    b.linear(
        &format!("{p}.point_embed"),
        dim,
        6 * e.point_freqs + 3,
        true,
    );
    b.linear(
        &format!("{p}.query_embed"),
        dim,
        4 * e.plane_freqs + 2,
        true,
    );
    b.push(
        format!("{p}.plane_embed.weight"),
        vec![3, dim],
        TensorRole::Embedding,
    );
    b.layer_norm(&format!("{p}.norm_q"), dim);
    b.layer_norm(&format!("{p}.norm_kv"), dim);
    for name in ["to_q", "to_k", "to_v"] {
        b.linear(&format!("{p}.attn.{name}"), dim, dim, false);
    }
    b.linear(&format!("{p}.attn.to_out"), dim, dim, true);
    b.layer_norm(&format!("{p}.norm_ff"), dim);
    let hidden = e.ff_mult * dim;
    b.linear(&format!("{p}.ff.proj_in"), 2 * hidden, dim, true);
    b.linear(&format!("{p}.ff.proj_out"), dim, hidden, true);
    b.linear(&format!("{p}.mean"), c, dim, true);
    b.linear(&format!("{p}.logvar"), c, dim, true);

    let d = &cfg.vae.decoder;
    let p = "vae.decoder";
    let mut width = c;
    for (i, &out) in d.mlp.iter().enumerate() {
        b.linear(&format!("{p}.mlp.{i}"), out, width, true);
        width = out;
    }
    for (i, &out) in d.convs.iter().enumerate() {
        b.conv(&format!("{p}.convs.{i}"), out, width, &[3, 3, 3]);
        width = out;
    }
    for (i, &out) in d.ups.iter().enumerate() {
        b.conv_transpose(&format!("{p}.ups.{i}"), width, out, 2, 0.0);
        width = out;
    }
    b.push(
        format!("{p}.head.weight"),
        vec![k, width, 1, 1, 1],
        TensorRole::Weight { gain: 1.0 },
    );
    b.bias(&format!("{p}.head"), k, cfg.init.empty_bias);
}

fn coarse_tensors(b: &mut Builder, cfg: &ModelConfig) {
    let c = &cfg.coarse;
    let ch = &c.backbone;
    b.conv("coarse.backbone.stem", ch[0], 3, &[3, 3]);
    for (l, &width) in ch.iter().enumerate() {
        let p = format!("coarse.backbone.levels.{l}");
        if l > 0 {
            b.conv(&format!("{p}.down"), width, ch[l - 1], &[3, 3]);
        }
        for blk in 0..c.blocks {
            b.conv(&format!("{p}.blocks.{blk}.conv1"), width, width, &[3, 3]);
            b.conv(&format!("{p}.blocks.{blk}.conv2"), width, width, &[3, 3]);
        }
    }
    for (l, &width) in ch.iter().enumerate() {
        b.conv(&format!("coarse.lateral.{l}"), c.lift_dim, width, &[1, 1]);
    }
    let [u0, u1] = c.unet;
    let k3 = [3, 3, 3];
    b.conv("coarse.unet.enc0", u0, c.lift_dim, &k3);
    b.conv("coarse.unet.down", u1, u0, &k3);
    b.conv("coarse.unet.enc1", u1, u1, &k3);
    b.conv_transpose("coarse.unet.up", u1, u0, 2, 0.0);
    b.conv("coarse.unet.dec0", u0, u0, &k3);
    let f = cfg.coarse_factor();
    b.conv_transpose("coarse.head", u0, cfg.grid.classes, f, cfg.init.empty_bias);
}

fn dit_tensors(b: &mut Builder, cfg: &ModelConfig) {
    let m = &cfg.dit;
    let (dim, p, c) = (m.dim, m.patch, cfg.triplane.channels);
    b.conv("dit.x_embed", dim, 2 * c, &[p, p]);
    for emb in ["t_embedder", "d_embedder"] {
        b.linear(&format!("dit.{emb}.mlp.0"), dim, m.freq_dim, true);
        b.linear(&format!("dit.{emb}.mlp.2"), dim, dim, true);
    }
    for i in 0..m.depth {
        let q = format!("dit.blocks.{i}");
        b.linear_gain(
            &format!("{q}.adaLN_modulation.1"),
            6 * dim,
            dim,
            true,
            ZERO_INIT_GAIN,
        );
        b.linear(&format!("{q}.attn.qkv"), 3 * dim, dim, true);
        b.linear(&format!("{q}.attn.proj"), dim, dim, true);
        b.linear(&format!("{q}.mlp.fc1"), m.mlp_ratio * dim, dim, true);
        b.linear(&format!("{q}.mlp.fc2"), dim, m.mlp_ratio * dim, true);
    }
    let q = "dit.final_layer";
    b.linear_gain(
        &format!("{q}.adaLN_modulation.1"),
        2 * dim,
        dim,
        true,
        ZERO_INIT_GAIN,
    );
    b.linear_gain(&format!("{q}.linear"), p * p * c, dim, true, ZERO_INIT_GAIN);
}

/// Total parameters of the tensors whose name starts with `prefix`.
pub fn param_count(specs: &[TensorSpec], prefix: &str) -> usize {
    specs
        .iter()
        .filter(|s| s.name.starts_with(prefix))
        .map(TensorSpec::numel)
        .sum()
}
