//! Portable scalar microkernel: the reference path and the fallback on any CPU.

use super::NR;
use super::epilogue::activate;
use super::tile::{Tile, W_BF16, W_F32};

/// Rows per tile.
pub(crate) const MR: usize = 4;

/// Weight `(kk, j)` of the slice at `b`, as f32.
///
/// # Safety
/// `b` must point at a weight slice of at least `kk + 1` rows (pairs for bf16).
unsafe fn weight<const W: u8>(b: *const u8, kk: usize, j: usize) -> f32 {
    // SAFETY: the caller guarantees the slice covers row `kk`; all offsets stay inside it.
    unsafe {
        match W {
            W_F32 => *(b as *const f32).add(kk * NR + j),
            W_BF16 => {
                let bits = *(b as *const u16).add((kk / 2) * 2 * NR + j * 2 + kk % 2);
                f32::from_bits(u32::from(bits) << 16)
            }
            _ => unreachable!("unknown weight selector {W}"),
        }
    }
}

/// The scalar microkernel for weights stored as `W` (see [`super::tile`]).
///
/// # Safety
/// See [`super::tile::Microkernel`].
pub(crate) unsafe fn kernel<const W: u8>(t: &Tile) {
    let mut acc = [[0f32; NR]; MR];
    let a = t.a as *const f32;
    // SAFETY: the driver hands a scratch tile of MR x NR, an A panel of MR x kb and a weight
    // slice of kb rows (Tile's contract).
    unsafe {
        if t.load_acc {
            for (r, row) in acc.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = *t.acc.add(r * NR + j);
                }
            }
        }
        for kk in 0..t.kb {
            let mut b = [0f32; NR];
            for (j, v) in b.iter_mut().enumerate() {
                *v = weight::<W>(t.b, kk, j);
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let av = *a.add(kk * MR + r);
                for (v, bv) in row.iter_mut().zip(b) {
                    *v += av * bv;
                }
            }
        }
        if !t.last {
            for (r, row) in acc.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    *t.acc.add(r * NR + j) = *v;
                }
            }
            return;
        }
        finish(t, &acc);
    }
}

/// Applies the epilogue to the valid part of the tile and writes C.
///
/// # Safety
/// The epilogue pointers must cover `t.rows x t.cols` (Tile's contract).
unsafe fn finish(t: &Tile, acc: &[[f32; NR]; MR]) {
    let e = &t.epi;
    // SAFETY: every access stays within the tile's valid rows and columns.
    unsafe {
        for (r, row) in acc.iter().enumerate().take(t.rows) {
            for (j, &v) in row.iter().enumerate().take(t.cols) {
                let opt =
                    |p: *const f32, default: f32| if p.is_null() { default } else { *p.add(j) };
                let mut v = v + opt(e.bias, 0.0);
                v = activate(e.act, v);
                v = v * opt(e.scale, 1.0) + opt(e.shift, 0.0);
                if !e.res.is_null() {
                    v += *e.res.add(r * e.res_ld + j);
                }
                *e.c.add(r * e.ldc + j) = v;
            }
        }
    }
}
