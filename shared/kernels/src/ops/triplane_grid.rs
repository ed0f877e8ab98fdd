//! Triplane sampling at every voxel centre of a regular grid (the decoder's query set), using
//! the separable structure of the sum: `F(x, y, z) = XY(x, y) + XZ(x, z) + YZ(y, z)`.
//!
//! Sampling each of the `X * Y * Z` points with 12 bilinear taps costs 12 vector FMAs per
//! channel vector; here the `XZ` and `YZ` samples are computed once per `(x, z)` / `(y, z)` into
//! a caller-provided scratch buffer, the `XY` sample once per `(x, y)`, and each output row is
//! then two vector adds: memory-bound instead of compute-bound.
//!
//! Voxel `i` of an axis of `g` voxels has the normalised centre `(2i + 1) / g - 1` and each plane
//! is sampled there with the convention of [`super::triplane`] (bilinear, half-pixel centres,
//! border clamp). Each plane sample sums its 4 taps in order; the output is
//! `(XY + XZ) + YZ`, so it agrees with [`super::sample_triplane`] at the same points to rounding
//! (a few ulp), not bit for bit.

use rayon::prelude::*;

use super::triplane::{Plane, Triplane, blend_taps};
use super::{OpsError, check_isa, check_len, checked_elems};
use crate::Isa;

/// Length of the scratch buffer [`sample_triplane_grid`] needs: `(X * Z + Y * Z) * channels`.
pub fn triplane_grid_scratch_len(grid: [usize; 3], channels: usize) -> usize {
    let [gx, gy, gz] = grid;
    (gx * gz + gy * gz) * channels
}

/// Normalised centre of voxel `i` of an axis of `g` voxels.
fn centre(i: usize, g: usize) -> f32 {
    (2 * i + 1) as f32 / g as f32 - 1.0
}

/// Samples `planes` at every voxel centre of the `grid = [X, Y, Z]` voxel grid into `out`
/// (`[X * Y * Z, channels]`, voxel `(x, y, z)` at row `(x * Y + y) * Z + z`, z fastest), using
/// `scratch` (at least [`triplane_grid_scratch_len`] elements) for the per-plane samples.
pub fn sample_triplane_grid(
    isa: Isa,
    planes: &Triplane<'_>,
    grid: [usize; 3],
    scratch: &mut [f32],
    out: &mut [f32],
) -> Result<(), OpsError> {
    const OP: &str = "sample_triplane_grid";
    check_isa(OP, isa)?;
    let [gx, gy, gz] = grid;
    let c = planes.channels();
    let points = checked_elems(OP, checked_elems(OP, gx, gy)?, gz)?;
    check_len(OP, "out", checked_elems(OP, points, c)?, out.len())?;
    let need = triplane_grid_scratch_len(grid, c);
    if scratch.len() < need {
        return Err(OpsError::Length {
            op: OP,
            buffer: "scratch",
            expected: need,
            found: scratch.len(),
        });
    }
    if points == 0 {
        return Ok(());
    }
    let (xz_s, rest) = scratch.split_at_mut(gx * gz * c);
    let yz_s = &mut rest[..gy * gz * c];
    sample_plane_grid(isa, &planes.xz, [gx, gz], xz_s);
    sample_plane_grid(isa, &planes.yz, [gy, gz], yz_s);
    let (xz_s, yz_s) = (&*xz_s, &*yz_s);
    out.par_chunks_mut(gy * gz * c)
        .enumerate()
        .for_each(|(x, slab)| {
            let xz_row = &xz_s[x * gz * c..(x + 1) * gz * c];
            for (y, column) in slab.chunks_exact_mut(gz * c).enumerate() {
                let yz_row = &yz_s[y * gz * c..(y + 1) * gz * c];
                // The XY sample goes into the z = 0 row first (see `finish_column`).
                let taps = planes.xy.taps(centre(x, gx), centre(y, gy));
                blend_taps(isa, &planes.xy, &taps, &mut column[..c]);
                finish_column(isa, column, xz_row, yz_row, c);
            }
        });
    Ok(())
}

/// Samples `plane` at the centres of a `cells[0] x cells[1]` grid into `out` (row-major).
fn sample_plane_grid(isa: Isa, plane: &Plane<'_>, cells: [usize; 2], out: &mut [f32]) {
    let c = plane.channels();
    out.par_chunks_mut(cells[1] * c)
        .enumerate()
        .for_each(|(i, row)| {
            for (j, o) in row.chunks_exact_mut(c).enumerate() {
                let taps = plane.taps(centre(i, cells[0]), centre(j, cells[1]));
                blend_taps(isa, plane, &taps, o);
            }
        });
}

/// Turns a column (`Z` rows of `c`) whose row 0 holds the XY sample into `(XY + XZ) + YZ` per
/// row: rows `z >= 1` are written from row 0, then row 0 itself.
fn finish_column(isa: Isa, column: &mut [f32], xz_row: &[f32], yz_row: &[f32], c: usize) {
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the entry point checked that this CPU supports the path's features.
        Isa::Avx512 | Isa::Avx512Bf16 => unsafe { finish_column_avx512(column, xz_row, yz_row, c) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Isa::Avx2 => unsafe { finish_column_avx2(column, xz_row, yz_row, c) },
        _ => finish_column_generic(column, xz_row, yz_row, c),
    }
}

#[inline(always)]
fn finish_column_generic(column: &mut [f32], xz_row: &[f32], yz_row: &[f32], c: usize) {
    let (first, rest) = column.split_at_mut(c);
    for (z, row) in rest.chunks_exact_mut(c).enumerate() {
        let (b, d) = (&xz_row[(z + 1) * c..][..c], &yz_row[(z + 1) * c..][..c]);
        for (((o, &a), &b), &d) in row.iter_mut().zip(&*first).zip(b).zip(d) {
            *o = (a + b) + d;
        }
    }
    for ((a, &b), &d) in first.iter_mut().zip(&xz_row[..c]).zip(&yz_row[..c]) {
        *a = (*a + b) + d;
    }
}

// The same elementwise loops compiled for wider vectors (every path gives the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn finish_column_avx512(column: &mut [f32], xz_row: &[f32], yz_row: &[f32], c: usize) {
    finish_column_generic(column, xz_row, yz_row, c);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn finish_column_avx2(column: &mut [f32], xz_row: &[f32], yz_row: &[f32], c: usize) {
    finish_column_generic(column, xz_row, yz_row, c);
}
