//! The synthetic generator: determinism, real occlusion, files that round-trip through the
//! crate's readers, and class statistics that resemble SemanticKITTI's.

use std::path::PathBuf;

use flowssc_scene::calib::Calib;
use flowssc_scene::grid::{self, GridDims};
use flowssc_scene::image_io;
use flowssc_scene::labels::{CLASS_NAMES, NUM_CLASSES};
use flowssc_scene::render::Raster;
use flowssc_scene::synth::{self, Camera, SynthConfig, World, dataset, lidar, materials, photo};
use flowssc_scene::voxel_io;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("flowssc-synth-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn the_same_seed_and_frame_give_the_same_bytes_and_other_seeds_differ() {
    let config = SynthConfig::new(7, 3);
    let a = synth::generate(&config, 2);
    let mut world = World::new();
    // A dirty reused world must not leak into the next frame.
    synth::build_world(&SynthConfig::new(99, 0), 5, &mut world);
    let b = synth::generate_in(&config, 2, &mut world);
    assert_eq!(a.labels, b.labels);
    assert_eq!(a.invalid, b.invalid);
    assert_eq!(a.occupancy, b.occupancy);
    assert_eq!(a.image, b.image);
    let c = synth::generate(&SynthConfig::new(8, 3), 2);
    assert_ne!(a.labels, c.labels);
    let next = synth::generate(&config, 3);
    assert_ne!(a.labels, next.labels, "the ego moves between frames");
}

#[test]
fn written_frames_round_trip_through_the_readers() {
    let root = temp_dir("roundtrip");
    let frame = synth::generate(&SynthConfig::new(1, 4), 0);
    dataset::write_calib(&root, 4).unwrap();
    dataset::write_frame(&root, 4, 0, &frame).unwrap();
    let seq = root.join("sequences").join("04");
    let voxels = seq.join("voxels");
    assert_eq!(
        voxel_io::read_label(&voxels.join("000000.label")).unwrap(),
        frame.labels
    );
    assert_eq!(
        voxel_io::read_mask(&voxels.join("000000.invalid")).unwrap(),
        frame.invalid
    );
    assert_eq!(
        voxel_io::read_mask(&voxels.join("000000.bin")).unwrap(),
        frame.occupancy
    );
    assert_eq!(
        std::fs::metadata(voxels.join("000000.label"))
            .unwrap()
            .len(),
        4_194_304
    );
    assert_eq!(
        std::fs::metadata(voxels.join("000000.invalid"))
            .unwrap()
            .len(),
        262_144
    );
    assert_eq!(
        Calib::read(&seq.join("calib.txt")).unwrap(),
        synth::kitti_calib()
    );
    let image = image_io::read_png(&seq.join("image_2").join("000000.png")).unwrap();
    assert_eq!(
        (image.cols(), image.rows()),
        (synth::IMAGE_WIDTH, synth::IMAGE_HEIGHT)
    );
    assert_eq!(image, frame.image);
    std::fs::remove_dir_all(&root).unwrap();
}

/// A hand-built world: a full-height wall along the right of the road (y = -5 m), a box hidden
/// behind it and a marker voxel on the ground 12 m ahead.
fn walled_world() -> (World, [usize; 3], [usize; 3]) {
    let mut w = World::new();
    w.fill_box([0.0, -5.2, -2.0], [102.4, -5.0, 10.8], materials::FACADE_0);
    w.fill_box(
        [20.0, -8.0, -1.6],
        [21.0, -7.0, 0.0],
        materials::CAR_PAINT_0,
    );
    w.fill_box([12.0, -0.2, -2.0], [12.2, 0.0, -1.8], materials::ASPHALT);
    // Grid voxels: (20.1, -7.5, -1.5) m -> (100, 90, 2); (12.1, -0.1, -1.9) m -> (60, 127, 0).
    (w, [100, 90, 2], [60, 127, 0])
}

