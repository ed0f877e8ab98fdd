//! Bilinear sampling of channels-last (HWC) feature planes at arbitrary points, and the triplane
//! sum `F(x, y, z) = XY(x, y) + XZ(x, z) + YZ(y, z)`.
//!
//! # Convention (one for the whole project)
//! Coordinates are normalised to `[-1, 1]` and follow PyTorch
//! `grid_sample(mode="bilinear", padding_mode="border", align_corners=False)`:
//! - a normalised coordinate `u` on an axis of `size` cells maps to the continuous cell index
//!   `p = ((u + 1) * size - 1) / 2` (half-pixel centres: `u = -1` and `u = 1` are the outer
//!   *edges* of the first and last cells, cell `i`'s centre is at `u = (2i + 1) / size - 1`);
//! - `p` is clamped to `[0, size - 1]` (border padding: points outside the plane take the value
//!   of the nearest edge); NaN coordinates are treated as 0 (the first cell);
//! - `i0 = floor(p)`, `f = p - i0`, `i1 = min(i0 + 1, size - 1)`; the sample is
//!   `(1 - fr)(1 - fc) v[r0,c0] + (1 - fr) fc v[r0,c1] + fr (1 - fc) v[r1,c0] + fr fc v[r1,c1]`.
//!
//! A [`Plane`] is `rows x cols x channels`, row-major with channels fastest, and is sampled at
//! `(row_coord, col_coord)` pairs. The PyTorch equivalent of [`sample_plane_add`] for a plane `P`
//! (`[rows, cols, C]`) and coordinates `uv` (`[N, 2]`, (row, col)) is
//! `grid_sample(P.permute(2, 0, 1)[None], uv.flip(-1)[None, None], ...)[0, :, 0].T`
//! (grid_sample's last grid dimension is `(x = width = cols, y = height = rows)`).
//!
//! A [`Triplane`] over a grid with axes X, Y, Z holds `xy: [X, Y, C]`, `xz: [X, Z, C]` and
//! `yz: [Y, Z, C]`; a point `(x, y, z)` samples `xy` at `(x, y)`, `xz` at `(x, z)`, `yz` at
//! `(y, z)` and the three samples are summed (in that order).

use rayon::prelude::*;

use super::{OpsError, check_isa, check_len, checked_elems};
use crate::Isa;

use super::blend::MAX_TAPS;
#[cfg(target_arch = "x86_64")]
use super::blend::{blend_avx2, blend_avx512, blend12_avx512};

/// Points per rayon task.
const POINTS_PER_TASK: usize = 2048;

/// A channels-last feature plane: `rows x cols x channels` f32, row-major, channels fastest.
#[derive(Clone, Copy, Debug)]
pub struct Plane<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    channels: usize,
}

impl<'a> Plane<'a> {
    /// Views `data` as a `rows x cols x channels` plane; every dimension must be non-zero.
    pub fn new(
        data: &'a [f32],
        rows: usize,
        cols: usize,
        channels: usize,
    ) -> Result<Self, OpsError> {
        const OP: &str = "Plane::new";
        for (dim, found) in [("rows", rows), ("cols", cols), ("channels", channels)] {
            if found == 0 {
                return Err(OpsError::Dimension {
                    op: OP,
                    dim,
                    expected: "at least 1",
                    found,
                });
            }
        }
        let cells = checked_elems(OP, rows, cols)?;
        check_len(OP, "data", checked_elems(OP, cells, channels)?, data.len())?;
        Ok(Plane {
            data,
            rows,
            cols,
            channels,
        })
    }

    /// Number of channels per cell.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// The four bilinear taps (element offsets of each cell's first channel, and weights) of the
    /// point `(row_coord, col_coord)`, in the order (r0,c0), (r0,c1), (r1,c0), (r1,c1).
    pub(super) fn taps(&self, row_coord: f32, col_coord: f32) -> [(usize, f32); 4] {
        let (r0, r1, fr) = axis(row_coord, self.rows);
        let (c0, c1, fc) = axis(col_coord, self.cols);
        let off = |r: usize, c: usize| (r * self.cols + c) * self.channels;
        [
            (off(r0, c0), (1.0 - fr) * (1.0 - fc)),
            (off(r0, c1), (1.0 - fr) * fc),
            (off(r1, c0), fr * (1.0 - fc)),
            (off(r1, c1), fr * fc),
        ]
    }
}

