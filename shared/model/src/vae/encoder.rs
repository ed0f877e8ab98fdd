//! VAE encoder: non-empty voxels become tokens, triplane queries cross-attend to them
//! (spec section 2).

use flowssc_kernels::Isa;
use flowssc_kernels::attention::{Attention, KeyMask, Precision, Tokens, TokensMut};
use flowssc_kernels::gemm::{Epilogue, Residual};
use flowssc_kernels::ops;

use super::centre;
use super::local::{self, Absorbed};
use super::tokens::{TokenTables, TokenWeights};
use crate::ModelConfig;
use crate::config::{AttentionMode, RuntimeDtype};
use crate::nn::{ForwardError, LayerNorm, Linear, Loader, grow};

const EPS: f32 = 1e-6;

/// The VecSet encoder with its packed weights, the precomputed queries and grow-once scratch.
pub struct Encoder {
    grid: [usize; 3],
    triplane: [usize; 3],
    dim: usize,
    heads: usize,
    point_freqs: usize,
    classes: usize,
    channels: usize,
    radius: usize,
    precision: Precision,
    /// `q0 = query_embed(fourier) + plane_embed` `[Nq, E]` (weights only).
    q0: Vec<f32>,
    /// `to_q(norm_q(q0))` `[Nq, E]` (weights only).
    q: Vec<f32>,
    class_embed: Vec<f32>,
    point_embed: Linear,
    norm_kv: LayerNorm,
    to_kv: Linear,
    to_out: Linear,
    norm_ff: LayerNorm,
    proj_in: Linear,
    proj_out: Linear,
    mean: Linear,
    latent_mean: Vec<f32>,
    latent_std: Vec<f32>,
    /// The local-window path's token tables and absorbed projections (local mode only).
    local: Option<LocalParts>,
    scratch: Scratch,
}

/// What the local-window path precomputes at load (see `local.rs` and `tokens.rs`).
struct LocalParts {
    tables: TokenTables,
    absorbed: Absorbed,
}

#[derive(Default)]
struct Scratch {
    points: Vec<f32>,
    ijk: Vec<[u32; 3]>,
    /// Class index of every token.
    classes: Vec<u8>,
    feat: Vec<f32>,
    tokens: Vec<f32>,
    normed: Vec<f32>,
    kv: Vec<f32>,
    attn: Vec<f32>,
    workspace: Vec<f32>,
    h1: Vec<f32>,
    ff_in: Vec<f32>,
    hidden: Vec<f32>,
    /// Token buckets of the local-window attention.
    windows: local::Windows,
}

