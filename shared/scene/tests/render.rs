//! Pictures: sizes, known voxels at known pixels, empty grids, FOV darkening, legends, panels,
//! PNG round trip and PLY layout.

use std::path::Path;

use flowssc_scene::grid::{GridDims, LabelGrid, VoxelMask};
use flowssc_scene::image_io;
use flowssc_scene::labels::CLASS_COLORS_RGB;
use flowssc_scene::render::iso::IsoView;
use flowssc_scene::render::palette::scale;
use flowssc_scene::render::{self, LegendEntry, Palette, PlyStyle, Raster, RgbImage, bev};

const CAR: u8 = 1;
const ROAD: u8 = 9;

fn grid_with(voxels: &[((usize, usize, usize), u8)]) -> LabelGrid {
    let mut g = LabelGrid::empty_full();
    for &((i, j, k), v) in voxels {
        g.set(i, j, k, v);
    }
    g
}

fn colours(img: &RgbImage) -> std::collections::BTreeSet<[u8; 3]> {
    (0..img.rows())
        .flat_map(|y| (0..img.cols()).map(move |x| (x, y)))
        .map(|(x, y)| img.pixel(x, y).unwrap())
        .collect()
}

#[test]
fn bird_eye_puts_a_voxel_at_its_column_with_x_up_and_y_left() {
    let g = grid_with(&[((10, 20, 31), CAR), ((200, 250, 0), ROAD)]);
    let img = render::bird_eye(&g, &Palette::semantic_kitti(), 3, None);
    assert_eq!((img.cols(), img.rows()), (768, 768));
    let (x, y) = bev::pixel_of(g.dims(), 10, 20, 3);
    assert_eq!((x, y), ((255 - 20) * 3, (255 - 10) * 3));
    // Top layer: full brightness, the official colour exactly.
    for (dx, dy) in [(0, 0), (2, 2)] {
        assert_eq!(
            img.pixel(x + dx, y + dy),
            Some(CLASS_COLORS_RGB[CAR as usize])
        );
    }
    // Bottom layer: darker by the height shading.
    let (x, y) = bev::pixel_of(g.dims(), 200, 250, 3);
    assert_eq!(
        img.pixel(x, y),
        Some(scale(CLASS_COLORS_RGB[ROAD as usize], 0.55 + 0.45 / 32.0))
    );
    assert_eq!(img.pixel(0, 0), Some(bev::BACKGROUND));
}

#[test]
fn the_topmost_voxel_wins_and_ignored_voxels_are_hidden() {
    let g = grid_with(&[
        ((5, 5, 3), ROAD),
        ((5, 5, 20), CAR),
        ((5, 5, 25), 255),
        ((6, 6, 4), 255),
    ]);
    let img = render::bird_eye(&g, &Palette::semantic_kitti(), 1, None);
    let (x, y) = bev::pixel_of(g.dims(), 5, 5, 1);
    assert_eq!(
        img.pixel(x, y),
        Some(scale(
            CLASS_COLORS_RGB[CAR as usize],
            0.55 + 0.45 * 21.0 / 32.0
        ))
    );
    let (x, y) = bev::pixel_of(g.dims(), 6, 6, 1);
    assert_eq!(img.pixel(x, y), Some(bev::BACKGROUND));
}

#[test]
fn empty_grids_render_background_only() {
    let g = LabelGrid::empty_full();
    let pal = Palette::semantic_kitti();
    assert_eq!(
        colours(&render::bird_eye(&g, &pal, 1, None)),
        [bev::BACKGROUND].into()
    );
    let iso = render::isometric(&g, &pal, 300, None);
    assert_eq!(colours(&iso), [render::iso::BACKGROUND].into());
    assert!(render::legend_for(&[&g], &pal).is_empty());
}

#[test]
fn isometric_shows_a_voxel_top_at_its_projection() {
    let g = grid_with(&[((128, 128, 31), CAR)]);
    let img = render::isometric(&g, &Palette::semantic_kitti(), 800, None);
    let view = IsoView::new([256, 256, 32], 800);
    assert_eq!((img.cols(), img.rows()), (view.width, view.height));
    // Centre of the voxel's top face.
    let (u, v) = view.pixel_of([128.5, 128.5, 32.0]);
    assert_eq!(
        img.pixel(u.round() as usize, v.round() as usize),
        Some(CLASS_COLORS_RGB[CAR as usize])
    );
    let inked = colours(&img).len();
    assert!(
        (2..=6).contains(&inked),
        "one cube shows up to three faces plus edges: {inked} colours"
    );
}

