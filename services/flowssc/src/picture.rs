//! The per-frame picture of `flowssc infer --png` / `flowssc run`: camera image | coarse |
//! refined, isometric views with the official colours and a legend.

use std::path::Path;

use flowssc_scene::LabelGrid;
use flowssc_scene::image_io::{RgbImage, write_png};
use flowssc_scene::render::{self, Palette};

/// Panel height in pixels.
const HEIGHT: usize = 360;

/// Writes the picture of one frame to `path` (parent folders created).
pub fn write_frame_picture(
    path: &Path,
    image: Option<&RgbImage>,
    coarse: &LabelGrid,
    refined: &LabelGrid,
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
    let mut legend = render::legend_for(&[coarse], &palette);
    for entry in render::legend_for(&[refined], &palette) {
        if !legend.contains(&entry) {
            legend.push(entry);
        }
    }
    let picture = render::compose(&panels, &legend, HEIGHT);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    write_png(path, &picture)?;
    Ok(())
}
