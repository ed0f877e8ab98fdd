//! The per-frame picture of `flowssc infer --png`: camera image | coarse | refined | ground
//! truth (when the data root has it), isometric views with the official colours and a legend.

use std::path::Path;

use flowssc_scene::grid_map::downsample;
use flowssc_scene::image_io::{RgbImage, write_png};
use flowssc_scene::render::{self, Palette};
use flowssc_scene::voxel_io::{read_label, read_mask};
use flowssc_scene::{GridDims, LabelGrid};

/// Panel height in pixels.
const HEIGHT: usize = 360;

/// Writes the picture of one frame to `path` (parent folders created).
pub fn write_frame_picture(
    path: &Path,
    image: Option<&RgbImage>,
    coarse: &LabelGrid,
    refined: &LabelGrid,
    truth: Option<&LabelGrid>,
) -> anyhow::Result<()> {
    let palette = Palette::semantic_kitti();
    let mut panels = Vec::new();
    if let Some(image) = image {
        panels.push(("camera".to_string(), image.clone()));
    }
    panels.push((
        "coarse".to_string(),
        render::isometric(coarse, &palette, 640, None),
    ));
    panels.push((
        "refined".to_string(),
        render::isometric(refined, &palette, 640, None),
    ));
    if let Some(truth) = truth {
        panels.push((
            "ground truth".to_string(),
            render::isometric(truth, &palette, 640, None),
        ));
    }
    let mut grids = vec![coarse, refined];
    grids.extend(truth);
    let legend = render::legend_for(&grids, &palette);
    let picture = render::compose(&panels, &legend, HEIGHT);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    write_png(path, &picture)?;
    Ok(())
}

/// The ground truth of a frame for the picture: `VOXELS/FRAME.label` with its `.invalid`
/// voxels shown empty, at the grid `dims` of the prediction (SSCNet rule when coarser). `None`
/// when the root has no labels for the frame; a file that cannot be read is logged and skipped
/// (the picture is optional, the prediction is not).
pub fn read_truth(voxels: &Path, frame: &str, dims: GridDims) -> Option<LabelGrid> {
    let label = voxels.join(format!("{frame}.label"));
    if !label.is_file() {
        return None;
    }
    let read = || -> anyhow::Result<LabelGrid> {
        let mut grid = read_label(&label)?;
        let invalid = voxels.join(format!("{frame}.invalid"));
        if invalid.is_file() {
            let mask = read_mask(&invalid)?;
            for (v, &bad) in grid.as_mut_slice().iter_mut().zip(mask.as_slice()) {
                if bad {
                    *v = 0;
                }
            }
        }
        if grid.dims() == dims {
            return Ok(grid);
        }
        let full = grid.dims();
        let mut small = vec![0u8; dims.nx * dims.ny * dims.nz];
        downsample(
            grid.as_slice(),
            [full.nx, full.ny, full.nz],
            &mut small,
            [dims.nx, dims.ny, dims.nz],
        )?;
        Ok(LabelGrid::from_vec(dims, small).expect("downsample fills dims"))
    };
    match read() {
        Ok(grid) => Some(grid),
        Err(e) => {
            tracing::warn!(path = %label.display(), "ground truth left out of the picture: {e:#}");
            None
        }
    }
}
