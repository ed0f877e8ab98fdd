//! Zero-padded copies of a direct conv's input, held by the caller's [`ConvWorkspace`]: with
//! the halo in memory, the input row of every (output position, kernel tap) is the position's
//! base row plus a per-tap offset, so tiles need no bounds checks and no pointer tables.
//!
//! The bf16 path writes its halo while it converts the input to channel pairs (which it does
//! anyway); the f32 path copies only when some padding is non-zero.

use rayon::prelude::*;

use super::bf16::{ConvWorkspace, convert_rows};
use crate::Isa;

/// Padded rows (of the fastest axis) per rayon task, at least.
const ROWS_PER_TASK: usize = 16;

/// The dims of `dims` with `pad` zeros on both sides of every axis.
pub(crate) fn padded_dims(dims: [usize; 3], pad: [usize; 3]) -> [usize; 3] {
    std::array::from_fn(|a| dims[a] + 2 * pad[a])
}

impl ConvWorkspace {
    /// `input` (`[X][Y][Z][cin]` f32) with a zero halo of `pad`: the input itself when every
    /// padding is zero, else a copy in the workspace.
    pub(crate) fn padded_f32<'a>(
        &'a mut self,
        input: &'a [f32],
        dims: [usize; 3],
        pad: [usize; 3],
        cin: usize,
    ) -> &'a [f32] {
        if pad == [0; 3] {
            return input;
        }
        let len = padded_dims(dims, pad).iter().product::<usize>() * cin;
        let buf: &mut [f32] = bytemuck::cast_slice_mut(grow(&mut self.padded, len));
        fill(buf, input, dims, pad, cin, cin, |src, dst| {
            dst.copy_from_slice(src)
        });
        buf
    }

    /// `input` rounded to bf16 (nearest even, as the bf16 kernels round it) and kept as f32,
    /// with a zero halo of `pad`: the input of bf16 weights run through the f32 kernels.
    pub(crate) fn padded_f32_rounded_to_bf16(
        &mut self,
        input: &[f32],
        dims: [usize; 3],
        pad: [usize; 3],
        cin: usize,
    ) -> &[f32] {
        let len = padded_dims(dims, pad).iter().product::<usize>() * cin;
        let buf: &mut [f32] = bytemuck::cast_slice_mut(grow(&mut self.padded, len));
        fill(buf, input, dims, pad, cin, cin, |src, dst| {
            for (d, &s) in dst.iter_mut().zip(src) {
                *d = half::bf16::from_f32(s).to_f32();
            }
        });
        buf
    }

    /// `input` converted to bf16 channel pairs (`ceil(cin / 2)` words per position, as
    /// [`ConvWorkspace::convert`]) with a zero halo of `pad`.
    pub(crate) fn padded_pairs(
        &mut self,
        isa: Isa,
        input: &[f32],
        dims: [usize; 3],
        pad: [usize; 3],
        cin: usize,
    ) -> &[u32] {
        if pad == [0; 3] {
            return self.convert(isa, input, cin);
        }
        let pairs = cin.div_ceil(2);
        let len = padded_dims(dims, pad).iter().product::<usize>() * pairs;
        let buf = grow(&mut self.padded, len);
        fill(buf, input, dims, pad, cin, pairs, |src, dst| {
            convert_rows(isa, src, dst, cin)
        });
        buf
    }
}

/// The first `len` words of `buf`, grown (once) when shorter.
fn grow(buf: &mut Vec<u32>, len: usize) -> &mut [u32] {
    if buf.len() < len {
        buf.resize(len, 0);
    }
    &mut buf[..len]
}

/// Writes `src` (`[X][Y][Z][cin]`) into `dst` with a zero halo of `pad`, `row_len` elements
/// per position, each input row (`Z` positions) through `convert`.
fn fill<E: Copy + Default + Send>(
    dst: &mut [E],
    src: &[f32],
    dims: [usize; 3],
    pad: [usize; 3],
    cin: usize,
    row_len: usize,
    convert: impl Fn(&[f32], &mut [E]) + Sync,
) {
    let pd = padded_dims(dims, pad);
    let line = pd[2] * row_len;
    if line == 0 {
        return;
    }
    let (front, body) = (pad[2] * row_len, dims[2] * row_len);
    dst.par_chunks_mut(line)
        .with_min_len(ROWS_PER_TASK)
        .enumerate()
        .for_each(|(r, out)| {
            let (px, py) = (r / pd[1], r % pd[1]);
            let inside = (pad[0]..pad[0] + dims[0]).contains(&px)
                && (pad[1]..pad[1] + dims[1]).contains(&py);
            if !inside {
                out.fill(E::default());
                return;
            }
            let row = ((px - pad[0]) * dims[1] + (py - pad[1])) * dims[2] * cin;
            out[..front].fill(E::default());
            convert(
                &src[row..row + dims[2] * cin],
                &mut out[front..front + body],
            );
            out[front + body..].fill(E::default());
        });
}
