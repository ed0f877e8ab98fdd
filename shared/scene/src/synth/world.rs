//! The material volume a synthetic frame is painted into. It is larger than the SSC grid (twice
//! as deep, wider and taller) so that the camera sees distant buildings and trees instead of the
//! edge of the grid; the SSC label grid is the sub-volume `[0, 51.2) x [-25.6, 25.6) x [-2, 4.4)`.

use crate::grid::{self, GridDims, LabelGrid};
use crate::render::raycast::Volume;

use super::materials::{self, AIR};
use super::rng::unit_noise;

/// Voxels of the world along x, y and z.
pub const WORLD_DIMS: [usize; 3] = [512, 384, 64];
/// Lower corner of the world in the current frame's LiDAR coordinates, metres.
pub const WORLD_ORIGIN: [f64; 3] = [0.0, -38.4, -2.0];
/// Offset of the SSC grid inside the world, voxels.
pub const GRID_OFFSET: [usize; 3] = [0, 64, 0];
/// Edge of a voxel, metres.
pub const VOXEL: f64 = grid::VOXEL_SIZE;

/// A material id per voxel in the current frame's LiDAR coordinates (C order).
#[derive(Clone, Debug)]
pub struct World {
    data: Vec<u8>,
}

impl Default for World {
    fn default() -> Self {
        Self::new()
    }
}

impl World {
    /// An empty world.
    pub fn new() -> Self {
        World {
            data: vec![AIR; WORLD_DIMS.iter().product()],
        }
    }

    /// Sets every voxel back to air (reuse between frames without reallocating).
    pub fn clear(&mut self) {
        self.data.fill(AIR);
    }