impl Encoder {
    /// Builds the encoder from `vae.encoder.*` and `vae.latent_*` of a validated weight file.
    pub fn new(cfg: &ModelConfig, weights: &Loader<'_>) -> Result<Self, ForwardError> {
        let e = &cfg.vae.encoder;
        let isa = Isa::active();
        let p = "vae.encoder";
        let query_embed = weights.linear(&format!("{p}.query_embed"), true)?;
        let plane_embed = weights.vec(&format!("{p}.plane_embed.weight"))?;
        let q0 = initial_queries(cfg, isa, &query_embed, &plane_embed)?;
        let norm_q = weights.layer_norm(&format!("{p}.norm_q"), EPS)?;
        let to_q = weights.linear(&format!("{p}.attn.to_q"), false)?;
        let nq = cfg.num_queries();
        let mut normed = vec![0.0; q0.len()];
        norm_q.forward(isa, &q0, &mut normed, nq)?;
        let mut q = vec![0.0; q0.len()];
        to_q.forward(isa, nq, &normed, e.dim, &mut q, e.dim, Epilogue::default())?;
        let local = match e.attention {
            AttentionMode::Global => None,
            AttentionMode::Local => {
                let token_weights = TokenWeights {
                    point_weight: &weights.vec(&format!("{p}.point_embed.weight"))?,
                    point_bias: &weights.vec(&format!("{p}.point_embed.bias"))?,
                    class_embed: &weights.vec(&format!("{p}.class_embed.weight"))?,
                    gamma: &weights.vec(&format!("{p}.norm_kv.weight"))?,
                    beta: &weights.vec(&format!("{p}.norm_kv.bias"))?,
                };
                let tables = TokenTables::new(
                    cfg.grid.size,
                    e.point_freqs,
                    cfg.grid.classes,
                    &token_weights,
                    EPS,
                )?;
                let wk = weights.vec(&format!("{p}.attn.to_k.weight"))?;
                let wv = weights.vec(&format!("{p}.attn.to_v.weight"))?;
                let absorbed = Absorbed::new(e.heads, e.dim, &q, &wk, &wv);
                Some(LocalParts { tables, absorbed })
            }
        };
        Ok(Encoder {
            grid: cfg.grid.size,
            triplane: cfg.triplane.size,
            dim: e.dim,
            heads: e.heads,
            point_freqs: e.point_freqs,
            classes: cfg.grid.classes,
            channels: cfg.triplane.channels,
            radius: e.local_radius,
            precision: match weights.dtype() {
                RuntimeDtype::F32 => Precision::F32,
                RuntimeDtype::Bf16 => Precision::Bf16,
            },
            q0,
            q,
            class_embed: weights.vec(&format!("{p}.class_embed.weight"))?,
            point_embed: weights.linear(&format!("{p}.point_embed"), true)?,
            norm_kv: weights.layer_norm(&format!("{p}.norm_kv"), EPS)?,
            to_kv: weights.linear_stacked(
                &format!("{p}.attn.to_kv"),
                &[&format!("{p}.attn.to_k"), &format!("{p}.attn.to_v")],
                false,
            )?,
            to_out: weights.linear(&format!("{p}.attn.to_out"), true)?,
            norm_ff: weights.layer_norm(&format!("{p}.norm_ff"), EPS)?,
            proj_in: weights.linear(&format!("{p}.ff.proj_in"), true)?,
            proj_out: weights.linear(&format!("{p}.ff.proj_out"), true)?,
            mean: weights.linear(&format!("{p}.mean"), true)?,
            latent_mean: weights.vec("vae.latent_mean")?,
            latent_std: weights.vec("vae.latent_std")?,
            local,
            scratch: Scratch::default(),
        })
    }

    /// Number of triplane queries (rows of the latent).
    pub fn num_queries(&self) -> usize {
        self.q0.len() / self.dim
    }

    /// Encodes a label grid (`[Gx][Gy][Gz]` class indices, 255 = ignore) into the normalised
    /// latent `z` (`[Nq, C]` in query order). Returns the number of voxel tokens.
    pub fn forward(
        &mut self,
        isa: Isa,
        labels: &[u8],
        z: &mut [f32],
    ) -> Result<usize, ForwardError> {
        let voxels: usize = self.grid.iter().product();
        let nq = self.num_queries();
        check("labels", labels.len(), voxels)?;
        check("latent", z.len(), nq * self.channels)?;
        self.forward_chunked(isa, labels, z, TOKEN_CHUNK)
    }

