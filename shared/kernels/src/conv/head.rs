//! The fused last layer: per-voxel linear map from `C` features to class logits, then argmax to
//! `u8` labels, so the `classes x voxels` logits never reach memory unless asked for.

use rayon::prelude::*;

use super::bf16::ConvWorkspace;
use super::direct::{SharedPtr, TARGET_TASKS};
use super::error::{ConvError, check_isa, check_len};
use super::head_lanes::{self, LaneWeights};
use super::micro::{MAX_MR, Micro, MicroArgs, bf16_kernel, f32_kernel};
use super::pack::{PANEL, PanelData, Panels, WeightDtype, bias_or_zeros};
use super::tile::{NO_OFFSET, Tables, with_tables};
use crate::Isa;

/// The most classes a head supports (labels are `u8`).
pub const MAX_CLASSES: usize = 256;

/// A fused `1x1x1 conv (C -> classes) + argmax` head.
///
/// Ties resolve to the lowest class index and a NaN logit wins over every number (its first
/// occurrence), which is `torch.argmax`'s first-maximum semantics. On AVX2 with f32 weights and
/// no logits asked for, the voxels go on the vector lanes ([`super::head_lanes`]); the labels
/// are the same bits as the conv-tile path's.
#[derive(Clone, Debug)]
pub struct ArgmaxHead {
    channels: usize,
    panels: Panels,
    bias: Vec<f32>,
    zero_row: Vec<u32>,
    /// The f32 weights for the voxels-on-lanes path (AVX2 without logits); `None` for bf16.
    lanes: Option<LaneWeights>,
}

impl ArgmaxHead {
    /// Packs weights `[classes][channels]` (PyTorch `Linear`, or `Conv3d` with a 1x1x1 kernel)
    /// and an optional bias; `classes` must be in `1 ..= 256`.
    pub fn new(
        channels: usize,
        classes: usize,
        weights: &[f32],
        bias: Option<&[f32]>,
        dtype: WeightDtype,
    ) -> Result<Self, ConvError> {
        const OP: &str = "argmax head pack";
        if channels == 0 {
            return Err(ConvError::Parameter {
                op: OP,
                what: "channels",
                expected: ">= 1",
                found: 0,
            });
        }
        if !(1..=MAX_CLASSES).contains(&classes) {
            return Err(ConvError::Parameter {
                op: OP,
                what: "classes",
                expected: "1 ..= 256",
                found: classes,
            });
        }
        check_len(OP, "weights", classes * channels, weights.len())?;
        let bias = bias_or_zeros(OP, bias, classes)?;
        let panels = Panels::pack(dtype, classes, channels, 1, |class, ci, _| {
            weights[class * channels + ci]
        });
        let lanes =
            (dtype == WeightDtype::F32).then(|| LaneWeights::new(weights, classes, channels));
        Ok(ArgmaxHead {
            channels,
            panels,
            bias,
            zero_row: vec![0; channels],
            lanes,
        })
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.panels.cols
    }

    /// Labels every voxel: `features` is `[voxels][channels]`, `labels` `[voxels]`; when
    /// `logits` is given (`[voxels][classes]`) it also receives the logits.
    pub fn forward(
        &self,
        isa: Isa,
        features: &[f32],
        labels: &mut [u8],
        logits: Option<&mut [f32]>,
        workspace: &mut ConvWorkspace,
    ) -> Result<(), ConvError> {
        const OP: &str = "argmax head forward";
        check_isa(OP, isa)?;
        let voxels = labels.len();
        check_len(OP, "features", voxels * self.channels, features.len())?;
        if let Some(logits) = &logits {
            check_len(OP, "logits", voxels * self.classes(), logits.len())?;
        }
        if voxels == 0 {
            return Ok(());
        }
        match &self.panels.data {
            PanelData::F32(_) if isa == Isa::Avx2 && logits.is_none() && self.lanes.is_some() => {
                let lanes = self.lanes.as_ref().expect("f32 lane weights");
                head_lanes::label(isa, lanes, &self.bias, features, self.channels, labels);
            }
            _ if self.panels.runs_widened(isa) => {
                // bf16 weights without `vdpbf16ps`: the f32 kernel on the widened weights and
                // the features rounded to bf16 (see `Panels::runs_widened`).
                let rounded = workspace.padded_f32_rounded_to_bf16(
                    features,
                    [1, 1, voxels],
                    [0; 3],
                    self.channels,
                );
                let zero = self.zero_row.as_ptr().cast();
                let b = self.panels.widened_f32();
                let f32k = f32_kernel(isa);
                self.run(isa, f32k, b, rounded, self.channels, zero, labels, logits);
            }
            PanelData::F32(b) => {
                let zero = self.zero_row.as_ptr().cast();
                self.run(
                    isa,
                    f32_kernel(isa),
                    b,
                    features,
                    self.channels,
                    zero,
                    labels,
                    logits,
                );
            }
            PanelData::Bf16(b) => {
                let pairs = workspace.convert(isa, features, self.channels);
                let k = self.channels.div_ceil(2);
                let zero = self.zero_row.as_ptr();
                self.run(isa, bf16_kernel(isa), b, pairs, k, zero, labels, logits);
            }
        }
        Ok(())
    }

