//! Other methods' predictions as coarse inputs of a refiner.
//!
//! - `.label` (VoxFormer, OccFormer `--test-save`, Symphonies, CGFormer `--test_mapping`):
//!   uint16 original ids; CGFormer without `--test_mapping` writes class indices instead.
//! - `.npy` (MonoScene `y_pred` dumped with numpy, OccFormer flat uint8): class indices in
//!   uint8, uint16, int32, int64, float32 or float64, shape (256, 256, 32) or flat.
//!
//! [`LabelEncoding`] says which numbers the file holds; [`default_encoding`] gives the usual one
//! for an extension.

use std::path::Path;

use crate::error::{Result, SceneError, read_file};
use crate::grid::{GridDims, LabelGrid};
use crate::npy;
pub use crate::npy::LabelEncoding;
use crate::voxel_io;

/// The usual encoding of a file: original ids for `.label`, class indices otherwise.
pub fn default_encoding(path: &Path) -> LabelEncoding {
    match path.extension().and_then(|e| e.to_str()) {
        Some("label") => LabelEncoding::OriginalIds,
        _ => LabelEncoding::ClassIndices,
    }
}

/// Another method's prediction for `seq/frame` under the KITTI-layout root `dir`:
/// `sequences/SS/predictions/NNNNNN.label` (original ids, or class indices with
/// `class_indices`), else `NNNNNN.npy` (class indices); neither is an error naming both.
pub fn read_method_prediction(
    dir: &Path,
    seq: &str,
    frame: &str,
    class_indices: bool,
) -> Result<LabelGrid> {
    let label = crate::kitti::KittiRoot::new(dir).prediction_path(seq, frame);
    let npy = label.with_extension("npy");
    if label.exists() {
        let encoding = if class_indices {
            LabelEncoding::ClassIndices
        } else {
            LabelEncoding::OriginalIds
        };
        read_prediction(&label, encoding)
    } else if npy.exists() {
        read_prediction(&npy, LabelEncoding::ClassIndices)
    } else {
        Err(SceneError::format(
            &label,
            "coarse prediction",
            format!("this file or {}", npy.display()),
            "neither exists",
        ))
    }
}

/// Reads a full-resolution prediction (`.label` or `.npy`) as class values.
pub fn read_prediction(path: &Path, encoding: LabelEncoding) -> Result<LabelGrid> {
    let bytes = read_file(path)?;
    decode_prediction(&bytes, path, GridDims::FULL, encoding)
}

/// Decodes prediction bytes; the format is chosen by `origin`'s extension.
pub fn decode_prediction(
    bytes: &[u8],
    origin: &Path,
    dims: GridDims,
    encoding: LabelEncoding,
) -> Result<LabelGrid> {
    match origin.extension().and_then(|e| e.to_str()) {
        Some("label") => match encoding {
            LabelEncoding::OriginalIds => voxel_io::decode_label(bytes, dims, origin),
            LabelEncoding::ClassIndices => {
                voxel_io::decode_label_class_indices(bytes, dims, origin)
            }
        },
        Some("npy") => npy::decode_grid(bytes, dims, encoding, origin),
        other => Err(SceneError::format(
            origin,
            "file extension",
            ".label or .npy",
            format!("{other:?}"),
        )),
    }
}
