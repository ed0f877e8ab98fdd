//! VAE decoder: triplane -> summed bilinear samples -> point MLP -> 3D CNN -> transposed-conv
//! upsampler -> label head with the argmax fused (spec section 3).

use flowssc_kernels::Isa;
use flowssc_kernels::conv::{Activation as ConvActivation, ConvSpec, ConvWorkspace};
use flowssc_kernels::gemm::{Activation, Epilogue};
use flowssc_kernels::ops::{self, Plane, Triplane};

use super::centre;
use super::upsample_head::UpsampleHead;
use crate::ModelConfig;
use crate::nn::{Conv, ConvTranspose, ForwardError, Head, Linear, Loader, grow};

/// The triplane decoder with packed weights and grow-once scratch.
pub struct Decoder {
    triplane: [usize; 3],
    channels: usize,
    sample: [usize; 3],
    grid: [usize; 3],
    latent_mean: Vec<f32>,
    latent_std: Vec<f32>,
    mlp: Vec<Linear>,
    convs: Vec<Conv>,
    ups: Vec<ConvTranspose>,
    head: Head,
    /// The last upsampler and the head as one kernel, for the channel pairs it supports.
    fused: Option<UpsampleHead>,
    /// Normalised sample points `[S, 3]` when the sample grid differs from the triplane.
    points: Vec<f32>,
    scratch: Scratch,
}

#[derive(Default)]
struct Scratch {
    latent: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
    conv: ConvWorkspace,
}

impl Decoder {
    /// Builds the decoder from `vae.decoder.*` and `vae.latent_*`.
    pub fn new(cfg: &ModelConfig, weights: &Loader<'_>) -> Result<Self, ForwardError> {
        let d = &cfg.vae.decoder;
        let p = "vae.decoder";
        let mlp = (0..d.mlp.len())
            .map(|i| weights.linear(&format!("{p}.mlp.{i}"), true))
            .collect::<Result<Vec<_>, _>>()?;
        let mut cin = *d.mlp.last().unwrap_or(&cfg.triplane.channels);
        let mut convs = Vec::new();
        for (i, &cout) in d.convs.iter().enumerate() {
            let spec = ConvSpec::conv3d(cin, cout, [3, 3, 3], [1, 1, 1], [1, 1, 1]);
            convs.push(weights.conv(&format!("{p}.convs.{i}"), spec, ConvActivation::GeluTanh)?);
            cin = cout;
        }
        let ups = (0..d.ups.len())
            .map(|i| weights.conv_transpose(&format!("{p}.ups.{i}"), 2, ConvActivation::GeluTanh))
            .collect::<Result<Vec<_>, _>>()?;
        let fused = match d.ups.len() {
            0 => None,
            n => {
                let up = format!("{p}.ups.{}", n - 1);
                let shape = weights.shape(&format!("{up}.weight"))?;
                UpsampleHead::new(
                    shape[0],
                    shape[1],
                    &weights.vec(&format!("{up}.weight"))?,
                    &weights.vec(&format!("{up}.bias"))?,
                    &weights.vec(&format!("{p}.head.weight"))?,
                    &weights.vec(&format!("{p}.head.bias"))?,
                )
            }
        };
        let sample = d.sample_size;
        let points = if sample == cfg.triplane.size {
            Vec::new()
        } else {
            let mut pts = Vec::with_capacity(sample.iter().product::<usize>() * 3);
            for i in 0..sample[0] {
                for j in 0..sample[1] {
                    for k in 0..sample[2] {
                        pts.extend([
                            centre(i, sample[0]),
                            centre(j, sample[1]),
                            centre(k, sample[2]),
                        ]);
                    }
                }
            }
            pts
        };
        Ok(Decoder {
            triplane: cfg.triplane.size,
            channels: cfg.triplane.channels,
            sample,
            grid: cfg.grid.size,
            latent_mean: weights.vec("vae.latent_mean")?,
            latent_std: weights.vec("vae.latent_std")?,
            mlp,
            convs,
            ups,
            head: weights.head(&format!("{p}.head"))?,
            fused,
            points,
            scratch: Scratch::default(),
        })
    }