    /// [`Encoder::forward`] with the token pipeline run `chunk` tokens at a time.
    fn forward_chunked(
        &mut self,
        isa: Isa,
        labels: &[u8],
        z: &mut [f32],
        chunk: usize,
    ) -> Result<usize, ForwardError> {
        let nq = self.num_queries();
        let nt = self.collect_tokens(labels)?;
        let e = self.dim;
        if let Some(local) = &self.local {
            // Local windows: normalised tokens straight from the tables, absorbed projections.
            let s = &mut self.scratch;
            let rows = grow(&mut s.kv, nt * e);
            local
                .tables
                .embed(isa, &s.ijk[..nt], &s.classes[..nt], rows);
            s.windows
                .rebuild(self.grid, self.triplane, self.radius, &s.ijk[..nt]);
            let attn = grow(&mut s.attn, nq * e);
            s.windows.attend(isa, &local.absorbed, rows, attn);
        } else {
            self.token_kv(isa, nt, chunk.max(1))?;
            self.global_attention(isa, nt)?;
        }
        let s = &mut self.scratch;
        let attn = &s.attn[..nq * e];
        // h1 = q0 + to_out(attn)
        let h1 = grow(&mut s.h1, nq * e);
        let residual = Residual::Matrix {
            data: &self.q0,
            ld: e,
        };
        self.to_out.forward(
            isa,
            nq,
            attn,
            e,
            h1,
            e,
            Epilogue::default().with_residual(residual),
        )?;
        // h2 = h1 + proj_out(a * gelu(g)), [a, g] = proj_in(norm_ff(h1)); written over h1.
        let hidden_dim = self.proj_out.in_dim();
        let normed = grow(&mut s.normed, nq * e);
        self.norm_ff.forward(isa, h1, normed, nq)?;
        let ff_in = grow(&mut s.ff_in, nq * 2 * hidden_dim);
        self.proj_in.forward(
            isa,
            nq,
            normed,
            e,
            ff_in,
            2 * hidden_dim,
            Epilogue::default(),
        )?;
        let hidden = grow(&mut s.hidden, nq * hidden_dim);
        for (row, ag) in hidden
            .chunks_exact_mut(hidden_dim)
            .zip(ff_in.chunks_exact(2 * hidden_dim))
        {
            row.copy_from_slice(&ag[hidden_dim..]);
        }
        ops::gelu_tanh_in_place(isa, hidden).map_err(ForwardError::ops("vae.encoder.ff"))?;
        for (row, ag) in hidden
            .chunks_exact_mut(hidden_dim)
            .zip(ff_in.chunks_exact(2 * hidden_dim))
        {
            for (h, &a) in row.iter_mut().zip(&ag[..hidden_dim]) {
                *h *= a;
            }
        }
        self.proj_out.forward(
            isa,
            nq,
            hidden,
            hidden_dim,
            h1,
            e,
            Epilogue::default().with_residual(Residual::InPlace),
        )?;
        // z = (mean(h2) - latent_mean) / latent_std
        self.mean
            .forward(isa, nq, h1, e, z, self.channels, Epilogue::default())?;
        for row in z.chunks_exact_mut(self.channels) {
            for ((v, &m), &sd) in row.iter_mut().zip(&self.latent_mean).zip(&self.latent_std) {
                *v = (*v - m) / sd;
            }
        }
        Ok(nt)
    }

    /// `scratch.attn` (`[Nq, E]`): every query over every token (the paper's attention), from
    /// `scratch.kv` of the `nt` tokens.
    fn global_attention(&mut self, isa: Isa, nt: usize) -> Result<(), ForwardError> {
        let (nq, e) = (self.num_queries(), self.dim);
        let s = &mut self.scratch;
        let attn = grow(&mut s.attn, nq * e);
        let kv = &s.kv[..nt * 2 * e];
        let problem =
            Attention::new(self.heads, e / self.heads, nq, nt).with_precision(self.precision);
        let workspace = grow(&mut s.workspace, problem.workspace_len(isa));
        problem
            .run(
                isa,
                Tokens::new(&self.q, e),
                Tokens::new(kv, 2 * e),
                Tokens::new(&kv[e.min(kv.len())..], 2 * e),
                KeyMask::All,
                TokensMut::new(attn, e),
                workspace,
            )
            .map_err(ForwardError::attention("vae.encoder.attn"))?;
        Ok(())
    }

    /// Collects the non-empty voxels (`scratch.ijk`, `classes`, and for global attention
    /// `points`) in linear-index order; returns `Nt`. Runs of 8 empty voxels are skipped a
    /// word at a time.
    fn collect_tokens(&mut self, labels: &[u8]) -> Result<usize, ForwardError> {
        let [gx, gy, gz] = self.grid;
        let with_points = self.local.is_none();
        let s = &mut self.scratch;
        s.points.clear();
        s.ijk.clear();
        s.classes.clear();
        for (row_index, row) in labels.chunks_exact(gz.max(1)).enumerate() {
            let (i, j) = (row_index / gy, row_index % gy);
            let mut k = 0;
            while k < gz {
                if k + 8 <= gz {
                    let word = u64::from_le_bytes(row[k..k + 8].try_into().unwrap_or([0; 8]));
                    if word == 0 {
                        k += 8;
                        continue;
                    }
                }
                let label = row[k];
                if label != 0 && label != 255 {
                    if usize::from(label) >= self.classes {
                        return Err(ForwardError::Input {
                            what: "labels",
                            expected: format!("class indices < {} or 255", self.classes),
                            found: format!("{label} at voxel {}", row_index * gz + k),
                        });
                    }
                    if with_points {
                        s.points
                            .extend([centre(i, gx), centre(j, gy), centre(k, gz)]);
                    }
                    s.ijk.push([i as u32, j as u32, k as u32]);
                    s.classes.push(label);
                }
                k += 1;
            }
        }
        Ok(s.classes.len())
    }