    /// Splits the voxels into chunks of whole tiles and labels each.
    #[allow(clippy::too_many_arguments)]
    fn run<E: Sync>(
        &self,
        isa: Isa,
        kernel: Micro<E>,
        b: &[E],
        input: &[E],
        row_len: usize,
        zero: *const E,
        labels: &mut [u8],
        logits: Option<&mut [f32]>,
    ) {
        let mr = kernel.mr;
        let classes = self.classes();
        let chunk = labels.len().div_ceil(mr).div_ceil(TARGET_TASKS) * mr;
        let zero = SharedPtr(zero);
        let task = |index: usize, labels: &mut [u8], logits: Option<&mut [f32]>| {
            let rows = Rows {
                input,
                row_len,
                zero: zero.get(),
            };
            self.run_chunk(isa, kernel, b, rows, index * chunk, labels, logits);
        };
        match logits {
            Some(logits) => labels
                .par_chunks_mut(chunk)
                .zip(logits.par_chunks_mut(chunk * classes))
                .enumerate()
                .for_each(|(i, (labels, logits))| task(i, labels, Some(logits))),
            None => labels
                .par_chunks_mut(chunk)
                .enumerate()
                .for_each(|(i, labels)| task(i, labels, None)),
        }
    }

    /// Labels voxels `first .. first + labels.len()`.
    #[allow(clippy::too_many_arguments)]
    fn run_chunk<E>(
        &self,
        isa: Isa,
        kernel: Micro<E>,
        b: &[E],
        rows: Rows<'_, E>,
        first: usize,
        labels: &mut [u8],
        mut logits: Option<&mut [f32]>,
    ) {
        let mr = kernel.mr;
        let classes = self.classes();
        let stride = self.panels.count * PANEL;
        // One tap per panel: a panel is `row_len` steps of PANEL columns.
        let panel_len = rows.row_len * PANEL;
        let mut acc = [0.0_f32; MAX_MR * MAX_CLASSES];
        with_tables(1, mr, |tables: &mut Tables| {
            tables.taps[0] = 0;
            for tile in (0..labels.len()).step_by(mr) {
                let m_valid = mr.min(labels.len() - tile);
                for m in 0..mr {
                    tables.rows[m] = if m < m_valid {
                        rows.input[(first + tile + m) * rows.row_len..].as_ptr() as usize
                    } else {
                        rows.zero as usize
                    };
                }
                for panel in (0..self.panels.count).step_by(kernel.max_panels) {
                    let args = MicroArgs {
                        rows: tables.rows.as_ptr().cast::<*const E>(),
                        offsets: NO_OFFSET.as_ptr(),
                        taps: tables.taps.as_ptr(),
                        ntaps: 1,
                        k: rows.row_len,
                        // SAFETY: `panel < count`, inside the panel data.
                        b: unsafe { b.as_ptr().add(panel * panel_len) },
                        panel_len,
                        panels: kernel.max_panels.min(self.panels.count - panel),
                        acc: acc[panel * PANEL..].as_mut_ptr(),
                        acc_stride: stride,
                        accumulate: false,
                    };
                    // SAFETY: one tap entry of `mr` rows of `row_len` elements; `acc` has
                    // `mr` rows of `stride >= count * PANEL` floats.
                    unsafe { kernel.run(&args) };
                }
                for m in 0..m_valid {
                    let row = &mut acc[m * stride..m * stride + classes];
                    for (value, &bias) in row.iter_mut().zip(&self.bias) {
                        *value += bias;
                    }
                    labels[tile + m] = argmax_row(isa, row) as u8;
                    if let Some(logits) = logits.as_deref_mut() {
                        logits[(tile + m) * classes..(tile + m + 1) * classes].copy_from_slice(row);
                    }
                }
            }
        });
    }
}

