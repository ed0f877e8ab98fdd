//! SemanticKITTI scene data: file formats, label maps, official metrics, pictures, and a
//! synthetic driving-scene generator.
//!
//! Everything here matches the community's definitions (`semantic-kitti-api`, MonoScene) byte for
//! byte; readers reject bad input with an error naming the file, the expectation and what was
//! found.

pub mod calib;
pub mod camera;
pub mod coarse;
pub mod downsample;
pub mod error;
pub mod grid;
pub mod grid_map;
pub mod image_io;
pub mod image_size;
pub mod kitti;
pub mod labels;
pub mod metrics;
pub mod npy;
pub mod render;
pub mod submission;
pub mod synth;
pub mod voxel_io;

pub use calib::{Calib, Mat34};
pub use error::{
    Result, SceneError, durable_writes, io_refuses_writes, set_durable_writes, write_atomic,
};
pub use grid::{GridDims, LabelGrid, VoxelMask};
