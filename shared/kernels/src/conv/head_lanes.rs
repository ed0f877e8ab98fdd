//! [`super::ArgmaxHead`] with the voxels on the vector lanes (the AVX2 f32 path without
//! logits): blocks of 16 voxels are transposed to `[channel][16]` and labelled by the
//! transposed head's microkernel, one accumulator per class in registers and the argmax lane by
//! lane. The rows-on-registers conv microkernel it replaces there padded 20 classes to 32
//! columns and took each voxel's argmax in scalar code (0.15 of the FMA peak on a Zen 3).
//!
//! Per voxel the arithmetic is that of the conv microkernel (fused multiply-adds over the
//! channels in increasing order from zero, then the bias, then the first maximum), so the
//! labels are the same bit for bit.

use std::cell::RefCell;

use rayon::prelude::*;

use super::direct::TARGET_TASKS;
use super::transposed_head_micro::{CLASS_ALIGN, HeadArgs, LANES, f32_head_kernel};
use crate::Isa;

/// The head's weights as the lane kernel reads them: `[channel][padded classes]`.
#[derive(Clone, Debug)]
pub(crate) struct LaneWeights {
    weights: Vec<f32>,
    padded_classes: usize,
}

impl LaneWeights {
    /// Rearranges PyTorch's `[classes][channels]`.
    pub(crate) fn new(weights: &[f32], classes: usize, channels: usize) -> Self {
        let padded_classes = classes.div_ceil(CLASS_ALIGN) * CLASS_ALIGN;
        let mut out = vec![0.0; channels * padded_classes];
        for class in 0..classes {
            for ci in 0..channels {
                out[ci * padded_classes + class] = weights[class * channels + ci];
            }
        }
        LaneWeights {
            weights: out,
            padded_classes,
        }
    }
}

thread_local! {
    /// One transposed block per thread, grown once.
    static BLOCK: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Labels `features` (`[voxels][channels]`) into `labels` on `isa` (which the caller checked
/// this CPU supports).
pub(crate) fn label(
    isa: Isa,
    lanes: &LaneWeights,
    bias: &[f32],
    features: &[f32],
    channels: usize,
    labels: &mut [u8],
) {
    let kernel = f32_head_kernel(isa);
    let chunk = labels.len().div_ceil(LANES).div_ceil(TARGET_TASKS) * LANES;
    labels
        .par_chunks_mut(chunk)
        .enumerate()
        .for_each(|(task, labels)| {
            BLOCK.with_borrow_mut(|block| {
                block.resize(channels * LANES, 0.0);
                let first = task * chunk;
                for (b, out) in labels.chunks_mut(LANES).enumerate() {
                    let v0 = first + b * LANES;
                    transpose_block(&features[v0 * channels..], channels, out.len(), block);
                    let args = HeadArgs {
                        feat: block.as_ptr(),
                        steps: channels,
                        weights: lanes.weights.as_ptr(),
                        classes: bias.len(),
                        padded_classes: lanes.padded_classes,
                        bias: bias.as_ptr(),
                    };
                    // SAFETY: the block holds `channels * LANES` floats, the weights
                    // `channels * padded_classes`, the bias `classes`; `isa` is supported.
                    let block_labels = unsafe { kernel(&args) };
                    out.copy_from_slice(&block_labels[..out.len()]);
                }
            });
        });
}

/// Writes `valid` rows of `rows` (each `channels` long) as `block[channel][lane]`; lanes past
/// `valid` are zero.
fn transpose_block(rows: &[f32], channels: usize, valid: usize, block: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if valid == LANES && channels.is_multiple_of(8) && std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above); 16 full rows.
        unsafe { x86::transpose_full(&rows[..LANES * channels], channels, block) };
        return;
    }
    for (lane, row) in rows.chunks_exact(channels).take(valid).enumerate() {
        for (ci, &x) in row.iter().enumerate() {
            block[ci * LANES + lane] = x;
        }
    }
    if valid < LANES {
        for ci in 0..channels {
            block[ci * LANES + valid..(ci + 1) * LANES].fill(0.0);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::LANES;
    use std::arch::x86_64::*;

    /// [`super::transpose_block`] of 16 full rows, `channels` a multiple of 8, in 8 x 8 tiles
    /// of AVX2 shuffles.
    ///
    /// # Safety
    /// The CPU must support AVX2; `rows` holds `16 * channels` floats and `block` as many.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn transpose_full(rows: &[f32], channels: usize, block: &mut [f32]) {
        assert!(rows.len() == LANES * channels && block.len() >= LANES * channels);
        for lane0 in (0..LANES).step_by(8) {
            for c0 in (0..channels).step_by(8) {
                // SAFETY: rows lane0 .. lane0 + 8 and channels c0 .. c0 + 8 lie inside `rows`
                // (asserted), and their transposes inside `block`.
                unsafe {
                    let r: [__m256; 8] = std::array::from_fn(|i| {
                        _mm256_loadu_ps(rows.as_ptr().add((lane0 + i) * channels + c0))
                    });
                    let t = [
                        _mm256_unpacklo_ps(r[0], r[1]),
                        _mm256_unpackhi_ps(r[0], r[1]),
                        _mm256_unpacklo_ps(r[2], r[3]),
                        _mm256_unpackhi_ps(r[2], r[3]),
                        _mm256_unpacklo_ps(r[4], r[5]),
                        _mm256_unpackhi_ps(r[4], r[5]),
                        _mm256_unpacklo_ps(r[6], r[7]),
                        _mm256_unpackhi_ps(r[6], r[7]),
                    ];
                    let q = [
                        _mm256_shuffle_ps::<0x44>(t[0], t[2]),
                        _mm256_shuffle_ps::<0xEE>(t[0], t[2]),
                        _mm256_shuffle_ps::<0x44>(t[1], t[3]),
                        _mm256_shuffle_ps::<0xEE>(t[1], t[3]),
                        _mm256_shuffle_ps::<0x44>(t[4], t[6]),
                        _mm256_shuffle_ps::<0xEE>(t[4], t[6]),
                        _mm256_shuffle_ps::<0x44>(t[5], t[7]),
                        _mm256_shuffle_ps::<0xEE>(t[5], t[7]),
                    ];
                    let out = block.as_mut_ptr().add(c0 * LANES + lane0);
                    for k in 0..4 {
                        let lo = _mm256_permute2f128_ps::<0x20>(q[k], q[k + 4]);
                        let hi = _mm256_permute2f128_ps::<0x31>(q[k], q[k + 4]);
                        _mm256_storeu_ps(out.add(k * LANES), lo);
                        _mm256_storeu_ps(out.add((k + 4) * LANES), hi);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transposes_full_and_partial_blocks() {
        for channels in [1, 3, 8, 16, 32, 40] {
            for valid in [1, 7, 15, 16] {
                let rows: Vec<f32> = (0..LANES * channels).map(|i| i as f32 + 0.5).collect();
                let mut block = vec![f32::NAN; LANES * channels];
                transpose_block(&rows, channels, valid, &mut block);
                for lane in 0..LANES {
                    for ci in 0..channels {
                        let want = if lane < valid {
                            rows[lane * channels + ci]
                        } else {
                            0.0
                        };
                        assert_eq!(block[ci * LANES + lane], want, "c {channels} valid {valid}");
                    }
                }
            }
        }
    }
}
