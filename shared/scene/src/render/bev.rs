//! Bird's-eye view: each grid column drawn as the colour of its topmost drawn voxel, darker the
//! lower it is. x (forward) points up the picture, y (left) to the left; the sensor sits at the
//! middle of the bottom edge.

use crate::grid::{GridDims, LabelGrid, VoxelMask};

use super::palette::{Palette, scale};
use super::{Raster, RgbImage};

/// Picture background (empty columns).
pub const BACKGROUND: [u8; 3] = [24, 24, 28];
/// Background of empty columns inside the camera's field of view (with FOV darkening).
pub const BACKGROUND_IN_FOV: [u8; 3] = [44, 44, 52];
/// Brightness factor of voxels outside the field of view.
pub const OUTSIDE_FOV: f64 = 0.35;

/// Pixel (column, row) of the top-left corner of grid column (i, j) at `scale` pixels per voxel.
pub fn pixel_of(dims: GridDims, i: usize, j: usize, scale: usize) -> (usize, usize) {
    ((dims.ny - 1 - j) * scale, (dims.nx - 1 - i) * scale)
}

/// Renders the bird's-eye view at `scale` pixels per voxel; with `fov`, voxels outside it are
/// darkened.
pub fn bird_eye(
    grid: &LabelGrid,
    palette: &Palette,
    scale_px: usize,
    fov: Option<&VoxelMask>,
) -> RgbImage {
    let dims = grid.dims();
    let s = scale_px.max(1);
    let mut img = RgbImage::filled(dims.ny * s, dims.nx * s, BACKGROUND);
    let data = grid.as_slice();
    for i in 0..dims.nx {
        for j in 0..dims.ny {
            let base = dims.index(i, j, 0);
            let top = (0..dims.nz)
                .rev()
                .find(|&k| Palette::is_drawn(data[base + k]));
            let colour = match top {
                Some(k) => {
                    let shade = 0.55 + 0.45 * (k + 1) as f64 / dims.nz as f64;
                    let inside = fov.is_none_or(|m| m.as_slice()[base + k]);
                    let c = scale(palette.colour(data[base + k]), shade);
                    if inside { c } else { scale(c, OUTSIDE_FOV) }
                }
                None => match fov {
                    Some(m) if m.as_slice()[base + (dims.nz / 4).min(dims.nz - 1)] => {
                        BACKGROUND_IN_FOV
                    }
                    _ => BACKGROUND,
                },
            };
            let (x, y) = pixel_of(dims, i, j, s);
            img.fill_rect(x, y, s, s, colour);
        }
    }
    img
}