    /// The volume for ray marching.
    pub fn volume(&self) -> Volume<'_> {
        Volume {
            data: &self.data,
            dims: WORLD_DIMS,
            origin: WORLD_ORIGIN,
            voxel: VOXEL,
        }
    }

    /// Material ids in C order.
    pub fn as_slice(&self) -> &[u8] {
        &self.data
    }

    /// C-order index of world voxel (i, j, k).
    pub fn index(i: usize, j: usize, k: usize) -> usize {
        (i * WORLD_DIMS[1] + j) * WORLD_DIMS[2] + k
    }

    /// Material of world voxel (i, j, k).
    pub fn get(&self, i: usize, j: usize, k: usize) -> u8 {
        self.data[Self::index(i, j, k)]
    }

    /// Sets world voxel (i, j, k) (coordinates must be inside).
    pub fn set(&mut self, i: usize, j: usize, k: usize, material: u8) {
        self.data[Self::index(i, j, k)] = material;
    }

    /// The voxel range whose centres lie in `[lo, hi)` metres along `axis`, clipped.
    pub fn span(axis: usize, lo: f64, hi: f64) -> std::ops::Range<usize> {
        let o = WORLD_ORIGIN[axis];
        let n = WORLD_DIMS[axis] as f64;
        let a = ((lo - o) / VOXEL - 0.5).ceil().clamp(0.0, n) as usize;
        let b = ((hi - o) / VOXEL - 0.5).ceil().clamp(0.0, n) as usize;
        a..b.max(a)
    }

    /// Centre of world voxel index `n` along `axis`, metres.
    pub fn centre(axis: usize, n: usize) -> f64 {
        WORLD_ORIGIN[axis] + (n as f64 + 0.5) * VOXEL
    }

    /// Fills the voxels whose centres lie in the box `[lo, hi)`.
    pub fn fill_box(&mut self, lo: [f64; 3], hi: [f64; 3], material: u8) {
        self.fill_box_where(lo, hi, material, |_| true);
    }

    /// Fills the voxels of the box `[lo, hi)` that are still air.
    pub fn fill_box_if_air(&mut self, lo: [f64; 3], hi: [f64; 3], material: u8) {
        self.fill_box_where(lo, hi, material, |m| m == AIR);
    }

    fn fill_box_where(
        &mut self,
        lo: [f64; 3],
        hi: [f64; 3],
        material: u8,
        keep: impl Fn(u8) -> bool,
    ) {
        let (si, sj, sk) = (
            Self::span(0, lo[0], hi[0]),
            Self::span(1, lo[1], hi[1]),
            Self::span(2, lo[2], hi[2]),
        );
        for i in si {
            for j in sj.clone() {
                let base = Self::index(i, j, 0);
                for k in sk.clone() {
                    let v = &mut self.data[base + k];
                    if keep(*v) {
                        *v = material;
                    }
                }
            }
        }
    }

    /// Fills a noisy ellipsoid (tree crowns, bushes): voxel centres with normalised radius
    /// below `1 + roughness * (noise - 0.5)`, noise keyed by `salt` and the voxel. Only air is
    /// replaced.
    pub fn fill_blob(
        &mut self,
        centre: [f64; 3],
        radii: [f64; 3],
        material: u8,
        roughness: f64,
        salt: u64,
    ) {
        let lo = [0, 1, 2].map(|a| centre[a] - radii[a] * (1.0 + roughness));
        let hi = [0, 1, 2].map(|a| centre[a] + radii[a] * (1.0 + roughness));
        let (si, sj, sk) = (
            Self::span(0, lo[0], hi[0]),
            Self::span(1, lo[1], hi[1]),
            Self::span(2, lo[2], hi[2]),
        );
        for i in si {
            let dx = (Self::centre(0, i) - centre[0]) / radii[0];
            for j in sj.clone() {
                let dy = (Self::centre(1, j) - centre[1]) / radii[1];
                for k in sk.clone() {
                    let dz = (Self::centre(2, k) - centre[2]) / radii[2];
                    let r2 = dx * dx + dy * dy + dz * dz;
                    let limit =
                        1.0 + roughness * (unit_noise(salt, i as i64, j as i64, k as i64) - 0.5);
                    if r2 < limit * limit {
                        let v = &mut self.data[Self::index(i, j, k)];
                        if *v == AIR {
                            *v = material;
                        }
                    }
                }
            }
        }
    }

    /// The SSC label grid: the class of every voxel of the grid's sub-volume.
    pub fn labels(&self) -> LabelGrid {
        let lut = materials::class_lut();
        let dims = GridDims::FULL;
        let mut out = vec![0u8; dims.len()];
        for i in 0..dims.nx {
            for j in 0..dims.ny {
                let src = Self::index(i + GRID_OFFSET[0], j + GRID_OFFSET[1], GRID_OFFSET[2]);
                let dst = dims.index(i, j, 0);
                for k in 0..dims.nz {
                    out[dst + k] = lut[self.data[src + k] as usize];
                }
            }
        }
        LabelGrid::from_vec(dims, out).expect("grid-sized")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spans_select_voxel_centres_inside_the_interval() {
        // Voxel 0 along x has its centre at 0.1 m.
        assert_eq!(World::span(0, 0.0, 0.2), 0..1);
        assert_eq!(World::span(0, 0.1, 0.3), 0..1);
        assert_eq!(World::span(0, 0.11, 0.3), 1..1);
        assert_eq!(World::span(0, 0.11, 0.31), 1..2);
        assert_eq!(World::span(0, -5.0, 0.05), 0..0);
        assert_eq!(World::span(2, 100.0, 200.0), 64..64);
    }

    #[test]
    fn the_label_grid_is_the_ssc_sub_volume() {
        let mut w = World::new();
        // Grid voxel (3, 0, 0) is world voxel (3, 64, 0): centre (0.7, -25.5, -1.9).
        w.fill_box([0.6, -25.6, -2.0], [0.8, -25.4, -1.8], materials::ASPHALT);
        let labels = w.labels();
        assert_eq!(labels.get(3, 0, 0), Some(9));
        assert_eq!(labels.histogram()[9], 1);
    }
}
