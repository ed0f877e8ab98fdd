//! Workspace layout and the once-per-call packing of Q, K, V and the key mask.
//!
//! Two formats, chosen by path and precision:
//! - f32: Q rows `[H][Nq][Dh]`; K in 16-key panels `[H][Nk64 / 16][Dh][16]` (keys contiguous, so
//!   a vector of 16 scores is one broadcast-FMA per dimension); V rows `[H][Nk64][Dh16]`.
//! - bf16 pairs (for `vdpbf16ps`, one f32 word holds two bf16, the lower index in the low half):
//!   Q `[H][Nq][Dh2]` pairs along dimensions; K `[H][Nk64 / 16][Dh2][16]` pairs along
//!   dimensions; V `[H][Nk64 / 2][Dh16]` pairs along keys.
//!
//! `Nk64` is the number of valid keys rounded up to 64, `Dh2 = ceil(Dh / 2)`, `Dh16` rounds `Dh`
//! up to 16. Padding and masked keys are zero in K and V, and the per-key bias (last region,
//! `Nk64` words) is 0 for valid keys and `-inf` for masked or padded ones.

use rayon::prelude::*;

use super::{Attention, Element, Precision, Tokens};
use crate::Isa;

/// Keys are padded to a multiple of this (four 16-key panels, the score microkernel's width).
pub(super) const KEY_GROUP: usize = 64;

/// How the packed operands are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Format {
    /// Plain f32 values (rounded through bf16 first when `round_bf16`).
    F32,
    /// Two bf16 per 32-bit word, for `vdpbf16ps`.
    Bf16Pairs,
}

/// Sizes and offsets (in f32 words) of the packed operands inside the workspace.
#[derive(Clone, Copy, Debug)]
pub(super) struct Layout {
    pub format: Format,
    pub round_bf16: bool,
    pub head_dim: usize,
    pub dh16: usize,
    pub valid_keys: usize,
    pub keys_pad: usize,
    /// Words per packed Q row (and per key in a K panel).
    pub q_row: usize,
    pub q_head: usize,
    pub k_head: usize,
    pub v_head: usize,
    pub k_off: usize,
    pub v_off: usize,
    pub bias_off: usize,
    pub total: usize,
}

impl Layout {
    /// The layout for `valid_keys` keys of `attn` on `isa`.
    pub fn new(attn: &Attention, isa: Isa, valid_keys: usize) -> Layout {
        let format = if isa == Isa::Avx512Bf16 && attn.precision == Precision::Bf16 {
            Format::Bf16Pairs
        } else {
            Format::F32
        };
        let head_dim = attn.head_dim;
        let dh16 = head_dim.div_ceil(16) * 16;
        let keys_pad = valid_keys.div_ceil(KEY_GROUP) * KEY_GROUP;
        let q_row = match format {
            Format::F32 => head_dim,
            Format::Bf16Pairs => head_dim.div_ceil(2),
        };
        let v_head = match format {
            Format::F32 => keys_pad * dh16,
            Format::Bf16Pairs => keys_pad / 2 * dh16,
        };
        let q_head = attn.queries * q_row;
        let k_head = keys_pad * q_row;
        let k_off = attn.heads * q_head;
        let v_off = k_off + attn.heads * k_head;
        let bias_off = v_off + attn.heads * v_head;
        Layout {
            format,
            round_bf16: attn.precision == Precision::Bf16,
            head_dim,
            dh16,
            valid_keys,
            keys_pad,
            q_row,
            q_head,
            k_head,
            v_head,
            k_off,
            v_off,
            bias_off,
            total: bias_off + keys_pad,
        }
    }

    /// One input value in the f32 format.
    #[inline(always)]
    fn value<T: Element>(&self, x: T) -> f32 {
        let x = x.to_f32();
        if self.round_bf16 {
            half::bf16::from_f32(x).to_f32()
        } else {
            x
        }
    }
}

/// Two values as one bf16-pair word (`lo` in the low half).
#[inline(always)]
fn pair<T: Element>(lo: T, hi: T) -> f32 {
    f32::from_bits(lo.to_bf16_bits() as u32 | ((hi.to_bf16_bits() as u32) << 16))
}