    /// Decodes the normalised latent `z` (`[Nq, C]`, query order) into class labels
    /// (`[Gx][Gy][Gz]`).
    pub fn forward(&mut self, isa: Isa, z: &[f32], labels: &mut [u8]) -> Result<(), ForwardError> {
        self.forward_with(isa, z, labels, None, Last::Fused)
    }

    /// [`Decoder::forward`] that also writes the class logits, `[Gx][Gy][Gz][classes]` (the
    /// labels are their argmax, ties to the lowest class). Slower than `forward`: the fused
    /// last-layer kernel, which never stores logits, is not used.
    pub fn forward_logits(
        &mut self,
        isa: Isa,
        z: &[f32],
        labels: &mut [u8],
        logits: &mut [f32],
    ) -> Result<(), ForwardError> {
        let want = labels.len() * self.head.classes();
        if logits.len() != want {
            return Err(ForwardError::Input {
                what: "decoder logits",
                expected: format!("{want} values (voxels x classes)"),
                found: format!("{}", logits.len()),
            });
        }
        self.forward_with(isa, z, labels, Some(logits), Last::Slabs(SLAB_BYTES))
    }

    /// Number of classes of the logits.
    pub fn classes(&self) -> usize {
        self.head.classes()
    }

    /// [`Decoder::forward`] with the last upsampler + head run as `last` says, writing the
    /// logits too when given (always on the slab path).
    fn forward_with(
        &mut self,
        isa: Isa,
        z: &[f32],
        labels: &mut [u8],
        mut logits: Option<&mut [f32]>,
        last_layers: Last,
    ) -> Result<(), ForwardError> {
        let [h, w, d] = self.triplane;
        let c = self.channels;
        let nq = h * w + h * d + w * d;
        if z.len() != nq * c || labels.len() != self.grid.iter().product::<usize>() {
            return Err(ForwardError::Input {
                what: "decoder latent / labels",
                expected: format!(
                    "{} latent values and {} labels",
                    nq * c,
                    self.grid.iter().product::<usize>()
                ),
                found: format!("{} and {}", z.len(), labels.len()),
            });
        }
        let s = &mut self.scratch;
        let m = grow(&mut s.latent, nq * c);
        for (row_out, row_in) in m.chunks_exact_mut(c).zip(z.chunks_exact(c)) {
            for (((o, &v), &sd), &mu) in row_out
                .iter_mut()
                .zip(row_in)
                .zip(&self.latent_std)
                .zip(&self.latent_mean)
            {
                *o = v * sd + mu;
            }
        }
        let (xy, rest) = m.split_at(h * w * c);
        let (xz, yz) = rest.split_at(h * d * c);
        let [sx, sy, sz] = self.sample;
        let samples = sx * sy * sz;
        let f = grow(&mut s.a, samples * c);
        if self.points.is_empty() {
            // Samples at the cell centres: each bilinear tap is exactly one cell.
            for x in 0..sx {
                for y in 0..sy {
                    let fxy = &xy[(x * w + y) * c..][..c];
                    for zz in 0..sz {
                        let fxz = &xz[(x * d + zz) * c..][..c];
                        let fyz = &yz[(y * d + zz) * c..][..c];
                        let out = &mut f[((x * sy + y) * sz + zz) * c..][..c];
                        for ch in 0..c {
                            out[ch] = (fxy[ch] + fxz[ch]) + fyz[ch];
                        }
                    }
                }
            }
        } else {
            let op = ForwardError::ops;
            let planes = Triplane::new(
                Plane::new(xy, h, w, c).map_err(op("decoder planes"))?,
                Plane::new(xz, h, d, c).map_err(op("decoder planes"))?,
                Plane::new(yz, w, d, c).map_err(op("decoder planes"))?,
            )
            .map_err(op("decoder planes"))?;
            ops::sample_triplane(isa, &planes, &self.points, f).map_err(op("decoder sampling"))?;
        }
        // Point MLP with GELU, ping-ponging between the two buffers.
        let (mut cur, mut other) = (&mut s.a, &mut s.b);
        let mut width = c;
        for lin in &self.mlp {
            let out_w = lin.out_dim();
            let out = grow(other, samples * out_w);
            lin.forward(
                isa,
                samples,
                &cur[..samples * width],
                width,
                out,
                out_w,
                Epilogue::default().with_activation(Activation::GeluTanh),
            )?;
            std::mem::swap(&mut cur, &mut other);
            width = out_w;
        }
        let mut dims = self.sample;
        for conv in &self.convs {
            let out_w = conv.out_channels();
            let out = grow(other, samples * out_w);
            conv.forward(isa, &cur[..samples * width], dims, None, out, &mut s.conv)?;
            std::mem::swap(&mut cur, &mut other);
            width = out_w;
        }
        let Some((last, earlier)) = self.ups.split_last() else {
            let voxels: usize = dims.iter().product();
            return self.head.forward_logits(
                isa,
                &cur[..voxels * width],
                labels,
                logits,
                &mut s.conv,
            );
        };
        for up in earlier {
            let out_dims = up.output_dims(dims);
            let n_out: usize = out_dims.iter().product();
            let in_len = dims.iter().product::<usize>() * width;
            let out_w = up.out_channels();
            let out = grow(other, n_out * out_w);
            up.forward(isa, &cur[..in_len], dims, None, out, &mut s.conv)?;
            std::mem::swap(&mut cur, &mut other);
            dims = out_dims;
            width = out_w;
        }
        if let (Some(fused), Last::Fused, None) = (&self.fused, last_layers, &logits) {
            fused.forward(
                isa,
                &cur[..dims.iter().product::<usize>() * width],
                dims,
                labels,
            );
            return Ok(());
        }
        let slab_bytes = match last_layers {
            Last::Slabs(bytes) => bytes,
            Last::Fused => SLAB_BYTES,
        };
        // Otherwise the last upsampler and the head by x-slabs: the full-resolution features
        // (2M voxels x channels, 134-268 MB) never exist, only a cache-sized slab of them. A
        // kernel = stride transposed conv has no overlap, so an input x-slab maps to exactly
        // the output x-rows `[f x0, f x1)`, contiguous in both the features and the labels.
        let [x, y, z] = dims;
        let in_plane = y * z * width;
        let out_plane = last.output_dims([1, y, z]).iter().product::<usize>();
        let out_w = last.out_channels();
        let slab = (slab_bytes / (out_plane * out_w * 4).max(1)).clamp(1, x.max(1));
        for x0 in (0..x).step_by(slab) {
            let xs = slab.min(x - x0);
            let features = grow(other, xs * out_plane * out_w);
            last.forward(
                isa,
                &cur[x0 * in_plane..(x0 + xs) * in_plane],
                [xs, y, z],
                None,
                features,
                &mut s.conv,
            )?;
            let classes = self.head.classes();
            let slab_logits = logits
                .as_deref_mut()
                .map(|l| &mut l[x0 * out_plane * classes..(x0 + xs) * out_plane * classes]);
            self.head.forward_logits(
                isa,
                features,
                &mut labels[x0 * out_plane..(x0 + xs) * out_plane],
                slab_logits,
                &mut s.conv,
            )?;
        }
        Ok(())
    }
}

