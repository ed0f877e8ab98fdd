//! Synthetic KITTI-layout driving scenes: procedurally generated streets painted into a voxel
//! world, the SSC label grid cut from it, the camera image ray-cast through it with a KITTI
//! calibration, and `.bin` / `.invalid` from a simulated LiDAR.
//!
//! A sequence is one straight street (seed and sequence number choose lanes, zones, objects);
//! frame `f` puts the ego `f * step` metres along it, so consecutive frames look like a drive,
//! and moving road users move with their lane's speed. Everything is a pure function of
//! `(seed, sequence, frame)` with our own SplitMix64 hashing: no global RNG, no dependence on
//! thread count or generation order.

pub mod camera;
pub mod dataset;
pub mod layout;
pub mod lidar;
pub mod materials;
pub mod objects;
pub mod photo;
pub mod rng;
pub mod scenery;
pub mod traffic;
pub mod world;

use crate::grid::{LabelGrid, VoxelMask};
use crate::render::RgbImage;

pub use camera::{Camera, IMAGE_HEIGHT, IMAGE_WIDTH, kitti_calib};
pub use dataset::write_frame;
pub use world::World;

/// What to generate.
#[derive(Clone, Copy, Debug)]
pub struct SynthConfig {
    /// Seed of the dataset.
    pub seed: u64,
    /// Sequence number (a different street per sequence).
    pub sequence: u32,
    /// Metres the ego advances per frame (SemanticKITTI's voxel frames, every 5th scan, are
    /// about 4 m apart in town).
    pub step_m: f64,
}

impl SynthConfig {
    /// Sequence `sequence` of `seed` with the default 4 m step.
    pub fn new(seed: u64, sequence: u32) -> Self {
        SynthConfig {
            seed,
            sequence,
            step_m: 4.0,
        }
    }
}

/// One generated frame.
#[derive(Clone, Debug)]
pub struct SynthFrame {
    /// SSC class indices (0..20) of the complete scene.
    pub labels: LabelGrid,
    /// `.invalid`: voxels no simulated LiDAR sweep observed.
    pub invalid: VoxelMask,
    /// `.bin`: voxels hit by the current LiDAR scan.
    pub occupancy: VoxelMask,
    /// The left colour camera image (`image_2`), [`IMAGE_WIDTH`] x [`IMAGE_HEIGHT`].
    pub image: RgbImage,
}

/// Paints frame `frame` of a sequence into `world` (cleared first).
pub fn build_world(config: &SynthConfig, frame: u64, world: &mut World) {
    let street = layout::Street::new(config.seed, config.sequence);
    let ego_x = frame as f64 * config.step_m;
    world.clear();
    street.paint_ground(world, ego_x);
    let first = ((ego_x - 20.0) / layout::BLOCK_LEN).floor() as i64;
    let last = ((ego_x + 105.0) / layout::BLOCK_LEN).floor() as i64;
    for b in first..=last {
        scenery::paint_block(world, &street, &street.block(b), ego_x);
    }
    traffic::paint_traffic(world, &street, frame, config.step_m);
}

/// Generates frame `frame` of a sequence.
pub fn generate(config: &SynthConfig, frame: u64) -> SynthFrame {
    let mut world = World::new();
    generate_in(config, frame, &mut world)
}

/// [`generate`] reusing a caller-provided world buffer.
pub fn generate_in(config: &SynthConfig, frame: u64, world: &mut World) -> SynthFrame {
    build_world(config, frame, world);
    let labels = world.labels();
    let masks = lidar::scan(&labels);
    let salt = rng::hash(&[config.seed, u64::from(config.sequence), frame, 0x1a6e]);
    let (image, _) = photo::photograph(world, &Camera::kitti(), salt);
    SynthFrame {
        labels,
        invalid: masks.invalid,
        occupancy: masks.occupancy,
        image,
    }
}
