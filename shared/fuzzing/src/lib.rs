//! TEST ONLY: one entry point per parser of untrusted bytes, shared by the cargo-fuzz targets
//! (`fuzz/fuzz_targets/`, nightly) and the corpus replay test (`tests/fuzz_corpus.rs`, stable),
//! so the bytes a fuzzer found keep being checked by the normal test command.
//!
//! Each entry point feeds arbitrary bytes to one parser exactly as the product calls it and
//! must never panic, hang or allocate without bound: an `Err` is the correct answer to bad
//! input. Where a parser has an inverse, the entry point also checks the round trip, so a
//! parser that accepts bytes it cannot have meant is found as well as one that crashes.

mod config_targets;
mod frame_target;
mod run_files;
mod scene_targets;
mod scratch;
mod seeds;
mod weights_target;

pub use seeds::{Seed, seed_corpus};

/// One fuzz target: a parser of untrusted bytes.
#[derive(Debug, Clone, Copy)]
pub struct Target {
    /// The target's name (its `fuzz/fuzz_targets/NAME.rs` and `fuzz/corpus/NAME/`).
    pub name: &'static str,
    /// What it parses, as the product reads it.
    pub about: &'static str,
    /// Feeds one input and says whether the parser accepted it; panics only on a defect.
    pub run: fn(&[u8]) -> bool,
}

/// Every target, in the order `fuzz/run.sh` runs them.
pub const TARGETS: &[Target] = &[
    Target {
        name: "calib",
        about: "KITTI calib.txt (P2, Tr) and its plausibility check",
        run: scene_targets::calib,
    },
    Target {
        name: "voxels",
        about: "SemanticKITTI .label / .invalid / .bin voxel files and the submission check",
        run: scene_targets::voxels,
    },
    Target {
        name: "npy",
        about: "an .npy label grid (another method's prediction, preprocessed ground truth)",
        run: scene_targets::npy,
    },
    Target {
        name: "png",
        about: "a PNG camera frame, both decoders (image_io and ingest's in-place one)",
        run: scene_targets::png,
    },
    Target {
        name: "camera_toml",
        about: "a camera TOML (source.camera)",
        run: scene_targets::camera_toml,
    },
    Target {
        name: "pipeline_toml",
        about: "the pipeline TOML (config/pipeline.toml, the per-run copy stages re-read)",
        run: config_targets::pipeline_toml,
    },
    Target {
        name: "model_toml",
        about: "a model config TOML (config/models/*.toml)",
        run: config_targets::model_toml,
    },
    Target {
        name: "safetensors",
        about: "a weights file: header, offsets, every tensor read, checked against both configs",
        run: weights_target::safetensors,
    },
    Target {
        name: "frame",
        about: "socket frames (header + payload) through each hop's admission check",
        run: frame_target::frame,
    },
    Target {
        name: "run_files",
        about: "the output manifest (frames.csv) and the quarantine list (poison)",
        run: run_files::run_files,
    },
];

/// The target called `name`.
pub fn target(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}

/// Feeds `data` to the target called `name` (the fuzz targets' one call); true when the
/// parser accepted it.
///
/// # Panics
/// When `name` is no target, or the target found a defect.
pub fn run(name: &str, data: &[u8]) -> bool {
    let target = target(name).unwrap_or_else(|| panic!("no fuzz target `{name}`"));
    (target.run)(data)
}
