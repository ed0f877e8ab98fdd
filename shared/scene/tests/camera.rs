//! Camera projection (exact `P2 * Tr` and MonoScene's K-only), the TOML camera, KITTI layout.

use std::path::Path;

use flowssc_scene::camera::*;
use flowssc_scene::grid::GridDims;
use flowssc_scene::kitti::*;
use flowssc_scene::{Calib, Mat34};
use proptest::prelude::*;

fn seq08() -> Calib {
    Calib {
        p2: [
            [707.0912, 0.0, 601.8873, 46.88783],
            [0.0, 707.0912, 183.1104, 0.1178601],
            [0.0, 0.0, 1.0, 0.006203223],
        ],
        tr: [
            [
                -0.001857739385241,
                -0.999965951351,
                -0.008039975204516,
                -0.004784029760483,
            ],
            [
                -0.006481465826011,
                0.008051860151134,
                -0.9999466081774,
                -0.07337429464231,
            ],
            [
                0.9999773098287,
                -0.001805528627661,
                -0.006496203536139,
                -0.3339968064433,
            ],
        ],
    }
}

fn mul34(a: &Mat34, p: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|r| a[r][0] * p[0] + a[r][1] * p[1] + a[r][2] * p[2] + a[r][3])
}

#[test]
fn exact_projection_equals_p2_times_tr() {
    let calib = seq08();
    let cam = Camera::from_calib(&calib, 1226, 370, Projection::Exact);
    for point in [[10.0, 0.0, 0.0], [20.1, -3.3, 1.1], [5.5, 4.0, -1.5]] {
        let rect = mul34(&calib.tr, point);
        let h: [f64; 3] = std::array::from_fn(|r| {
            calib.p2[r][0] * rect[0]
                + calib.p2[r][1] * rect[1]
                + calib.p2[r][2] * rect[2]
                + calib.p2[r][3]
        });
        let (u, v, _) = cam.project(point);
        assert!((u - h[0] / h[2]).abs() < 1e-9 && (v - h[1] / h[2]).abs() < 1e-9);
    }
    // MonoScene's: K * Tr, no P2 translation.
    let mono = Camera::from_calib(&calib, 1226, 370, Projection::MonoScene);
    let point = [10.0, 0.0, 0.0];
    let c = mul34(&calib.tr, point);
    let (u, v, d) = mono.project(point);
    assert!((u - (707.0912 * c[0] / c[2] + 601.8873)).abs() < 1e-9);
    assert!((v - (707.0912 * c[1] / c[2] + 183.1104)).abs() < 1e-9);
    assert!((d - c[2]).abs() < 1e-12);
    // The two differ by the ~6 cm baseline of camera 2: a few pixels at 10 m.
    let (ue, _, _) = cam.project(point);
    assert!((ue - u).abs() > 1.0 && (ue - u).abs() < 10.0);
}

#[test]
fn fov_mask_of_the_grid() {
    let cam = Camera::from_calib(&seq08(), CROP_WIDTH, CROP_HEIGHT, Projection::MonoScene);
    let proj = project_voxels(&cam, GridDims::FULL);
    let seen = proj.fov.count();
    // The camera sees a wedge of about 81 degrees ahead (|y| < 0.86 x), minus what is below
    // the lower image edge near the car: about 2/3 of the grid.
    let fraction = seen as f64 / GridDims::FULL.len() as f64;
    assert!(fraction > 0.55 && fraction < 0.75, "{fraction}");
    // Straight ahead at 20 m, road height: in view; beside the car: not.
    let ahead = GridDims::FULL.index(100, 128, 8);
    let beside = GridDims::FULL.index(0, 0, 8);
    assert!(proj.fov.as_slice()[ahead] && !proj.fov.as_slice()[beside]);
    let [u, v] = proj.pixels[ahead];
    assert!((0.0..1220.0).contains(&u) && (0.0..370.0).contains(&v));
    assert!(proj.depth[ahead] > 19.0 && proj.depth[ahead] < 21.0);
    let coarse = project_voxels(&cam, GridDims::FULL.downsampled(2).unwrap());
    assert_eq!(
        coarse.fov.dims(),
        GridDims {
            nx: 128,
            ny: 128,
            nz: 16
        }
    );
}

const TOML: &str = "
width = 1220
height = 370
intrinsics = { fx = 707.0912, fy = 707.0912, cx = 601.8873, cy = 183.1104 }
lidar-to-camera = [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]]
";

