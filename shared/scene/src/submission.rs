//! Predictions in the benchmark's form and the SSC test-submission zip.
//!
//! Predictions are written as `ROOT/sequences/SS/predictions/NNNNNN.label`: 2,097,152
//! little-endian uint16 ORIGINAL ids (`learning_map_inv`), never class indices (writing class
//! indices is silently mis-scored by the server; [`pack_submission`] refuses such files).
//!
//! The zip holds explicit directory entries `sequences/`, `sequences/SS/`,
//! `sequences/SS/predictions/` before the files, and optionally `description.txt`; entries are
//! deflated with a fixed timestamp (1980-01-01), so the same predictions give the same bytes.

use std::io::Write;
use std::path::{Path, PathBuf};

use zip::write::SimpleFileOptions;

use crate::error::{Result, SceneError, read_file};
use crate::grid::{GridDims, LabelGrid};
use crate::kitti::{KittiRoot, list_frames};
use crate::labels::{IGNORE, LEARNING_MAP_INV, NUM_CLASSES};
use crate::voxel_io;

/// Writes one prediction as `sequences/SS/predictions/NNNNNN.label` under `root` (original
/// ids). Every voxel must be a class 0..=19 (ignore is no prediction); returns the path.
pub fn write_prediction(
    root: &KittiRoot,
    seq: &str,
    frame: &str,
    grid: &LabelGrid,
) -> Result<PathBuf> {
    let path = root.prediction_path(seq, frame);
    if grid.dims() != GridDims::FULL {
        return Err(SceneError::format(
            &path,
            "grid shape",
            format!("{}", GridDims::FULL),
            format!("{}", grid.dims()),
        ));
    }
    if let Some(voxel) = grid
        .as_slice()
        .iter()
        .position(|&c| c as usize >= NUM_CLASSES || c == IGNORE)
    {
        return Err(SceneError::format(
            &path,
            format!("voxel {voxel}"),
            "a predicted class 0..=19",
            format!("{}", grid.as_slice()[voxel]),
        ));
    }
    voxel_io::write_label(&path, grid)?;
    Ok(path)
}

/// What [`pack_submission`] put into the archive.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SubmissionSummary {
    /// Sequences packed, sorted.
    pub sequences: Vec<String>,
    /// Prediction files packed.
    pub files: usize,
}

/// Checks that `.label` bytes are a full grid of original ids of the 20 classes.
pub fn check_prediction_bytes(bytes: &[u8], origin: &Path) -> Result<()> {
    let ids = voxel_io::decode_u16_values(bytes, GridDims::FULL.len(), origin)?;
    if let Some((voxel, &id)) = ids
        .iter()
        .enumerate()
        .find(|&(_, id)| !LEARNING_MAP_INV.contains(id))
    {
        let hint = if id < NUM_CLASSES as u16 {
            " (class indices written instead of original ids?)"
        } else {
            ""
        };
        return Err(SceneError::format(
            origin,
            format!("voxel {voxel}"),
            "an original id of learning_map_inv (0, 10, 11, 15, ... 81)",
            format!("{id}{hint}"),
        ));
    }
    Ok(())
}

/// Packs every `sequences/SS/predictions/*.label` under `pred_root` into the zip `out`,
/// checking each file first ([`check_prediction_bytes`]); `description` becomes
/// `description.txt`. Sequences without a `predictions` directory are skipped; no prediction
/// at all is an error.
pub fn pack_submission(
    pred_root: &KittiRoot,
    out: &Path,
    description: Option<&str>,
) -> Result<SubmissionSummary> {
    let mut plan = Vec::new();
    for seq in pred_root.list_sequences()? {
        let dir = pred_root.predictions_dir(&seq);
        if !dir.is_dir() {
            continue;
        }
        let frames = list_frames(&dir, "label")?;
        if !frames.is_empty() {
            plan.push((seq, frames));
        }
    }
    if plan.is_empty() {
        return Err(SceneError::format(
            pred_root.path(),
            "sequences/SS/predictions",
            "at least one NNNNNN.label",
            "none",
        ));
    }
    let zip_err = |cause| SceneError::Zip {
        path: out.to_path_buf(),
        cause,
    };
    let io_err = |e| SceneError::io(out, "write", e);
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .map_err(|e| SceneError::io(parent, "create directory", e))?;
    }
    let file = std::fs::File::create(out).map_err(|e| SceneError::io(out, "create", e))?;
    let mut zip = zip::ZipWriter::new(std::io::BufWriter::new(file));
    let options = SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .last_modified_time(zip::DateTime::default())
        .unix_permissions(0o644);
    let dir_options = options.unix_permissions(0o755);
    zip.add_directory("sequences/", dir_options)
        .map_err(zip_err)?;
    let mut files = 0;
    for (seq, frames) in &plan {
        zip.add_directory(format!("sequences/{seq}/"), dir_options)
            .map_err(zip_err)?;
        zip.add_directory(format!("sequences/{seq}/predictions/"), dir_options)
            .map_err(zip_err)?;
        for frame in frames {
            let path = pred_root.prediction_path(seq, frame);
            let bytes = read_file(&path)?;
            check_prediction_bytes(&bytes, &path)?;
            zip.start_file(
                format!("sequences/{seq}/predictions/{frame}.label"),
                options,
            )
            .map_err(zip_err)?;
            zip.write_all(&bytes).map_err(io_err)?;
            files += 1;
        }
    }
    if let Some(text) = description {
        zip.start_file("description.txt", options)
            .map_err(zip_err)?;
        zip.write_all(text.as_bytes()).map_err(io_err)?;
    }
    let mut writer = zip.finish().map_err(zip_err)?;
    writer.flush().map_err(io_err)?;
    Ok(SubmissionSummary {
        sequences: plan.into_iter().map(|(s, _)| s).collect(),
        files,
    })
}
