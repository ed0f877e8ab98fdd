//! Weight packing into microkernel panels, and batch-norm folding.

use std::sync::OnceLock;

use super::error::{ConvError, check_len};
use crate::Isa;

/// Output channels per packed panel (one zmm of f32, two ymm).
pub const PANEL: usize = 16;

/// How packed weights are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightDtype {
    /// f32 weights, f32 activations, f32 FMA.
    F32,
    /// bf16 weights; activations are rounded to bf16 on load, products accumulate in f32
    /// (`vdpbf16ps` on AVX-512 BF16).
    Bf16,
}

/// Packed weight panels of one convolution-like operator.
///
/// `F32`: `[panel][tap][ci][16]`; `Bf16`: `[panel][tap][ci / 2][16]` of `u32` words, each word
/// holding the bf16 weights of input channels `2i` (low half) and `2i + 1` (high half).
#[derive(Clone, Debug)]
pub(crate) enum PanelData {
    F32(Vec<f32>),
    Bf16(Vec<u32>),
}

/// Weights packed into panels, with the sizes the kernels need.
#[derive(Clone, Debug)]
pub(crate) struct Panels {
    pub data: PanelData,
    /// Real output channels (columns).
    pub cols: usize,
    /// Taps per panel.
    pub taps: usize,
    /// Number of panels (`ceil(cols / 16)`).
    pub count: usize,
    /// Input channels (reduction steps per tap of the f32 layout).
    pub cin: usize,
    /// bf16 weights widened to the f32 layout, made on the first call of a path without
    /// `vdpbf16ps` ([`Panels::widened_f32`]).
    widened: OnceLock<Vec<f32>>,
}

impl Panels {
    /// Packs `weight(col, ci, tap)` for `cols` output columns.
    pub fn pack(
        dtype: WeightDtype,
        cols: usize,
        cin: usize,
        taps: usize,
        weight: impl Fn(usize, usize, usize) -> f32,
    ) -> Self {
        let count = cols.div_ceil(PANEL);
        let value = |panel: usize, lane: usize, ci: usize, tap: usize| {
            let col = panel * PANEL + lane;
            if col < cols && ci < cin {
                weight(col, ci, tap)
            } else {
                0.0
            }
        };
        let data = match dtype {
            WeightDtype::F32 => {
                let mut data = Vec::with_capacity(count * taps * cin * PANEL);
                for panel in 0..count {
                    for tap in 0..taps {
                        for ci in 0..cin {
                            data.extend((0..PANEL).map(|lane| value(panel, lane, ci, tap)));
                        }
                    }
                }
                PanelData::F32(data)
            }
            WeightDtype::Bf16 => {
                let pairs = cin.div_ceil(2);
                let mut data = Vec::with_capacity(count * taps * pairs * PANEL);
                for panel in 0..count {
                    for tap in 0..taps {
                        for pair in 0..pairs {
                            data.extend((0..PANEL).map(|lane| {
                                let lo = bf16_bits(value(panel, lane, 2 * pair, tap));
                                let hi = bf16_bits(value(panel, lane, 2 * pair + 1, tap));
                                u32::from(lo) | (u32::from(hi) << 16)
                            }));
                        }
                    }
                }
                PanelData::Bf16(data)
            }
        };
        Panels {
            data,
            cols,
            taps,
            count,
            cin,
            widened: OnceLock::new(),
        }
    }

    /// Whether a call on `isa` runs bf16 weights through the f32 kernels: bf16 weights on an
    /// AVX2 or AVX-512 path without `vdpbf16ps`. The weights are widened once (exact: every bf16
    /// is an f32) and the input rounded to bf16 as the bf16 kernels round it, so the result is
    /// the bf16 path's to rounding, at the f32 path's speed. The scalar path keeps the portable
    /// bf16 kernel, the reference of the others.
    pub fn runs_widened(&self, isa: Isa) -> bool {
        matches!(self.data, PanelData::Bf16(_)) && matches!(isa, Isa::Avx2 | Isa::Avx512)
    }

    /// The f32 layout `[panel][tap][ci][16]` of these weights: the data itself for f32 panels,
    /// the bf16 panels widened (once, then kept) otherwise.
    pub fn widened_f32(&self) -> &[f32] {
        match &self.data {
            PanelData::F32(data) => data,
            PanelData::Bf16(words) => self
                .widened
                .get_or_init(|| widen_pair_rows(words, self.cin, PANEL)),
        }
    }

    /// The storage type.
    pub fn dtype(&self) -> WeightDtype {
        match self.data {
            PanelData::F32(_) => WeightDtype::F32,
            PanelData::Bf16(_) => WeightDtype::Bf16,
        }
    }
}

/// Rounds to bf16 (nearest even) and returns its bits.
pub(crate) fn bf16_bits(value: f32) -> u16 {
    half::bf16::from_f32(value).to_bits()
}

/// Checks an optional bias and returns it, zeros when absent.
pub(crate) fn bias_or_zeros(
    op: &'static str,
    bias: Option<&[f32]>,
    cols: usize,
) -> Result<Vec<f32>, ConvError> {
    match bias {
        Some(bias) => {
            check_len(op, "bias", cols, bias.len())?;
            Ok(bias.to_vec())
        }
        None => Ok(vec![0.0; cols]),
    }
}

