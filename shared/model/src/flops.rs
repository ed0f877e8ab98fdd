//! Parameters, FLOPs and activation-memory estimates per stage (`flowssc model-info`).
//!
//! FLOPs count multiply-adds of Linear, Conv, attention matmuls and bilinear taps as 2 each;
//! softmax, norms and activations are not counted. Activation memory is the peak of the live f32
//! tensors in each stage (inputs, outputs and held skips), with attention tiled (no T x T scores
//! materialised) and the label heads' argmax fused (no full-resolution logits).

use serde::Serialize;

use crate::config::{AttentionMode, ModelConfig};
use crate::weights::spec::{expected_tensors, param_count};

/// The four inference stages, in pipeline order.
pub const STAGES: [&str; 4] = ["coarse", "vae_encoder", "dit_step", "vae_decoder"];

/// Cost of one stage.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StageCost {
    /// Parameters used by the stage.
    pub params: usize,
    /// FLOPs of one invocation.
    pub flops: f64,
    /// Peak live activations in bytes (f32).
    pub activation_bytes: usize,
}

/// Costs of all stages of a config.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelCost {
    /// Built-in coarse predictor (image to labels).
    pub coarse: StageCost,
    /// VAE encoder (labels to latent), at `expected-tokens` non-empty voxels.
    pub vae_encoder: StageCost,
    /// One DiT evaluation (one sampler step).
    pub dit_step: StageCost,
    /// VAE decoder (latent to labels).
    pub vae_decoder: StageCost,
}

impl ModelCost {
    /// The costs in [`STAGES`] order.
    pub fn stages(&self) -> [(&'static str, StageCost); 4] {
        [
            ("coarse", self.coarse),
            ("vae_encoder", self.vae_encoder),
            ("dit_step", self.dit_step),
            ("vae_decoder", self.vae_decoder),
        ]
    }

    /// FLOPs of a whole frame with `steps` sampler steps (the encoder runs once, on the coarse
    /// labels).
    pub fn frame_flops(&self, steps: u32) -> f64 {
        self.coarse.flops
            + self.vae_encoder.flops
            + f64::from(steps) * self.dit_step.flops
            + self.vae_decoder.flops
    }
}

const F32: usize = 4;

/// Costs of every stage of a (valid) config.
pub fn model_cost(cfg: &ModelConfig) -> ModelCost {
    let specs = expected_tensors(cfg);
    let p = |prefix: &str| param_count(&specs, prefix);
    let vae_shared = p("vae.latent_");
    ModelCost {
        coarse: StageCost {
            params: p("coarse."),
            ..coarse(cfg)
        },
        vae_encoder: StageCost {
            params: p("vae.encoder.") + vae_shared,
            ..encoder(cfg)
        },
        dit_step: StageCost {
            params: p("dit."),
            ..dit(cfg)
        },
        vae_decoder: StageCost {
            params: p("vae.decoder.") + vae_shared,
            ..decoder(cfg)
        },
    }
}

/// Tracks FLOPs and the peak of live activations.
#[derive(Default)]
struct Acc {
    flops: f64,
    peak: usize,
}

impl Acc {
    fn op(&mut self, macs: usize, live_elems: usize) {
        self.flops += 2.0 * macs as f64;
        self.peak = self.peak.max(live_elems * F32);
    }

