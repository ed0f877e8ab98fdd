//! PLY export of voxel grids for external viewers (MeshLab, CloudCompare, Blender): binary
//! little-endian, either one coloured point per drawn voxel (its centre, LiDAR frame, metres) or
//! one coloured cube per drawn voxel (8 vertices, 6 quads).

use std::path::Path;

use crate::error::{Result, write_file};
use crate::grid::{GridDims, LabelGrid};

use super::palette::Palette;

/// What each voxel becomes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyStyle {
    /// One vertex at the voxel centre.
    Points,
    /// A cube of 8 vertices and 6 quad faces.
    Cubes,
}

/// Encodes the drawn voxels of `grid` (which covers the SemanticKITTI extent) as PLY bytes.
pub fn encode_ply(grid: &LabelGrid, palette: &Palette, style: PlyStyle) -> Vec<u8> {
    let dims = grid.dims();
    let voxels: Vec<(usize, u8)> = grid
        .as_slice()
        .iter()
        .enumerate()
        .filter(|&(_, &v)| Palette::is_drawn(v))
        .map(|(n, &v)| (n, v))
        .collect();
    let n = voxels.len();
    let (vertices, faces) = match style {
        PlyStyle::Points => (n, 0),
        PlyStyle::Cubes => (8 * n, 6 * n),
    };
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment flowssc voxel export ({} voxels, {} m)\nelement vertex {vertices}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n",
        n,
        dims.voxel_size()
    );
    if style == PlyStyle::Cubes {
        header.push_str(&format!(
            "element face {faces}\nproperty list uchar int vertex_indices\n"
        ));
    }
    header.push_str("end_header\n");
    let mut out = header.into_bytes();
    let half = dims.voxel_size() / 2.0;
    for &(index, value) in &voxels {
        let (i, j, k) = dims.coords(index);
        let c = dims.voxel_centre(i, j, k);
        let rgb = palette.colour(value);
        match style {
            PlyStyle::Points => vertex(&mut out, c, rgb),
            PlyStyle::Cubes => {
                for corner in 0..8 {
                    let p =
                        [0, 1, 2].map(|a| c[a] + if corner >> a & 1 == 1 { half } else { -half });
                    vertex(&mut out, p, rgb);
                }
            }
        }
    }
    if style == PlyStyle::Cubes {
        // Corner bit a set = +half along axis a; quads wound outward.
        const QUADS: [[u32; 4]; 6] = [
            [0, 2, 6, 4],
            [1, 5, 7, 3],
            [0, 4, 5, 1],
            [2, 3, 7, 6],
            [0, 1, 3, 2],
            [4, 6, 7, 5],
        ];
        for n in 0..voxels.len() as u32 {
            for q in QUADS {
                out.push(4);
                for v in q {
                    out.extend_from_slice(&(8 * n + v).to_le_bytes());
                }
            }
        }
    }
    out
}

fn vertex(out: &mut Vec<u8>, p: [f64; 3], rgb: [u8; 3]) {
    for c in p {
        out.extend_from_slice(&(c as f32).to_le_bytes());
    }
    out.extend_from_slice(&rgb);
}

/// Writes [`encode_ply`] to `path`.
pub fn write_ply(path: &Path, grid: &LabelGrid, palette: &Palette, style: PlyStyle) -> Result<()> {
    write_file(path, &encode_ply(grid, palette, style))
}

/// The number of voxels a grid of `dims` exports (drawn values only).
pub fn drawn_count(grid: &LabelGrid) -> usize {
    let _: GridDims = grid.dims();
    grid.as_slice()
        .iter()
        .filter(|&&v| Palette::is_drawn(v))
        .count()
}
