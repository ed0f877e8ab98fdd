//! `flowssc render`: pictures of voxel grids (and the camera frame) as one PNG, and PLY export.
//!
//! ```text
//! flowssc render --voxels FILE [--voxels FILE2 ...] [--image PNG] --out OUT.png
//!                [--view bev|iso|bev,iso] [--calib calib.txt --fov] [--hide-invalid]
//!                [--ply OUT.ply [--ply-cubes]] [--title T ...]
//! ```
//!
//! FILE: `.label` (original ids; `--class-indices` when it holds class indices), `.npy` (class
//! indices, any dtype the reader accepts) or `.bin` (occupancy, drawn grey). Every FILE gives one
//! panel per view, left to right after the image panel; a legend lists the classes shown.

use std::path::{Path, PathBuf};

use anyhow::Context;
use flowssc_scene::grid::{GridDims, LabelGrid, VoxelMask};
use flowssc_scene::image_io;
use flowssc_scene::npy::{self, LabelEncoding};
use flowssc_scene::render::{self, Palette, PlyStyle, RgbImage};
use flowssc_scene::{Calib, voxel_io};

/// A picture of a grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum View {
    /// Bird's-eye view (topmost voxel per column).
    Bev,
    /// Isometric 3D view.
    Iso,
}

/// Arguments of `flowssc render`.
#[derive(clap::Args)]
pub struct RenderArgs {
    /// Voxel grid files (`.label`, `.npy`, `.bin`); repeat for more panels.
    #[arg(long = "voxels", required = true)]
    pub voxels: Vec<PathBuf>,
    /// Camera image shown as the first panel.
    #[arg(long)]
    pub image: Option<PathBuf>,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Views per grid, comma separated.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "bev")]
    pub view: Vec<View>,
    /// KITTI `calib.txt` (P2, Tr) for `--fov`.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Darken voxels outside the camera's field of view (needs `--calib`).
    #[arg(long, requires = "calib")]
    pub fov: bool,
    /// Image size for `--fov` (default: the `--image` size, else 1226x370).
    #[arg(long, value_names = ["W", "H"], num_args = 2)]
    pub image_size: Option<Vec<u32>>,
    /// Hide voxels marked in a sibling `.invalid` file (`FILE` with extension `.invalid`).
    #[arg(long)]
    pub hide_invalid: bool,
    /// `.label` files hold class indices 0..19 instead of original ids.
    #[arg(long)]
    pub class_indices: bool,
    /// Also export the first grid as PLY.
    #[arg(long)]
    pub ply: Option<PathBuf>,
    /// PLY with one cube per voxel instead of one point.
    #[arg(long, requires = "ply")]
    pub ply_cubes: bool,
    /// Panel titles in order (image first when given); missing ones default to the file name.
    #[arg(long)]
    pub title: Vec<String>,
    /// Panel height in pixels.
    #[arg(long, default_value_t = 400)]
    pub height: usize,
}

/// Runs the subcommand.
pub fn run(args: RenderArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        (16..=4096).contains(&args.height),
        "--height: expected 16..=4096, found {}",
        args.height
    );
    let image = args.image.as_deref().map(image_io::read_png).transpose()?;
    let mut grids = Vec::new();
    for path in &args.voxels {
        let (mut grid, palette) = read_grid(path, args.class_indices)?;
        if args.hide_invalid {
            let invalid_path = path.with_extension("invalid");
            let invalid = voxel_io::read_mask(&invalid_path)
                .with_context(|| format!("--hide-invalid needs {}", invalid_path.display()))?;
            grid.apply_ignore_mask(&invalid)
                .context("the .invalid grid has other dims")?;
        }
        grids.push((path, grid, palette));
    }
    let fov = match (&args.calib, args.fov) {
        (Some(calib), true) => {
            let calib = Calib::read(calib)?;
            let (w, h) = match (&args.image_size, &image) {
                (Some(wh), _) => (wh[0], wh[1]),
                (None, Some(img)) => (img.width, img.height),
                (None, None) => (1226, 370),
            };
            Some(render::fov_mask(&calib, GridDims::FULL, w, h))
        }
        _ => None,
    };
    let mut titles = args.title.iter().cloned();
    let mut panels = Vec::new();
    if let Some(img) = image {
        let default = file_name(args.image.as_deref().expect("image path"));
        panels.push((titles.next().unwrap_or(default), img));
    }
    for (path, grid, palette) in &grids {
        for view in &args.view {
            let picture = draw(grid, palette, *view, fov.as_ref(), args.height);
            let default = format!("{} ({})", file_name(path), view_name(*view));
            panels.push((titles.next().unwrap_or(default), picture));
        }
    }
    let mut legend = Vec::new();
    for (_, grid, palette) in &grids {
        for entry in render::legend_for(&[grid], palette) {
            if !legend.contains(&entry) {
                legend.push(entry);
            }
        }
    }
    let picture = render::compose(&panels, &legend, args.height);
    image_io::write_png(&args.out, &picture)?;
    tracing::info!(out = %args.out.display(), width = picture.width, height = picture.height, "picture written");
    if let Some(ply) = &args.ply {
        let (_, grid, palette) = &grids[0];
        let style = if args.ply_cubes {
            PlyStyle::Cubes
        } else {
            PlyStyle::Points
        };
        render::write_ply(ply, grid, palette, style)?;
        tracing::info!(out = %ply.display(), voxels = render::ply::drawn_count(grid), "PLY written");
    }
    Ok(())
}

fn draw(
    grid: &LabelGrid,
    palette: &Palette,
    view: View,
    fov: Option<&VoxelMask>,
    height: usize,
) -> RgbImage {
    match view {
        // Two pixels per voxel, then scaled to the panel height by the layout.
        View::Bev => render::bird_eye(grid, palette, 2, fov),
        // Wide enough that the panel height is reached without enlarging.
        View::Iso => render::isometric(grid, palette, height * 5 / 3, fov),
    }
}

fn view_name(view: View) -> &'static str {
    match view {
        View::Bev => "bev",
        View::Iso => "iso",
    }
}

fn file_name(path: &Path) -> String {
    path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// Reads a grid and the palette it is drawn with, by file extension.
fn read_grid(path: &Path, class_indices: bool) -> anyhow::Result<(LabelGrid, Palette)> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    let grid = match ext {
        "label" if class_indices => voxel_io::read_label_class_indices(path)?,
        "label" => voxel_io::read_label(path)?,
        "npy" => npy::read_grid(path, LabelEncoding::ClassIndices)?,
        "bin" => {
            let mask = voxel_io::read_mask(path)?;
            let values = mask.as_slice().iter().map(|&b| u8::from(b)).collect();
            let grid = LabelGrid::from_vec(mask.dims(), values).expect("same dims");
            return Ok((grid, Palette::occupancy()));
        }
        other => anyhow::bail!(
            "{}: expected a .label, .npy or .bin voxel file, found extension {other:?}",
            path.display()
        ),
    };
    Ok((grid, Palette::semantic_kitti()))
}