#[test]
fn the_camera_and_the_lidar_do_not_see_through_a_wall() {
    let (world, hidden, marker) = walled_world();
    let camera = Camera::kitti();
    let (_, hits) = photo::photograph(&world, &camera, 0);
    let world_index = |g: [usize; 3]| {
        World::index(
            g[0] + world::GRID_OFFSET[0],
            g[1] + world::GRID_OFFSET[1],
            g[2] + world::GRID_OFFSET[2],
        ) as u32
    };
    assert!(
        !hits.contains(&world_index(hidden)),
        "a voxel behind the wall was seen"
    );
    assert!(
        hits.contains(&world_index(marker)),
        "the voxel in front of the wall was not seen"
    );
    let volume = world.volume();
    for &h in hits.iter().filter(|&&h| h != u32::MAX) {
        let j = (h as usize / volume.dims[2]) % volume.dims[1];
        assert!(
            World::centre(1, j) > -5.2,
            "a pixel saw y = {} m, behind the wall",
            World::centre(1, j)
        );
    }
    let labels = world.labels();
    let masks = lidar::scan(&labels);
    let d = GridDims::FULL;
    let invalid = |v: [usize; 3]| masks.invalid.as_slice()[d.index(v[0], v[1], v[2])];
    assert!(invalid(hidden), "the hidden voxel is marked observed");
    assert!(!invalid(marker), "the marker voxel is marked unobserved");
    assert!(
        !invalid([100, 128, 10]),
        "free space in front of the wall is marked unobserved"
    );
    assert!(
        invalid([100, 53, 10]),
        "free space behind the wall is marked observed"
    );
    assert!(
        masks.occupancy.as_slice()[d.index(50, 102, 10)],
        "the wall is missing from the scan"
    );
    assert!(!masks.occupancy.as_slice()[d.index(hidden[0], hidden[1], hidden[2])]);
}

use flowssc_scene::synth::world;

#[test]
fn a_single_voxel_shows_at_its_projected_pixel() {
    let mut w = World::new();
    // Grid voxel (60, 140, 10): centre (12.1, 2.5, 0.1) m.
    let (i, j, k) = (60, 140, 10);
    let c = grid::voxel_centre(i, j, k);
    w.fill_box(
        [c[0] - 0.1, c[1] - 0.1, c[2] - 0.1],
        [c[0] + 0.1, c[1] + 0.1, c[2] + 0.1],
        materials::SIGN_RED,
    );
    let camera = Camera::kitti();
    let (image, hits) = photo::photograph(&w, &camera, 0);
    let (u, v, _) = camera.project(c).unwrap();
    let (col, row) = (u.round() as usize, v.round() as usize);
    let expected = World::index(i + world::GRID_OFFSET[0], j + world::GRID_OFFSET[1], k) as u32;
    assert_eq!(hits[row * camera.width + col], expected);
    let px = image.pixel(col, row).unwrap();
    assert!(
        px[0] > px[1] + 40 && px[0] > px[2] + 40,
        "the red sign voxel is not red: {px:?}"
    );
    let covered = hits.iter().filter(|&&h| h == expected).count();
    assert!(
        covered > 20,
        "a 0.2 m voxel at 12 m covers ~12x12 px, found {covered}"
    );
}

/// SemanticKITTI's five dominant classes (MonoScene's training-set frequencies: vegetation,
/// road, building, sidewalk, terrain; then car and fence).
const DOMINANT: [&str; 5] = ["vegetation", "road", "building", "sidewalk", "terrain"];
const SMALL: [&str; 8] = [
    "bicycle",
    "motorcycle",
    "person",
    "bicyclist",
    "motorcyclist",
    "pole",
    "traffic-sign",
    "trunk",
];

#[test]
fn class_frequencies_resemble_semantickitti() {
    let mut counts = [0u64; NUM_CLASSES];
    for (seq, frame) in [(0, 0), (1, 5), (2, 10), (3, 3)] {
        let f = synth::generate(&SynthConfig::new(0, seq), frame);
        for (&class, &invalid) in f.labels.as_slice().iter().zip(f.invalid.as_slice()) {
            if !invalid {
                counts[class as usize] += 1;
            }
        }
    }
    let occupied: u64 = counts[1..].iter().sum();
    let share = |name: &str| {
        let c = CLASS_NAMES.iter().position(|&n| n == name).unwrap();
        counts[c] as f64 / occupied as f64
    };
    let mut order: Vec<usize> = (1..NUM_CLASSES).collect();
    order.sort_by_key(|&c| std::cmp::Reverse(counts[c]));
    let ranking: Vec<&str> = order.iter().map(|&c| CLASS_NAMES[c]).collect();
    for name in &ranking[..3] {
        assert!(DOMINANT.contains(name), "top classes {ranking:?}");
    }
    let dominant: f64 = DOMINANT.iter().map(|n| share(n)).sum();
    assert!(
        dominant > 0.7,
        "dominant classes hold {dominant:.2} of the valid occupied voxels; {ranking:?}"
    );
    for name in SMALL {
        assert!(share(name) < 0.03, "{name} holds {:.3}", share(name));
    }
    assert!(
        share("car") > share("person") && share("car") > share("truck"),
        "{ranking:?}"
    );
}