/// Where the head's input rows are.
struct Rows<'a, E> {
    input: &'a [E],
    row_len: usize,
    zero: *const E,
}

/// [`first_argmax`] on the fastest path for `isa`.
fn argmax_row(isa: Isa, values: &[f32]) -> usize {
    #[cfg(target_arch = "x86_64")]
    if values.len() <= 2 * PANEL && isa >= Isa::Avx512 {
        // SAFETY: the ISA is supported; at most 32 values are read, under masks.
        return unsafe { x86::first_argmax_32(values) };
    }
    let _ = isa;
    first_argmax(values)
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// [`super::first_argmax`] of at most 32 values with AVX-512 masks, branch-free but for
    /// the NaN case.
    ///
    /// # Safety
    /// The CPU must support AVX-512F; `1 <= values.len() <= 32`.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn first_argmax_32(values: &[f32]) -> usize {
        let n = values.len();
        debug_assert!((1..=32).contains(&n));
        let lo_mask = ((1_u32 << n.min(16)) - 1) as u16;
        let hi_mask = ((1_u32 << n.saturating_sub(16)) - 1) as u16;
        let neg = _mm512_set1_ps(f32::NEG_INFINITY);
        // SAFETY: the masks only enable lanes below `n`.
        let (lo, hi) = unsafe {
            (
                _mm512_mask_loadu_ps(neg, lo_mask, values.as_ptr()),
                _mm512_mask_loadu_ps(neg, hi_mask, values.as_ptr().wrapping_add(16)),
            )
        };
        let nan = u32::from(_mm512_mask_cmp_ps_mask::<_CMP_UNORD_Q>(lo_mask, lo, lo))
            | (u32::from(_mm512_mask_cmp_ps_mask::<_CMP_UNORD_Q>(hi_mask, hi, hi)) << 16);
        if nan != 0 {
            return nan.trailing_zeros() as usize;
        }
        let max = _mm512_set1_ps(_mm512_reduce_max_ps(_mm512_max_ps(lo, hi)));
        let equal = u32::from(_mm512_mask_cmp_ps_mask::<_CMP_EQ_OQ>(lo_mask, lo, max))
            | (u32::from(_mm512_mask_cmp_ps_mask::<_CMP_EQ_OQ>(hi_mask, hi, max)) << 16);
        equal.trailing_zeros() as usize
    }
}

/// Index of the first maximum; a NaN counts as the maximum (its first occurrence).
pub(crate) fn first_argmax(values: &[f32]) -> usize {
    let mut best = 0;
    let mut best_value = values[0];
    for (i, &v) in values.iter().enumerate().skip(1) {
        if v > best_value || (v.is_nan() && !best_value.is_nan()) {
            best = i;
            best_value = v;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::{argmax_row, first_argmax};
    use crate::Isa;

    #[test]
    fn simd_argmax_equals_scalar_argmax() {
        let mut state = 7_u32;
        for n in 1..=40 {
            for case in 0..200 {
                let values: Vec<f32> = (0..n)
                    .map(|_| {
                        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                        match (state >> 24) % 16 {
                            0 if case % 5 == 0 => f32::NAN,
                            1 => f32::NEG_INFINITY,
                            _ => ((state >> 28) as f32) - 8.0, // many ties
                        }
                    })
                    .collect();
                for isa in Isa::available() {
                    assert_eq!(
                        argmax_row(isa, &values),
                        first_argmax(&values),
                        "{isa} {values:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn argmax_takes_the_first_maximum_and_nan_wins() {
        assert_eq!(first_argmax(&[1.0, 3.0, 3.0, 2.0]), 1);
        assert_eq!(first_argmax(&[5.0]), 0);
        assert_eq!(first_argmax(&[1.0, f32::NAN, 9.0, f32::NAN]), 1);
        assert_eq!(first_argmax(&[f32::NEG_INFINITY, f32::NEG_INFINITY]), 0);
    }
}
