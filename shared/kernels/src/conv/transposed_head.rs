//! The fused label head of an upsampling decoder: a transposed convolution with kernel =
//! stride (`C -> classes`, every input voxel becomes `fX x fY x fZ` children) followed by the
//! argmax over classes, so the `classes x children x voxels` logits never exist.
//!
//! # Computation
//! Per input x-slab (one rayon task, the output planes of its children are contiguous), the
//! features are transposed into blocks of 16 voxels, `[block][step][16]` (steps = channels, or
//! bf16 channel pairs), held by the caller's [`ConvWorkspace`]. For every child offset the
//! microkernel broadcasts one weight per class and step against the 16 voxels of a block, keeps
//! one accumulator per class in registers, and takes the argmax lane by lane
//! ([`super::transposed_head_micro`]). No lane is wasted on padded classes, the bf16 input is
//! converted once per call (not once per child), and each label byte is written once.
//!
//! Labels equal bit for bit those of an [`super::ArgmaxHead`] per child offset on the same
//! dispatch path (same products, same order, same tie rule).

use rayon::prelude::*;

use super::bf16::ConvWorkspace;
use super::error::{ConvError, check_isa, check_len};
use super::head::MAX_CLASSES;
use super::pack::{WeightDtype, bf16_bits, bias_or_zeros, widen_pair_rows};
use super::transposed_head_micro::{
    CLASS_ALIGN, HeadArgs, HeadKernel, LANES, bf16_head_kernel, f32_head_kernel,
};
use crate::Isa;

/// Blocks of 16 voxels run back to back for one child, so the child's weights stay in L1.
const GROUP_BLOCKS: usize = 8;

/// Packed weights `[child][step][padded classes]`.
#[derive(Clone, Debug)]
enum HeadWeights {
    F32(Vec<f32>),
    Bf16(Vec<u32>),
}

/// A fused `ConvTranspose3d (kernel = stride = factor, C -> classes) + argmax` label head.
///
/// Ties resolve to the lowest class index and a NaN logit wins over every number (its first
/// occurrence), `torch.argmax`'s semantics, as for [`super::ArgmaxHead`].
#[derive(Clone, Debug)]
pub struct TransposedArgmaxHead {
    channels: usize,
    classes: usize,
    padded_classes: usize,
    factor: [usize; 3],
    weights: HeadWeights,
    bias: Vec<f32>,
    /// bf16 weights widened to the f32 layout (exact), made on the first call that needs them.
    widened: std::sync::OnceLock<Vec<f32>>,
}

/// Where one slab task reads and writes.
struct Slab<'a, E> {
    /// The slab's feature rows, `[voxels][steps]`.
    rows: &'a [E],
    /// Its transposed blocks, `[block][steps][LANES]`.
    planar: &'a mut [E],
    /// Its output planes, `[fX][Y fY][Z fZ]`.
    labels: &'a mut [u8],
}