/// Bytes of full-resolution features per upsampler + head slab (about L2).
const SLAB_BYTES: usize = 1 << 20;

/// How the decoder runs its last upsampler and head.
#[derive(Clone, Copy)]
enum Last {
    /// The fused kernel when it supports the channels, else slabs of [`SLAB_BYTES`].
    Fused,
    /// The transposed-conv and head kernels by x-slabs of about this many feature bytes.
    Slabs(usize),
}

#[cfg(test)]
mod tests {
    use flowssc_kernels::Isa;

    use super::{Decoder, Last};
    use crate::config::RuntimeDtype;
    use crate::nn::Loader;
    use crate::{ModelConfig, WeightFile};

    #[test]
    fn fused_slabs_of_any_size_give_the_same_labels() {
        let cfg = ModelConfig::preset("tiny").unwrap();
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data/tiny_seed0.safetensors");
        let file = WeightFile::open_validated(&path, &cfg).unwrap();
        let mut decoder = Decoder::new(&cfg, &Loader::new(&file, cfg.runtime_dtype())).unwrap();
        let n = cfg.num_queries() * cfg.triplane.channels;
        let z: Vec<f32> = (0..n)
            .map(|i| ((i * 7919) % 201) as f32 / 50.0 - 2.0)
            .collect();
        let isa = Isa::active();
        let mut whole = vec![0u8; cfg.num_voxels()];
        decoder
            .forward_with(isa, &z, &mut whole, None, Last::Slabs(usize::MAX))
            .unwrap();
        let classes = whole
            .iter()
            .collect::<std::collections::BTreeSet<_>>()
            .len();
        assert!(
            classes > 1,
            "the test latent must decode to several classes"
        );
        // One input x-plane per slab, and 3-plane slabs (not a divisor of the 16 planes). An
        // input x-plane of the last upsampler yields 2 output x-rows of the full grid, 8
        // channels (`ups = [8, 8]`) of 4 bytes.
        let plane = 2 * cfg.grid.size[1] * cfg.grid.size[2] * 8 * 4;
        for slab_bytes in [1, 3 * plane] {
            let mut slabbed = vec![255u8; cfg.num_voxels()];
            decoder
                .forward_with(isa, &z, &mut slabbed, None, Last::Slabs(slab_bytes))
                .unwrap();
            assert_eq!(slabbed, whole, "slab of {slab_bytes} bytes");
        }
    }