/// Cell indices `(i0, i1)` and fraction `f` of a normalised coordinate on an axis of `size` cells.
fn axis(u: f32, size: usize) -> (usize, usize, f32) {
    let hi = (size - 1) as f32;
    // `max` ignores NaN, so a NaN coordinate lands on cell 0.
    let p = (((u + 1.0) * size as f32 - 1.0) * 0.5).max(0.0).min(hi);
    // `p >= 0`, so truncation is `floor` (and avoids a libm call on baseline x86-64).
    let i0 = p as usize;
    let f = p - i0 as f32;
    (i0, (i0 + 1).min(size - 1), f)
}

/// Three planes sampled and summed at 3D points (see the module docs for the axis mapping).
#[derive(Clone, Copy, Debug)]
pub struct Triplane<'a> {
    /// The `[X, Y, C]` plane, sampled at `(x, y)`.
    pub xy: Plane<'a>,
    /// The `[X, Z, C]` plane, sampled at `(x, z)`.
    pub xz: Plane<'a>,
    /// The `[Y, Z, C]` plane, sampled at `(y, z)`.
    pub yz: Plane<'a>,
}

impl<'a> Triplane<'a> {
    /// Groups three planes; they must have the same channel count.
    pub fn new(xy: Plane<'a>, xz: Plane<'a>, yz: Plane<'a>) -> Result<Self, OpsError> {
        for plane in [xz, yz] {
            if plane.channels != xy.channels {
                return Err(OpsError::Dimension {
                    op: "Triplane::new",
                    dim: "channels of xz / yz",
                    expected: "the channel count of xy",
                    found: plane.channels,
                });
            }
        }
        Ok(Triplane { xy, xz, yz })
    }

    /// Number of channels of every plane (and of each output row).
    pub fn channels(&self) -> usize {
        self.xy.channels
    }
}

/// Samples `plane` at the `N = coords.len() / 2` points `coords` (`[N, 2]`, (row, col),
/// normalised) into `out` (`[N, channels]`). With `accumulate` the samples are added to what
/// `out` holds, otherwise they overwrite it.
pub fn sample_plane_add(
    isa: Isa,
    plane: &Plane<'_>,
    coords: &[f32],
    out: &mut [f32],
    accumulate: bool,
) -> Result<(), OpsError> {
    const OP: &str = "sample_plane_add";
    check_isa(OP, isa)?;
    if !coords.len().is_multiple_of(2) {
        return Err(OpsError::Dimension {
            op: OP,
            dim: "coords.len()",
            expected: "a multiple of 2 ((row, col) pairs)",
            found: coords.len(),
        });
    }
    let c = plane.channels;
    check_len(
        OP,
        "out",
        checked_elems(OP, coords.len() / 2, c)?,
        out.len(),
    )?;
    out.par_chunks_mut(POINTS_PER_TASK * c)
        .zip(coords.par_chunks(POINTS_PER_TASK * 2))
        .for_each(|(out_block, coord_block)| {
            for (o, uv) in out_block
                .chunks_exact_mut(c)
                .zip(coord_block.chunks_exact(2))
            {
                let taps = plane.taps(uv[0], uv[1]);
                let taps = taps.map(|(off, w)| (&plane.data[off..off + c], w));
                blend(isa, &taps, o, accumulate);
            }
        });
    Ok(())
}