impl TransposedArgmaxHead {
    /// Packs PyTorch `ConvTranspose3d` weights `[channels][classes][fX][fY][fZ]` (kernel =
    /// stride = `factor`) and an optional bias (zeros when `None`); `classes` must be in
    /// `1 ..= 256`.
    pub fn new(
        channels: usize,
        classes: usize,
        factor: [usize; 3],
        weights: &[f32],
        bias: Option<&[f32]>,
        dtype: WeightDtype,
    ) -> Result<Self, ConvError> {
        const OP: &str = "transposed argmax head pack";
        let bad = |what, expected, found| ConvError::Parameter {
            op: OP,
            what,
            expected,
            found,
        };
        if channels == 0 {
            return Err(bad("channels", ">= 1", 0));
        }
        if !(1..=MAX_CLASSES).contains(&classes) {
            return Err(bad("classes", "1 ..= 256", classes));
        }
        if let Some(&f) = factor.iter().find(|&&f| f == 0) {
            return Err(bad("factor", ">= 1 per axis", f));
        }
        let children: usize = factor.iter().product();
        check_len(OP, "weights", channels * classes * children, weights.len())?;
        let bias = bias_or_zeros(OP, bias, classes)?;
        let padded_classes = classes.div_ceil(CLASS_ALIGN) * CLASS_ALIGN;
        let w = |child: usize, c: usize, k: usize| {
            if c < channels && k < classes {
                weights[(c * classes + k) * children + child]
            } else {
                0.0
            }
        };
        let weights = match dtype {
            WeightDtype::F32 => HeadWeights::F32(
                (0..children)
                    .flat_map(|child| {
                        (0..channels)
                            .flat_map(move |c| (0..padded_classes).map(move |k| (c, k)))
                            .map(move |(c, k)| w(child, c, k))
                    })
                    .collect(),
            ),
            WeightDtype::Bf16 => {
                let pairs = channels.div_ceil(2);
                HeadWeights::Bf16(
                    (0..children)
                        .flat_map(|child| {
                            (0..pairs)
                                .flat_map(move |p| (0..padded_classes).map(move |k| (p, k)))
                                .map(move |(p, k)| {
                                    let lo = bf16_bits(w(child, 2 * p, k));
                                    let hi = bf16_bits(w(child, 2 * p + 1, k));
                                    u32::from(lo) | (u32::from(hi) << 16)
                                })
                        })
                        .collect(),
                )
            }
        };
        Ok(TransposedArgmaxHead {
            channels,
            classes,
            padded_classes,
            factor,
            weights,
            bias,
            widened: std::sync::OnceLock::new(),
        })
    }

    /// The bf16 pair words `[child][pair][padded classes]` widened to the f32 layout
    /// `[child][channel][padded classes]` (every bf16 is an f32: exact), once.
    fn widened_f32(&self, words: &[u32]) -> &[f32] {
        self.widened
            .get_or_init(|| widen_pair_rows(words, self.channels, self.padded_classes))
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.classes
    }

    /// Input channels.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Label grid dims for input dims `[X, Y, Z]`: `input_dims * factor`.
    pub fn output_dims(&self, input_dims: [usize; 3]) -> [usize; 3] {
        std::array::from_fn(|a| input_dims[a] * self.factor[a])
    }

    /// Labels every child voxel: `features` is `[X][Y][Z][channels]` with `dims = [X, Y, Z]`,
    /// `labels` the `[fX X][fY Y][fZ Z]` grid ([`TransposedArgmaxHead::output_dims`]).
    pub fn forward(
        &self,
        isa: Isa,
        features: &[f32],
        dims: [usize; 3],
        labels: &mut [u8],
        workspace: &mut ConvWorkspace,
    ) -> Result<(), ConvError> {
        const OP: &str = "transposed argmax head forward";
        check_isa(OP, isa)?;
        let voxels: usize = dims.iter().product();
        let children: usize = self.factor.iter().product();
        check_len(OP, "features", voxels * self.channels, features.len())?;
        check_len(OP, "labels", voxels * children, labels.len())?;
        if voxels == 0 {
            return Ok(());
        }
        let planar_words = dims[0] * (dims[1] * dims[2]).div_ceil(LANES) * LANES;
        match &self.weights {
            HeadWeights::F32(w) => {
                let planar = workspace.planar(planar_words * self.channels);
                let planar: &mut [f32] = bytemuck::cast_slice_mut(planar);
                let kernel = f32_head_kernel(isa);
                self.run(kernel, w, features, self.channels, planar, dims, labels);
            }
            HeadWeights::Bf16(w) if matches!(isa, Isa::Avx2 | Isa::Avx512) => {
                // No `vdpbf16ps`: the f32 kernel on the widened weights and the features rounded
                // to bf16 (the products are exact in f32, so the labels are the bf16 path's).
                let widened = self.widened_f32(w);
                let (rounded, planar) =
                    workspace.rounded_with_planar(features, planar_words * self.channels);
                let kernel = f32_head_kernel(isa);
                self.run(
                    kernel,
                    widened,
                    rounded,
                    self.channels,
                    planar,
                    dims,
                    labels,
                );
            }
            HeadWeights::Bf16(w) => {
                let pairs = self.channels.div_ceil(2);
                let (rows, planar) = workspace.convert_with_planar(
                    isa,
                    features,
                    self.channels,
                    planar_words * pairs,
                );
                let kernel = bf16_head_kernel(isa);
                self.run(kernel, w, rows, pairs, planar, dims, labels);
            }
        }
        Ok(())
    }

