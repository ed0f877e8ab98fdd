//! Isometric-style 3D view: an orthographic camera behind, right of and above the grid looks
//! forward-left and down; every pixel's ray is marched through the grid (3D DDA) to the first
//! drawn voxel, shaded by the face it enters (top brightest, back and side faces darker) with
//! faint cube edges. Empty and ignored voxels are transparent.

use crate::grid::{LabelGrid, VoxelMask};

use super::palette::{Palette, scale};
use super::raycast::{Coarse, Volume};
use super::{Raster, RgbImage};

/// Picture background.
pub const BACKGROUND: [u8; 3] = [24, 24, 28];
const AZIMUTH_DEG: f64 = 35.0;
const ELEVATION_DEG: f64 = 38.0;
/// Face brightness: x faces, y faces, top faces.
const FACE_SHADE: [f64; 3] = [0.78, 0.62, 1.0];

/// The orthographic view of a grid: where each pixel's ray starts and where it goes.
#[derive(Clone, Copy, Debug)]
pub struct IsoView {
    dir: [f64; 3],
    right: [f64; 3],
    up: [f64; 3],
    centre: [f64; 3],
    s_min: f64,
    t_max: f64,
    /// Grid voxels per pixel.
    pixel: f64,
    /// Picture width.
    pub width: usize,
    /// Picture height.
    pub height: usize,
}

impl IsoView {
    /// The view fitting a grid of `dims` (voxel units) into `width` pixels.
    pub fn new(dims: [usize; 3], width: usize) -> IsoView {
        let (az, el) = (AZIMUTH_DEG.to_radians(), ELEVATION_DEG.to_radians());
        let dir = [el.cos() * az.cos(), el.cos() * az.sin(), -el.sin()];
        let right = normalise([dir[1], -dir[0], 0.0]);
        let up = cross(right, dir);
        let centre = dims.map(|n| n as f64 / 2.0);
        let (mut s_min, mut s_max, mut t_min, mut t_max) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for c in 0..8 {
            let corner =
                [0, 1, 2].map(|a| if c >> a & 1 == 1 { dims[a] as f64 } else { 0.0 } - centre[a]);
            let (s, t) = (dot(corner, right), dot(corner, up));
            s_min = s_min.min(s);
            s_max = s_max.max(s);
            t_min = t_min.min(t);
            t_max = t_max.max(t);
        }
        let width = width.max(1);
        let pixel = (s_max - s_min) / width as f64;
        let height = ((t_max - t_min) / pixel).ceil().max(1.0) as usize;
        IsoView {
            dir,
            right,
            up,
            centre,
            s_min,
            t_max,
            pixel,
            width,
            height,
        }
    }

    /// Pixel (column, row) where a point (voxel units) appears.
    pub fn pixel_of(&self, p: [f64; 3]) -> (f64, f64) {
        let rel = [0, 1, 2].map(|a| p[a] - self.centre[a]);
        (
            (dot(rel, self.right) - self.s_min) / self.pixel - 0.5,
            (self.t_max - dot(rel, self.up)) / self.pixel - 0.5,
        )
    }

    fn ray_origin(&self, col: usize, row: usize) -> [f64; 3] {
        let s = self.s_min + (col as f64 + 0.5) * self.pixel;
        let t = self.t_max - (row as f64 + 0.5) * self.pixel;
        [0, 1, 2]
            .map(|a| self.centre[a] + s * self.right[a] + t * self.up[a] - 1000.0 * self.dir[a])
    }
}

/// Renders the isometric view `width` pixels wide; with `fov`, voxels outside it are darkened.
pub fn isometric(
    grid: &LabelGrid,
    palette: &Palette,
    width: usize,
    fov: Option<&VoxelMask>,
) -> RgbImage {
    let dims = grid.dims();
    let view = IsoView::new([dims.nx, dims.ny, dims.nz], width);
    let volume = Volume {
        data: grid.as_slice(),
        dims: [dims.nx, dims.ny, dims.nz],
        origin: [0.0; 3],
        voxel: 1.0,
    };
    let coarse = Coarse::build(&volume, 4, Palette::is_drawn);
    let mut img = RgbImage::filled(view.width, view.height, BACKGROUND);
    for row in 0..view.height {
        for col in 0..view.width {
            let origin = view.ray_origin(col, row);
            let Some(hit) =
                coarse.first_solid(&volume, origin, view.dir, 3000.0, Palette::is_drawn)
            else {
                continue;
            };
            let mut shade = FACE_SHADE[hit.face_axis];
            let p = [0, 1, 2].map(|a| origin[a] + view.dir[a] * hit.t);
            let (a, b) = match hit.face_axis {
                0 => (1, 2),
                1 => (0, 2),
                _ => (0, 1),
            };
            let frac = |x: f64| (x - x.floor()).min(x.ceil() - x);
            if frac(p[a]) < 0.06 || frac(p[b]) < 0.06 {
                shade *= 0.82;
            }
            if fov.is_some_and(|m| !m.as_slice()[hit.index]) {
                shade *= super::bev::OUTSIDE_FOV;
            }
            img.put(col, row, scale(palette.colour(hit.value), shade));
        }
    }
    img
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalise(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    a.map(|c| c / n)
}