    /// `scratch.kv` (`[Nt, 2E]` = `[k | v]`) of the `nt` collected tokens:
    /// `to_kv(norm_kv(point_embed(fourier(p)) + class_embed[label]))`, computed
    /// `chunk` ([`TOKEN_CHUNK`]) tokens at a time so that only `kv` is ever token-sized (the Fourier
    /// features, embeddings and normalised rows live in chunk-sized buffers: 1.2 GB less at
    /// paper sizes and 5e5 tokens). Every step is per row, so chunking changes no value.
    fn token_kv(&mut self, isa: Isa, nt: usize, chunk: usize) -> Result<(), ForwardError> {
        let e = self.dim;
        let s = &mut self.scratch;
        let width = ops::fourier_embed_dim(3, self.point_freqs);
        let kv = grow(&mut s.kv, nt * 2 * e);
        for start in (0..nt).step_by(chunk) {
            let rows = chunk.min(nt - start);
            let feat = grow(&mut s.feat, rows * width);
            ops::fourier_embed(
                &s.points[start * 3..(start + rows) * 3],
                3,
                self.point_freqs,
                feat,
            )
            .map_err(ForwardError::ops("vae.encoder.point_embed"))?;
            // Class rows first: the point embedding is accumulated onto them in place.
            let tokens = grow(&mut s.tokens, rows * e);
            for (row, &label) in tokens
                .chunks_exact_mut(e)
                .zip(&s.classes[start..start + rows])
            {
                let c = usize::from(label);
                row.copy_from_slice(&self.class_embed[c * e..(c + 1) * e]);
            }
            self.point_embed.forward(
                isa,
                rows,
                feat,
                width,
                tokens,
                e,
                Epilogue::default().with_residual(Residual::InPlace),
            )?;
            let normed = grow(&mut s.normed, rows * e);
            self.norm_kv.forward(isa, tokens, normed, rows)?;
            self.to_kv.forward(
                isa,
                rows,
                normed,
                e,
                &mut kv[start * 2 * e..(start + rows) * 2 * e],
                2 * e,
                Epilogue::default(),
            )?;
        }
        Ok(())
    }
}

/// Tokens per chunk of the token pipeline (embedding, LayerNorm, K/V projection).
const TOKEN_CHUNK: usize = 16384;

/// `q0 [Nq, E]`: per plane, the 2D Fourier features of the cell centres through `query_embed`,
/// plus the plane's embedding row.
fn initial_queries(
    cfg: &ModelConfig,
    isa: Isa,
    query_embed: &Linear,
    plane_embed: &[f32],
) -> Result<Vec<f32>, ForwardError> {
    let [h, w, d] = cfg.triplane.size;
    let e = cfg.vae.encoder.dim;
    let freqs = cfg.vae.encoder.plane_freqs;
    let width = ops::fourier_embed_dim(2, freqs);
    let nq = cfg.num_queries();
    let mut coords = Vec::with_capacity(nq * 2);
    let mut plane_of = Vec::with_capacity(nq);
    for (pid, (na, nb)) in [(h, w), (h, d), (w, d)].into_iter().enumerate() {
        for a in 0..na {
            for b in 0..nb {
                coords.extend([centre(a, na), centre(b, nb)]);
                plane_of.push(pid);
            }
        }
    }
    let mut feat = vec![0.0; nq * width];
    ops::fourier_embed(&coords, 2, freqs, &mut feat)
        .map_err(ForwardError::ops("vae.encoder.query_embed"))?;
    let mut q0 = vec![0.0; nq * e];
    for (row, &pid) in q0.chunks_exact_mut(e).zip(&plane_of) {
        row.copy_from_slice(&plane_embed[pid * e..(pid + 1) * e]);
    }
    query_embed.forward(
        isa,
        nq,
        &feat,
        width,
        &mut q0,
        e,
        Epilogue::default().with_residual(Residual::InPlace),
    )?;
    Ok(q0)
}