    #[test]
    fn fused_last_layers_agree_with_the_generic_kernels() {
        for dtype in [RuntimeDtype::F32, RuntimeDtype::Bf16] {
            let mut cfg = ModelConfig::preset("tiny").unwrap();
            cfg.runtime.dtype = dtype.into();
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("tests/data/tiny_seed0.safetensors");
            let file = WeightFile::open_validated(&path, &cfg).unwrap();
            let mut decoder = Decoder::new(&cfg, &Loader::new(&file, dtype)).unwrap();
            assert!(
                decoder.fused.is_some(),
                "tiny's last upsampler (8 -> 8) has a kernel"
            );
            let n = cfg.num_queries() * cfg.triplane.channels;
            let z: Vec<f32> = (0..n)
                .map(|i| ((i * 7919) % 201) as f32 / 50.0 - 2.0)
                .collect();
            let isa = Isa::active();
            let mut generic = vec![0u8; cfg.num_voxels()];
            decoder
                .forward_with(isa, &z, &mut generic, None, Last::Slabs(usize::MAX))
                .unwrap();
            let mut fused = vec![255u8; cfg.num_voxels()];
            decoder
                .forward_with(isa, &z, &mut fused, None, Last::Fused)
                .unwrap();
            let agree = fused.iter().zip(&generic).filter(|(a, b)| a == b).count();
            // f32 weights and activations in the fused kernel; the generic bf16 kernels round
            // both to bf16.
            let min = match dtype {
                RuntimeDtype::F32 => 0.999,
                RuntimeDtype::Bf16 => 0.99,
            };
            assert!(
                agree as f64 >= min * fused.len() as f64,
                "{dtype:?}: {agree} of {} labels agree",
                fused.len()
            );
        }
    }
}