#[test]
fn toml_camera() {
    let cam = Camera::from_toml(TOML, Path::new("cam.toml")).unwrap();
    assert_eq!(cam.config().width, 1220);
    // A point 10 m ahead projects onto the principal point.
    let (u, v, d) = cam.project([10.0, 0.0, 0.0]);
    assert!((u - 601.8873).abs() < 1e-9 && (v - 183.1104).abs() < 1e-9 && d == 10.0);
    assert!(cam.in_view(u, v, d));
    let back = Camera::from_toml(&cam.to_toml(), Path::new("t")).unwrap();
    assert_eq!(back, cam);
    let half = cam.scaled(0.5);
    assert_eq!((half.config().width, half.config().height), (610, 185));

    let unknown = format!("{TOML}\nskew = 0.0\n");
    let msg = Camera::from_toml(&unknown, Path::new("cam.toml"))
        .unwrap_err()
        .to_string();
    assert!(msg.contains("cam.toml") && msg.contains("skew"), "{msg}");
    let bad = TOML.replace("[1.0, 0.0, 0.0, 0.0]]", "[2.0, 0.0, 0.0, 0.0]]");
    let msg = Camera::from_toml(&bad, Path::new("cam.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("lidar-to-camera") && msg.contains("orthonormal"),
        "{msg}"
    );
    let bad = TOML.replace("fx = 707.0912", "fx = -1.0");
    assert!(Camera::from_toml(&bad, Path::new("c")).is_err());
    let bad = TOML.replace("width = 1220", "width = 0");
    assert!(Camera::from_toml(&bad, Path::new("c")).is_err());
    let bad = TOML.replace("[0.0, 0.0, -1.0, 0.0], ", "");
    assert!(Camera::from_toml(&bad, Path::new("c")).is_err());
}

#[test]
fn layout_helpers() {
    assert_eq!(image_size(0), Some((1241, 376)));
    assert_eq!(image_size(3), Some((1242, 375)));
    assert_eq!(image_size(8), Some((1226, 370)));
    assert_eq!(image_size(21), Some((1241, 376)));
    assert_eq!(image_size(22), None);
    assert_eq!(sequence_name(8), "08");
    assert_eq!(frame_name(5), "000005");
    let root = KittiRoot::new("/data/kitti");
    assert_eq!(
        root.image_path("08", "000005"),
        Path::new("/data/kitti/sequences/08/image_2/000005.png")
    );
    assert_eq!(
        root.voxel_path("08", "000005", "invalid"),
        Path::new("/data/kitti/sequences/08/voxels/000005.invalid")
    );
    assert_eq!(
        root.calib_path("08"),
        Path::new("/data/kitti/sequences/08/calib.txt")
    );
    assert_eq!(
        root.prediction_path("11", "000000"),
        Path::new("/data/kitti/sequences/11/predictions/000000.label")
    );

    let dir = std::env::temp_dir().join(format!("flowssc-layout-{}", std::process::id()));
    let root = KittiRoot::new(&dir);
    for f in ["000010", "000000", "000005"] {
        let p = root.voxel_path("08", f, "label");
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, b"").unwrap();
    }
    std::fs::write(root.voxel_path("08", "000000", "bin"), b"").unwrap();
    std::fs::create_dir_all(root.sequence_dir("00")).unwrap();
    assert_eq!(root.list_sequences().unwrap(), vec!["00", "08"]);
    assert_eq!(
        list_frames(&root.voxels_dir("08"), "label").unwrap(),
        vec!["000000", "000005", "000010"]
    );
    let msg = list_frames(&root.voxels_dir("09"), "label")
        .unwrap_err()
        .to_string();
    assert!(msg.contains("09"), "{msg}");
    std::fs::remove_dir_all(&dir).unwrap();
}

proptest! {
    #[test]
    fn toml_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
        if let Ok(text) = std::str::from_utf8(&bytes) {
            let _ = Camera::from_toml(text, Path::new("fuzz"));
        }
    }

    #[test]
    fn toml_mutations_never_panic(pos in 0usize..260, ch in any::<char>()) {
        let mut text: Vec<char> = TOML.chars().collect();
        if pos < text.len() { text[pos] = ch; }
        let text: String = text.into_iter().collect();
        let _ = Camera::from_toml(&text, Path::new("fuzz"));
    }
}