fn check(what: &'static str, found: usize, expected: usize) -> Result<(), ForwardError> {
    if found != expected {
        return Err(ForwardError::Input {
            what,
            expected: format!("{expected} elements"),
            found: format!("{found} elements"),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use flowssc_kernels::Isa;

    use super::Encoder;
    use crate::config::AttentionMode;
    use crate::nn::Loader;
    use crate::{ModelConfig, WeightFile};

    #[test]
    fn token_chunks_of_any_size_give_the_same_latent() {
        for mode in [AttentionMode::Global, AttentionMode::Local] {
            let mut cfg = ModelConfig::preset("tiny").unwrap();
            cfg.vae.encoder.attention = mode;
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("tests/data/tiny_seed0.safetensors");
            let file = WeightFile::open_validated(&path, &cfg).unwrap();
            let mut encoder = Encoder::new(&cfg, &Loader::new(&file, cfg.runtime_dtype())).unwrap();
            // Every 3rd voxel occupied, classes cycling: 2731 tokens.
            let labels: Vec<u8> = (0..cfg.num_voxels())
                .map(|v| if v % 3 == 0 { (v % 19 + 1) as u8 } else { 0 })
                .collect();
            let n = cfg.num_queries() * cfg.triplane.channels;
            let isa = Isa::active();
            let mut whole = vec![0.0f32; n];
            let tokens = encoder
                .forward_chunked(isa, &labels, &mut whole, usize::MAX)
                .unwrap();
            assert_eq!(tokens, cfg.num_voxels().div_ceil(3));
            for chunk in [1, 7, 1000] {
                let mut chunked = vec![f32::NAN; n];
                encoder
                    .forward_chunked(isa, &labels, &mut chunked, chunk)
                    .unwrap();
                assert_eq!(chunked, whole, "{mode:?}, chunks of {chunk} tokens");
            }
        }
    }

    #[test]
    fn token_tables_match_the_fourier_embedding_pipeline() {
        let mut cfg = ModelConfig::preset("tiny").unwrap();
        cfg.vae.encoder.attention = AttentionMode::Local;
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data/tiny_seed0.safetensors");
        let file = WeightFile::open_validated(&path, &cfg).unwrap();
        let mut encoder = Encoder::new(&cfg, &Loader::new(&file, cfg.runtime_dtype())).unwrap();
        let labels: Vec<u8> = (0..cfg.num_voxels())
            .map(|v| if v % 5 < 2 { (v % 19 + 1) as u8 } else { 0 })
            .collect();
        let nt = encoder.collect_tokens(&labels).unwrap();
        assert_eq!(nt, labels.iter().filter(|&&l| l != 0).count());
        // The per-token pipeline of the global path: Fourier features, point_embed, LayerNorm.
        let g = cfg.grid.size;
        let s = &mut encoder.scratch;
        s.points = s.ijk[..nt]
            .iter()
            .flat_map(|v| [0, 1, 2].map(|a| super::centre(v[a] as usize, g[a])))
            .collect();
        let isa = Isa::active();
        encoder.token_kv(isa, nt, usize::MAX).unwrap();
        let e = encoder.dim;
        let want = encoder.scratch.normed[..nt * e].to_vec();
        let mut ours = vec![f32::NAN; nt * e];
        let s = &encoder.scratch;
        let tables = &encoder.local.as_ref().unwrap().tables;
        tables.embed(isa, &s.ijk[..nt], &s.classes[..nt], &mut ours);
        let worst = ours
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst <= 1e-4, "max abs difference {worst}");
        for isa in Isa::ALL.into_iter().filter(|isa| isa.is_supported()) {
            let mut other = vec![f32::NAN; nt * e];
            tables.embed(isa, &s.ijk[..nt], &s.classes[..nt], &mut other);
            assert!(
                other
                    .iter()
                    .zip(&ours)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{isa:?} gives other bits"
            );
        }
    }
}