    fn done(self) -> StageCost {
        StageCost {
            params: 0,
            flops: self.flops,
            activation_bytes: self.peak,
        }
    }
}

fn half_up(n: usize) -> usize {
    n.div_ceil(2)
}

fn coarse(cfg: &ModelConfig) -> StageCost {
    let c = &cfg.coarse;
    let mut a = Acc::default();
    let [mut h, mut w] = c.image;
    let image = h * w * 3;
    let (h1, w1) = (half_up(h), half_up(w));
    a.op(
        h1 * w1 * c.backbone[0] * 3 * 9,
        image + h1 * w1 * c.backbone[0],
    );
    (h, w) = (h1, w1);
    let mut prev = c.backbone[0];
    let mut laterals = 0;
    for (l, &ch) in c.backbone.iter().enumerate() {
        if l > 0 {
            let (h2, w2) = (half_up(h), half_up(w));
            a.op(
                h2 * w2 * ch * prev * 9,
                laterals + h * w * prev + h2 * w2 * ch,
            );
            (h, w) = (h2, w2);
        }
        for _ in 0..c.blocks {
            a.op(2 * h * w * ch * ch * 9, laterals + 3 * h * w * ch);
        }
        a.op(
            h * w * ch * c.lift_dim,
            laterals + h * w * (ch + c.lift_dim),
        );
        laterals += h * w * c.lift_dim;
        prev = ch;
    }
    let v: usize = c.lift_grid.iter().product();
    let f = c.lift_dim;
    let [u0, u1] = c.unet;
    a.op(4 * v * c.backbone.len() * f, laterals + v * f);
    a.op(v * 27 * f * u0, v * (f + u0));
    a.op(v / 8 * 27 * u0 * u1, v * u0 + v / 8 * u1);
    a.op(v / 8 * 27 * u1 * u1, v * u0 + v / 4 * u1);
    a.op(v * u1 * u0, v * u0 * 2 + v / 8 * u1);
    a.op(v * 27 * u0 * u0, v * u0 * 2);
    let g = cfg.num_voxels();
    a.op(g * u0 * cfg.grid.classes, v * u0 + g / F32);
    a.done()
}

fn encoder(cfg: &ModelConfig) -> StageCost {
    let e = &cfg.vae.encoder;
    let (nt, nq, dim, c) = (
        e.expected_tokens,
        cfg.num_queries(),
        e.dim,
        cfg.triplane.channels,
    );
    let hidden = e.ff_mult * dim;
    let mut a = Acc::default();
    // Queries (q0 and to_q(norm_q(q0))) depend on the weights only: computed at load.
    a.op(
        nt * (6 * e.point_freqs + 3) * dim,
        nt * (6 * e.point_freqs + 3 + dim),
    );
    a.op(2 * nt * dim * dim, 3 * nt * dim + 2 * nq * dim);
    let pairs = match e.attention {
        AttentionMode::Global => nq * nt,
        AttentionMode::Local => 3 * (2 * e.local_radius + 1).pow(2) * nt,
    };
    a.op(2 * pairs * dim, 2 * nt * dim + 3 * nq * dim);
    a.op(nq * dim * dim, 3 * nq * dim);
    a.op(
        nq * dim * 2 * hidden + nq * hidden * dim,
        nq * (2 * dim + 3 * hidden),
    );
    a.op(nq * dim * c, nq * (dim + c));
    a.done()
}

fn dit(cfg: &ModelConfig) -> StageCost {
    let m = &cfg.dit;
    let [th, tw] = cfg.token_grid();
    let t = th * tw;
    let (dim, p, c) = (m.dim, m.patch, cfg.triplane.channels);
    let [sh, sw] = cfg.canvas();
    let hidden = m.mlp_ratio * dim;
    let mut a = Acc::default();
    a.op(t * p * p * 2 * c * dim, sh * sw * 2 * c + t * dim);
    a.op(
        2 * (m.freq_dim * dim + dim * dim) + m.depth * dim * 6 * dim + dim * 2 * dim,
        t * dim,
    );
    for _ in 0..m.depth {
        a.op(t * dim * 3 * dim, t * dim * 5);
        a.op(2 * t * t * dim, t * dim * 5);
        a.op(t * dim * dim, t * dim * 3);
        a.op(t * dim * hidden * 2, t * (2 * dim + hidden));
    }
    a.op(t * dim * p * p * c, t * dim * 2 + sh * sw * c * 2);
    a.done()
}

fn decoder(cfg: &ModelConfig) -> StageCost {
    let d = &cfg.vae.decoder;
    let c = cfg.triplane.channels;
    let s: usize = d.sample_size.iter().product();
    let planes = cfg.num_queries() * c;
    let mut a = Acc::default();
    a.op(12 * s * c, planes + s * c);
    let mut width = c;
    for &out in &d.mlp {
        a.op(s * width * out, s * (width + out));
        width = out;
    }
    for &out in &d.convs {
        a.op(s * 27 * width * out, s * (width + out));
        width = out;
    }
    let mut n = s;
    for &out in &d.ups {
        a.op(n * 8 * width * out, n * width + n * 8 * out);
        n *= 8;
        width = out;
    }
    let g = cfg.num_voxels();
    a.op(g * width * cfg.grid.classes, g * width + g / F32);
    a.done()
}