    /// One task per input x-slab: transpose its features, then label its children.
    #[allow(clippy::too_many_arguments)]
    fn run<E: Copy + Default + Send + Sync>(
        &self,
        kernel: HeadKernel<E>,
        weights: &[E],
        rows: &[E],
        steps: usize,
        planar: &mut [E],
        dims: [usize; 3],
        labels: &mut [u8],
    ) {
        let slab_voxels = dims[1] * dims[2];
        let blocks = slab_voxels.div_ceil(LANES);
        let out_slab = self.output_dims(dims)[1..].iter().product::<usize>() * self.factor[0];
        rows.par_chunks(slab_voxels * steps)
            .zip(planar.par_chunks_mut(blocks * LANES * steps))
            .zip(labels.par_chunks_mut(out_slab))
            .for_each(|((rows, planar), labels)| {
                let slab = Slab {
                    rows,
                    planar,
                    labels,
                };
                self.run_slab(kernel, weights, steps, dims, slab);
            });
    }

    /// Transposes one slab's feature rows into blocks and labels all its children.
    fn run_slab<E: Copy + Default>(
        &self,
        kernel: HeadKernel<E>,
        weights: &[E],
        steps: usize,
        dims: [usize; 3],
        slab: Slab<'_, E>,
    ) {
        let Slab {
            rows,
            planar,
            labels,
        } = slab;
        let [_, y, z] = dims;
        let [f0, f1, f2] = self.factor;
        let (gy, gz) = (y * f1, z * f2);
        let voxels = y * z;
        let block_len = steps * LANES;
        for (b, block) in planar.chunks_exact_mut(block_len).enumerate() {
            for lane in 0..LANES {
                let v = b * LANES + lane;
                let row = rows.get(v * steps..(v + 1) * steps);
                for s in 0..steps {
                    block[s * LANES + lane] = row.map_or(E::default(), |row| row[s]);
                }
            }
        }
        let child_len = steps * self.padded_classes;
        let blocks = voxels.div_ceil(LANES);
        let mut base = [0_usize; GROUP_BLOCKS * LANES];
        for group in (0..blocks).step_by(GROUP_BLOCKS) {
            // Where voxel `group * LANES + i` puts child (0, 0, 0) in the slab's planes.
            let first = group * LANES;
            let (mut j, mut k) = (first / z, first % z);
            for slot in base.iter_mut().take(voxels - first) {
                *slot = (j * f1) * gz + k * f2;
                k += 1;
                if k == z {
                    k = 0;
                    j += 1;
                }
            }
            for child in 0..f0 * f1 * f2 {
                let (dx, dy, dz) = (child / (f1 * f2), (child / f2) % f1, child % f2);
                let child_offset = (dx * gy + dy) * gz + dz;
                let args = |b: usize| HeadArgs {
                    feat: planar[b * block_len..].as_ptr(),
                    steps,
                    weights: weights[child * child_len..].as_ptr(),
                    classes: self.classes,
                    padded_classes: self.padded_classes,
                    bias: self.bias.as_ptr(),
                };
                for b in group..blocks.min(group + GROUP_BLOCKS) {
                    // SAFETY: block `b` holds `steps * LANES` elements, the child's weights
                    // `steps * padded_classes`, the bias `classes` floats; the kernel was chosen
                    // for a dispatch path this CPU supports (checked by `forward`).
                    let block_labels = unsafe { kernel(&args(b)) };
                    let valid = LANES.min(voxels - b * LANES);
                    let base = &base[(b - group) * LANES..][..valid];
                    for (&base, &label) in base.iter().zip(&block_labels) {
                        labels[base + child_offset] = label;
                    }
                }
            }
        }
    }
}
