//! A simulated Velodyne HDL-64E for the voxel files: 64 beams from +2 deg to -24.8 deg of
//! elevation, rays marched through the label grid (3D DDA) from the sensor at 1.6 m above the
//! road surface.
//!
//! - `.bin` (input occupancy) = voxels hit by the current scan (one sweep from the current
//!   pose), as SemanticKITTI voxelises a single scan.
//! - `.invalid` = voxels no ray of the accumulated sweeps ever reached (neither crossed as free
//!   space nor hit): the current pose and poses every [`POSE_SPACING`] m ahead along the ego
//!   lane up to [`POSE_REACH`] m, mirroring how SemanticKITTI accumulates future scans and marks
//!   unobserved voxels. Everything behind walls, inside solid objects and below the ground is
//!   invalid; the sweeps see the current frame's world (moving objects do not move during the
//!   accumulation).
//! - Foliage is porous: a ray entering a vegetation voxel goes on through it with probability
//!   [`FOLIAGE_PASS`] (decided by hashing the ray and the voxel), as real LiDAR returns come from
//!   inside tree crowns and hedges; the voxels it crosses are observed.

use crate::grid::{self, GridDims, LabelGrid, VoxelMask};
use crate::render::raycast::Volume;

use super::rng::{hash, mix64};

fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Distance between accumulated sweep poses, metres.
pub const POSE_SPACING: f64 = 2.5;
/// Farthest accumulated pose ahead of the current one, metres.
pub const POSE_REACH: f64 = 50.0;
const BEAMS: usize = 64;
const TOP_DEG: f64 = 2.0;
const BOTTOM_DEG: f64 = -24.8;
/// Azimuth steps of the current scan and of each accumulated sweep.
const AZIMUTHS_SCAN: usize = 2048;
const AZIMUTHS_SWEEP: usize = 720;
const MAX_RANGE: f64 = 120.0;
/// Probability that a ray passes through one vegetation voxel.
pub const FOLIAGE_PASS: f64 = 0.6;
const VEGETATION: u8 = 15;

/// The voxel masks derived from simulated LiDAR.
#[derive(Clone, Debug)]
pub struct LidarMasks {
    /// `.bin`: voxels hit by the current scan.
    pub occupancy: VoxelMask,
    /// `.invalid`: voxels never observed by any accumulated sweep.
    pub invalid: VoxelMask,
}

/// Sweeps over `labels` (class indices; any non-zero value is solid).
pub fn scan(labels: &LabelGrid) -> LidarMasks {
    let dims = GridDims::FULL;
    let volume = Volume {
        data: labels.as_slice(),
        dims: [dims.nx, dims.ny, dims.nz],
        origin: grid::ORIGIN,
        voxel: grid::VOXEL_SIZE,
    };
    let mut hit = vec![false; dims.len()];
    sweep(&volume, [0.0; 3], AZIMUTHS_SCAN, 0, |index, solid| {
        if solid {
            hit[index] = true;
        }
    });
    let mut observed = vec![false; dims.len()];
    let poses = (POSE_REACH / POSE_SPACING) as usize;
    for n in 0..=poses {
        let origin = [n as f64 * POSE_SPACING, 0.0, 0.0];
        sweep(&volume, origin, AZIMUTHS_SWEEP, n as u64 + 1, |index, _| {
            observed[index] = true
        });
    }
    for (o, &h) in observed.iter_mut().zip(&hit) {
        *o |= h;
    }
    LidarMasks {
        occupancy: VoxelMask::from_vec(dims, hit).expect("sized"),
        invalid: VoxelMask::from_vec(dims, observed.iter().map(|&o| !o).collect()).expect("sized"),
    }
}

/// One 360 deg sweep from `origin`; `visit(index, stopped)` for every voxel each ray reaches,
/// up to and including the voxel that stops it (`stopped` = true there).
fn sweep(
    volume: &Volume,
    origin: [f64; 3],
    azimuths: usize,
    salt: u64,
    mut visit: impl FnMut(usize, bool),
) {
    for beam in 0..BEAMS {
        let elev =
            (TOP_DEG + (BOTTOM_DEG - TOP_DEG) * beam as f64 / (BEAMS - 1) as f64).to_radians();
        let (se, ce) = elev.sin_cos();
        for a in 0..azimuths {
            let az = std::f64::consts::TAU * (a as f64 + 0.5) / azimuths as f64;
            let (sa, ca) = az.sin_cos();
            let dir = [ce * ca, ce * sa, se];
            let ray = hash(&[salt, beam as u64, a as u64]);
            volume.march(origin, dir, MAX_RANGE, |index, value| {
                let stops = value != 0
                    && (value != VEGETATION || unit(mix64(ray ^ index as u64)) >= FOLIAGE_PASS);
                visit(index, stops);
                stops
            });
        }
    }
}