#[test]
fn voxels_outside_the_field_of_view_are_darkened() {
    let g = grid_with(&[((10, 20, 31), CAR)]);
    let outside = VoxelMask::filled(GridDims::FULL, false);
    let img = render::bird_eye(&g, &Palette::semantic_kitti(), 1, Some(&outside));
    let (x, y) = bev::pixel_of(g.dims(), 10, 20, 1);
    assert_eq!(
        img.pixel(x, y),
        Some(scale(CLASS_COLORS_RGB[CAR as usize], bev::OUTSIDE_FOV))
    );
    // The KITTI camera sees ahead, not far to the side.
    let calib = flowssc_scene::synth::kitti_calib();
    let fov = render::fov_mask(&calib, GridDims::FULL, 1226, 370);
    let d = GridDims::FULL;
    assert!(fov.as_slice()[d.index(100, 128, 8)]);
    assert!(!fov.as_slice()[d.index(5, 10, 8)]);
}

#[test]
fn panels_have_titles_and_a_legend_of_the_present_classes() {
    let g = grid_with(&[((10, 20, 31), CAR), ((11, 20, 3), ROAD)]);
    let pal = Palette::semantic_kitti();
    let legend = render::legend_for(&[&g], &pal);
    assert_eq!(
        legend,
        vec![
            LegendEntry {
                colour: CLASS_COLORS_RGB[1],
                name: "car".into()
            },
            LegendEntry {
                colour: CLASS_COLORS_RGB[9],
                name: "road".into()
            },
        ]
    );
    let a = RgbImage::filled(100, 50, [10, 200, 10]);
    let b = RgbImage::filled(50, 100, [200, 10, 10]);
    let out = render::compose(&[("A".into(), a), ("B".into(), b)], &legend, 100);
    // Panels scaled to 100 px high: 200 + 50 wide, plus padding.
    assert!(out.cols() >= 250 && out.cols() < 300, "{}", out.cols());
    let c = colours(&out);
    for colour in [
        [10, 200, 10],
        [200, 10, 10],
        CLASS_COLORS_RGB[1],
        CLASS_COLORS_RGB[9],
        render::panels::TEXT,
    ] {
        assert!(c.contains(&colour), "{colour:?} missing");
    }
    let no_legend = render::compose(
        &[("A".into(), RgbImage::filled(100, 50, [1, 2, 3]))],
        &[],
        100,
    );
    assert!(no_legend.rows() < out.rows());
}

#[test]
fn png_round_trips() {
    let mut img = RgbImage::filled(7, 5, [1, 2, 3]);
    img.put(6, 4, [250, 128, 0]);
    let bytes = image_io::encode_png(&img, Path::new("mem.png")).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(
        image_io::decode_png(&bytes, Path::new("mem.png")).unwrap(),
        img
    );
    let err = image_io::decode_png(&bytes[..bytes.len() / 2], Path::new("cut.png")).unwrap_err();
    assert!(err.to_string().contains("cut.png"), "{err}");
}

fn header(bytes: &[u8]) -> (String, usize) {
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    (String::from_utf8(bytes[..end].to_vec()).unwrap(), end)
}

#[test]
fn ply_points_and_cubes_have_the_declared_counts_and_sizes() {
    let g = grid_with(&[((0, 0, 0), CAR), ((255, 255, 31), ROAD), ((3, 4, 5), 255)]);
    let pal = Palette::semantic_kitti();
    let points = render::encode_ply(&g, &pal, PlyStyle::Points);
    let (text, len) = header(&points);
    assert!(text.starts_with("ply\nformat binary_little_endian 1.0\n"));
    assert!(text.contains("element vertex 2\n") && !text.contains("element face"));
    assert_eq!(points.len(), len + 2 * (3 * 4 + 3));
    // First vertex: voxel (0, 0, 0) centre (0.1, -25.5, -1.9), car colour.
    let f = |o: usize| f32::from_le_bytes(points[len + o..len + o + 4].try_into().unwrap());
    assert!((f(0) - 0.1).abs() < 1e-6 && (f(4) + 25.5).abs() < 1e-5 && (f(8) + 1.9).abs() < 1e-6);
    assert_eq!(&points[len + 12..len + 15], &CLASS_COLORS_RGB[1]);
    let cubes = render::encode_ply(&g, &pal, PlyStyle::Cubes);
    let (text, len) = header(&cubes);
    assert!(
        text.contains("element vertex 16\n")
            && text.contains("element face 12\nproperty list uchar int vertex_indices\n")
    );
    assert_eq!(cubes.len(), len + 16 * 15 + 12 * (1 + 4 * 4));
    // The last face indexes the second cube's vertices (8..16).
    let last = &cubes[cubes.len() - 17..];
    assert_eq!(last[0], 4);
    for n in 0..4 {
        let idx = u32::from_le_bytes(last[1 + 4 * n..5 + 4 * n].try_into().unwrap());
        assert!((8..16).contains(&idx));
    }
}