/// Batch-norm parameters of one layer (inference mode, running statistics), one value per
/// channel.
#[derive(Clone, Copy, Debug)]
pub struct BatchNorm<'a> {
    /// Scale (`weight` in PyTorch).
    pub gamma: &'a [f32],
    /// Shift (`bias` in PyTorch).
    pub beta: &'a [f32],
    /// Running mean.
    pub running_mean: &'a [f32],
    /// Running variance.
    pub running_var: &'a [f32],
    /// Added to the variance before the square root.
    pub eps: f32,
}

/// Folds an inference-mode batch norm that follows a convolution into the convolution's weights
/// and bias: `bn(conv(x) + b) = conv'(x) + b'` with `s = gamma / sqrt(var + eps)`,
/// `w' = w * s` (per output channel) and `b' = (b - mean) * s + beta`.
///
/// `weights` are in PyTorch's layout with the output channel first (`[Cout][Cin][k...]`, as for
/// `Conv2d` / `Conv3d` and a linear head), so `weights.len()` must be a multiple of
/// `out_channels`. Returns the folded weights and bias, ready for [`super::Conv::new`].
pub fn fold_batch_norm(
    weights: &[f32],
    bias: Option<&[f32]>,
    out_channels: usize,
    bn: &BatchNorm<'_>,
) -> Result<(Vec<f32>, Vec<f32>), ConvError> {
    const OP: &str = "fold batch norm";
    if out_channels == 0 || !weights.len().is_multiple_of(out_channels) {
        return Err(ConvError::Parameter {
            op: OP,
            what: "weights length",
            expected: "a non-zero multiple of out_channels",
            found: weights.len(),
        });
    }
    for (what, values) in [
        ("gamma", bn.gamma),
        ("beta", bn.beta),
        ("running_mean", bn.running_mean),
        ("running_var", bn.running_var),
    ] {
        check_len(OP, what, out_channels, values.len())?;
    }
    let bias = bias_or_zeros(OP, bias, out_channels)?;
    let per_channel = weights.len() / out_channels;
    let scale: Vec<f64> = (0..out_channels)
        .map(|c| f64::from(bn.gamma[c]) / (f64::from(bn.running_var[c]) + f64::from(bn.eps)).sqrt())
        .collect();
    let folded_weights = weights
        .iter()
        .enumerate()
        .map(|(i, &w)| (f64::from(w) * scale[i / per_channel]) as f32)
        .collect();
    let folded_bias = (0..out_channels)
        .map(|c| {
            ((f64::from(bias[c]) - f64::from(bn.running_mean[c])) * scale[c]
                + f64::from(bn.beta[c])) as f32
        })
        .collect();
    Ok((folded_weights, folded_bias))
}

/// bf16 pair words laid out `[block][pair][row_len]` (channel `2p` in the low half, `2p + 1` in
/// the high half) widened to f32 `[block][channel][row_len]` for `channels` channels: exact,
/// every bf16 is an f32. The f32 layout of bf16 weights that run through the f32 kernels.
pub(crate) fn widen_pair_rows(words: &[u32], channels: usize, row_len: usize) -> Vec<f32> {
    let pairs = channels.div_ceil(2);
    let blocks = words.len() / (pairs * row_len).max(1);
    let mut data = Vec::with_capacity(blocks * channels * row_len);
    for block in words.chunks_exact(pairs * row_len) {
        for c in 0..channels {
            let row = &block[(c / 2) * row_len..][..row_len];
            let shift = 16 * (c % 2);
            data.extend(row.iter().map(|&w| f32::from_bits((w >> shift) << 16)));
        }
    }
    data
}

#[cfg(test)]
mod widened_tests {
    use super::{Panels, WeightDtype};
    use crate::Isa;

    #[test]
    fn widened_bf16_panels_equal_the_rounded_weights_packed_as_f32() {
        for (cols, cin, taps) in [(1, 1, 1), (5, 3, 2), (16, 7, 27), (33, 8, 4)] {
            let weight = |co: usize, ci: usize, tap: usize| {
                ((co * 31 + ci * 7 + tap * 3) % 17) as f32 * 0.123_456_7 - 1.0
            };
            let rounded = |co, ci, tap| half::bf16::from_f32(weight(co, ci, tap)).to_f32();
            let bf16 = Panels::pack(WeightDtype::Bf16, cols, cin, taps, weight);
            let f32 = Panels::pack(WeightDtype::F32, cols, cin, taps, rounded);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(bf16.widened_f32()),
                bits(f32.widened_f32()),
                "{cols} {cin} {taps}"
            );
            assert!(bf16.runs_widened(Isa::Avx2) && bf16.runs_widened(Isa::Avx512));
            assert!(!bf16.runs_widened(Isa::Avx512Bf16) && !bf16.runs_widened(Isa::Scalar));
            assert!(!f32.runs_widened(Isa::Avx2));
        }
    }
}