/// Samples `planes` at the `N = points.len() / 3` points `points` (`[N, 3]`, (x, y, z),
/// normalised) and writes the sum of the three samples into `out` (`[N, channels]`).
pub fn sample_triplane<'a>(
    isa: Isa,
    planes: &Triplane<'a>,
    points: &[f32],
    out: &mut [f32],
) -> Result<(), OpsError> {
    const OP: &str = "sample_triplane";
    check_isa(OP, isa)?;
    if !points.len().is_multiple_of(3) {
        return Err(OpsError::Dimension {
            op: OP,
            dim: "points.len()",
            expected: "a multiple of 3 ((x, y, z) triples)",
            found: points.len(),
        });
    }
    let c = planes.channels();
    check_len(
        OP,
        "out",
        checked_elems(OP, points.len() / 3, c)?,
        out.len(),
    )?;
    let Triplane { xy, xz, yz } = planes;
    // Fully unrolled AVX-512 kernel for 16, 32 or 64 channels (0: the generic blend).
    let vectors = match (isa, c) {
        (Isa::Avx512 | Isa::Avx512Bf16, 16 | 32 | 64) => c / 16,
        _ => 0,
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = vectors;
    out.par_chunks_mut(POINTS_PER_TASK * c)
        .zip(points.par_chunks(POINTS_PER_TASK * 3))
        .for_each(|(out_block, point_block)| {
            for (o, p) in out_block
                .chunks_exact_mut(c)
                .zip(point_block.chunks_exact(3))
            {
                let corners = [
                    xy.taps(p[0], p[1]),
                    xz.taps(p[0], p[2]),
                    yz.taps(p[1], p[2]),
                ];
                #[cfg(target_arch = "x86_64")]
                if vectors > 0 {
                    let bases = [xy.data.as_ptr(), xz.data.as_ptr(), yz.data.as_ptr()];
                    // SAFETY: AVX-512F was checked by `check_isa` (`vectors > 0` only on that
                    // path); every tap offset comes from `Plane::taps`, so `offset + c` lies in
                    // its plane, and `o` has `c = 16 * vectors` elements.
                    unsafe {
                        match vectors {
                            1 => blend12_avx512::<1>(bases, &corners, o),
                            2 => blend12_avx512::<2>(bases, &corners, o),
                            _ => blend12_avx512::<4>(bases, &corners, o),
                        }
                    }
                    continue;
                }
                let planes = [xy, xz, yz];
                let mut taps = [(&[][..], 0.0f32); MAX_TAPS];
                for (slot, (plane, &(off, w))) in taps.iter_mut().zip(
                    planes
                        .iter()
                        .flat_map(|pl| std::iter::repeat_n(*pl, 4))
                        .zip(corners.iter().flatten()),
                ) {
                    *slot = (&plane.data[off..off + c], w);
                }
                blend(isa, &taps, o, false);
            }
        });
    Ok(())
}

/// Overwrites `out` (`channels` elements) with the sample whose 4 taps are `taps`.
pub(super) fn blend_taps(isa: Isa, plane: &Plane<'_>, taps: &[(usize, f32); 4], out: &mut [f32]) {
    let c = plane.channels;
    let cells = taps.map(|(off, w)| (&plane.data[off..off + c], w));
    blend(isa, &cells, out, false);
}

/// `out[ch] (+)= sum_t w_t * cell_t[ch]`, taps summed in order. Every `cell_t` has `out.len()`
/// elements.
fn blend(isa: Isa, taps: &[(&[f32], f32)], out: &mut [f32], accumulate: bool) {
    match isa {
        Isa::Scalar => blend_scalar(taps, out, accumulate),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the public entry points checked that this CPU supports the path's features.
        Isa::Avx2 => unsafe { blend_avx2(taps, out, accumulate) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Isa::Avx512 | Isa::Avx512Bf16 => unsafe { blend_avx512(taps, out, accumulate) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => blend_scalar(taps, out, accumulate),
    }
}

fn blend_scalar(taps: &[(&[f32], f32)], out: &mut [f32], accumulate: bool) {
    for (ch, o) in out.iter_mut().enumerate() {
        let mut acc = if accumulate { *o } else { 0.0 };
        for &(cell, w) in taps {
            acc += w * cell[ch];
        }
        *o = acc;
    }
}