/// Writes `src` as bf16 pairs along its length into every `step`-th word of `dst` (an odd
/// length's last pair gets a zero high half).
#[inline(always)]
fn pairs_into<T: Element>(dst: &mut [f32], step: usize, src: &[T]) {
    let mut words = dst.iter_mut().step_by(step);
    let mut chunks = src.chunks_exact(2);
    // Chunks first: `zip` stops on them without taking a word the remainder needs.
    for (p, w) in chunks.by_ref().zip(words.by_ref()) {
        *w = pair(p[0], p[1]);
    }
    if let (Some(w), [last]) = (words.next(), chunks.remainder()) {
        *w = f32::from_bits(last.to_bf16_bits() as u32);
    }
}

/// Packs Q, K, V and the mask bias of `attn` into `workspace` as `layout` describes.
pub(super) fn pack<T: Element>(
    attn: &Attention,
    layout: &Layout,
    q: Tokens<'_, T>,
    k: Tokens<'_, T>,
    v: Tokens<'_, T>,
    flags: Option<&[bool]>,
    workspace: &mut [f32],
) {
    let l = *layout;
    let dh = l.head_dim;
    let valid = |j: usize| j < l.valid_keys && flags.is_none_or(|f| f[j]);
    let workspace = &mut workspace[..l.total];
    let (qw, rest) = workspace.split_at_mut(l.k_off);
    let (kw, rest) = rest.split_at_mut(l.v_off - l.k_off);
    let (vw, bias) = rest.split_at_mut(l.bias_off - l.v_off);

    for (j, b) in bias.iter_mut().enumerate() {
        *b = if valid(j) { 0.0 } else { f32::NEG_INFINITY };
    }

    if attn.queries > 0 {
        qw.par_chunks_mut(l.q_row).enumerate().for_each(|(i, dst)| {
            let (h, row) = (i / attn.queries, i % attn.queries);
            let src = &q.data[row * q.row_stride + h * dh..][..dh];
            match l.format {
                Format::F32 => dst.iter_mut().zip(src).for_each(|(d, s)| *d = l.value(*s)),
                Format::Bf16Pairs => pairs_into(dst, 1, src),
            }
        });
    }

    let panels = l.keys_pad / 16;
    if panels == 0 {
        return;
    }
    kw.par_chunks_mut(l.q_row * 16)
        .enumerate()
        .for_each(|(t, dst)| {
            let (h, panel) = (t / panels, t % panels);
            dst.fill(0.0);
            for lane in (0..16).filter(|&lane| valid(panel * 16 + lane)) {
                let j = panel * 16 + lane;
                let src = &k.data[j * k.row_stride + h * dh..][..dh];
                match l.format {
                    Format::F32 => {
                        let column = dst[lane..].iter_mut().step_by(16);
                        column.zip(src).for_each(|(d, s)| *d = l.value(*s));
                    }
                    Format::Bf16Pairs => pairs_into(&mut dst[lane..], 16, src),
                }
            }
        });

    let rows_per_head = l.v_head / l.dh16;
    vw.par_chunks_mut(l.dh16).enumerate().for_each(|(i, dst)| {
        let (h, row) = (i / rows_per_head, i % rows_per_head);
        let key_row = |j: usize| valid(j).then(|| &v.data[j * v.row_stride + h * dh..][..dh]);
        dst.fill(0.0);
        let dst = dst[..dh].iter_mut();
        let bits = |x: T| x.to_bf16_bits() as u32;
        match (l.format, key_row(row)) {
            (Format::F32, Some(src)) => dst.zip(src).for_each(|(d, s)| *d = l.value(*s)),
            (Format::F32, None) => {}
            (Format::Bf16Pairs, _) => match (key_row(2 * row), key_row(2 * row + 1)) {
                (Some(lo), Some(hi)) => {
                    let values = dst.zip(lo).zip(hi);
                    values.for_each(|((w, &lo), &hi)| *w = pair(lo, hi));
                }
                (Some(lo), None) => dst.zip(lo).for_each(|(w, &x)| *w = f32::from_bits(bits(x))),
                (None, Some(hi)) => {
                    dst.zip(hi)
                        .for_each(|(w, &x)| *w = f32::from_bits(bits(x) << 16));
                }
                (None, None) => {}
            },
        }
    });
}
