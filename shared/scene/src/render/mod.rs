//! Pictures of voxel grids, pure Rust and headless: bird's-eye and isometric views with the
//! official SemanticKITTI colours, FOV darkening, legends, titled side-by-side panels, PNG
//! output, and PLY export for external viewers.

pub mod bev;
pub mod font;
pub mod fov;
pub mod image;
pub mod iso;
pub mod palette;
pub mod panels;
pub mod ply;
pub mod raycast;

pub use bev::bird_eye;
pub use fov::fov_mask;
pub use image::{Raster, RgbImage};
pub use iso::isometric;
pub use palette::Palette;
pub use panels::{LegendEntry, compose};
pub use ply::{PlyStyle, encode_ply, write_ply};

use crate::grid::LabelGrid;

/// Legend entries for every value drawn in any of `grids`, in value order.
pub fn legend_for(grids: &[&LabelGrid], palette: &Palette) -> Vec<LegendEntry> {
    let mut present = [false; 256];
    for g in grids {
        for &v in g.as_slice() {
            present[v as usize] = true;
        }
    }
    (0..=255u8)
        .filter(|&v| present[v as usize] && Palette::is_drawn(v))
        .map(|v| LegendEntry {
            colour: palette.colour(v),
            name: palette.name(v).to_string(),
        })
        .collect()
}
