//! The pinhole camera of KITTI's left colour camera (image_2) and the image ray caster.
//!
//! Geometry: a point `X` of the LiDAR frame maps to pixel `(u, v) = (p0 / p2, p1 / p2)` with
//! `p = P2 * Tr * [X; 1]` (the full projection, as CGFormer; see the notes for MonoScene's
//! variant). Pixel `(c, r)` of the image is centred on `(u, v) = (c, r)` (OpenCV convention), so
//! a voxel whose centre projects to `(u, v)` shows at pixel `(round(u), round(v))`. The ray of a
//! pixel starts at the camera centre `-Tr^-1 * (K^-1 P2[:, 3])` (in LiDAR coordinates) and goes
//! through `Tr^-1`-rotated `K^-1 [c, r, 1]`.

use crate::calib::{Calib, Mat34};

/// Width of the synthetic images: 1226, as KITTI odometry sequences 04-12 (08 included).
pub const IMAGE_WIDTH: usize = 1226;
/// Height of the synthetic images: 370.
pub const IMAGE_HEIGHT: usize = 370;

/// P2 of KITTI odometry sequence 08 (and 04-12).
pub const KITTI_P2: Mat34 = [
    [707.0912, 0.0, 601.8873, 46.88783],
    [0.0, 707.0912, 183.1104, 0.1178601],
    [0.0, 0.0, 1.0, 0.006203223],
];

/// Tr (Velodyne -> rectified cam0) of KITTI odometry sequences 00-02. Paired here with the P2 of
/// sequences 04-12, whose own Tr differs by about 5 cm and 0.14 degrees (under a voxel); kept as
/// it is so the shipped weights' synthetic training data stay reproducible.
pub const KITTI_TR: Mat34 = [
    [
        4.276802385584e-04,
        -9.999672484946e-01,
        -8.084491683471e-03,
        -1.198459927713e-02,
    ],
    [
        -7.210626507497e-03,
        8.081198471645e-03,
        -9.999413164504e-01,
        -5.403984729748e-02,
    ],
    [
        9.999738645903e-01,
        4.859485810390e-04,
        -7.206933692422e-03,
        -2.921968648686e-01,
    ],
];

/// The calibration written with every synthetic sequence.
pub fn kitti_calib() -> Calib {
    Calib {
        p2: KITTI_P2,
        tr: KITTI_TR,
    }
}

/// A camera ready for ray casting and projection, all in LiDAR coordinates.
#[derive(Clone, Debug)]
pub struct Camera {
    calib: Calib,
    /// Camera centre in LiDAR coordinates.
    pub centre: [f64; 3],
    /// Rotation camera -> LiDAR (inverse of Tr's 3x3).
    cam_to_lidar: [[f64; 3]; 3],
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
}

impl Camera {
    /// The camera of a calibration and image size; `None` when `P2`'s 3x3 part is not upper
    /// triangular with a non-zero diagonal or `Tr`'s rotation is singular.
    pub fn new(calib: &Calib, width: usize, height: usize) -> Option<Camera> {
        let k = calib.intrinsics();
        if k[1][0] != 0.0 || k[2][0] != 0.0 || k[2][1] != 0.0 || (0..3).any(|n| k[n][n] == 0.0) {
            return None;
        }
        let r = [0, 1, 2].map(|a| [calib.tr[a][0], calib.tr[a][1], calib.tr[a][2]]);
        let r_inv = invert3(r)?;
        let p4 = [calib.p2[0][3], calib.p2[1][3], calib.p2[2][3]];
        // P2 = K [I | t2]: the camera centre in rectified cam0 coordinates is -t2.
        let t2 = solve_upper(&k, p4);
        let c_cam0 = [-t2[0], -t2[1], -t2[2]];
        let t = [calib.tr[0][3], calib.tr[1][3], calib.tr[2][3]];
        let centre = mat_vec(
            &r_inv,
            [c_cam0[0] - t[0], c_cam0[1] - t[1], c_cam0[2] - t[2]],
        );
        Some(Camera {
            calib: *calib,
            centre,
            cam_to_lidar: r_inv,
            width,
            height,
        })
    }

    /// The synthetic camera: [`kitti_calib`] at [`IMAGE_WIDTH`] x [`IMAGE_HEIGHT`].
    pub fn kitti() -> Camera {
        Camera::new(&kitti_calib(), IMAGE_WIDTH, IMAGE_HEIGHT).expect("valid KITTI calibration")
    }

    /// Unit direction (LiDAR coordinates) of the ray through image point (u, v).
    pub fn ray(&self, u: f64, v: f64) -> [f64; 3] {
        let k = self.calib.intrinsics();
        let d = mat_vec(&self.cam_to_lidar, solve_upper(&k, [u, v, 1.0]));
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        d.map(|c| c / n)
    }

    /// Image point (u, v) and depth of a LiDAR-frame point; `None` behind the camera.
    pub fn project(&self, x: [f64; 3]) -> Option<(f64, f64, f64)> {
        project(&self.calib, x)
    }

    /// Whether a LiDAR-frame point projects inside the image (pixel centres `0..width`,
    /// `0..height` after rounding) in front of the camera.
    pub fn sees(&self, x: [f64; 3]) -> bool {
        match self.project(x) {
            Some((u, v, _)) => {
                let (c, r) = (u.round(), v.round());
                c >= 0.0 && r >= 0.0 && c < self.width as f64 && r < self.height as f64
            }
            None => false,
        }
    }
}

/// `p = P2 * Tr * [x; 1]`; (u, v, depth) with `depth = p2 > 0`, else `None`.
pub fn project(calib: &Calib, x: [f64; 3]) -> Option<(f64, f64, f64)> {
    let tr = &calib.tr;
    let c = [0, 1, 2].map(|a| tr[a][0] * x[0] + tr[a][1] * x[1] + tr[a][2] * x[2] + tr[a][3]);
    let p2 = &calib.p2;
    let p = [0, 1, 2].map(|a| p2[a][0] * c[0] + p2[a][1] * c[1] + p2[a][2] * c[2] + p2[a][3]);
    (p[2] > 1e-9).then(|| (p[0] / p[2], p[1] / p[2], p[2]))
}

fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|a| m[a][0] * v[0] + m[a][1] * v[1] + m[a][2] * v[2])
}

/// Solves `K x = b` for upper-triangular K.
fn solve_upper(k: &[[f64; 3]; 3], b: [f64; 3]) -> [f64; 3] {
    let z = b[2] / k[2][2];
    let y = (b[1] - k[1][2] * z) / k[1][1];
    let x = (b[0] - k[0][1] * y - k[0][2] * z) / k[0][0];
    [x, y, z]
}

fn invert3(m: [[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let c = |r: usize, s: usize| {
        let (r1, r2) = ((r + 1) % 3, (r + 2) % 3);
        let (s1, s2) = ((s + 1) % 3, (s + 2) % 3);
        m[r1][s1] * m[r2][s2] - m[r1][s2] * m[r2][s1]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    if det.abs() < 1e-12 {
        return None;
    }
    // inverse[i][j] = cofactor(j, i) / det
    Some([0, 1, 2].map(|i| [0, 1, 2].map(|j| c(j, i) / det)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rays_reproject_to_their_pixel() {
        let cam = Camera::kitti();
        for &(u, v) in &[(0.0, 0.0), (601.0, 183.0), (1225.0, 369.0), (17.0, 300.0)] {
            let d = cam.ray(u, v);
            let p = [0, 1, 2].map(|a| cam.centre[a] + 20.0 * d[a]);
            let (pu, pv, depth) = cam.project(p).unwrap();
            assert!(
                (pu - u).abs() < 1e-6 && (pv - v).abs() < 1e-6,
                "{u},{v} -> {pu},{pv}"
            );
            assert!(depth > 0.0);
        }
    }

    #[test]
    fn the_camera_sits_forward_of_the_lidar_at_about_its_height_and_looks_forward() {
        let cam = Camera::kitti();
        assert!((0.2..0.4).contains(&cam.centre[0]), "{:?}", cam.centre);
        assert!(cam.centre[2].abs() < 0.1);
        let d = cam.ray(601.8873, 183.1104);
        assert!(d[0] > 0.99);
        assert!(!cam.sees([-5.0, 0.0, 0.0]));
        assert!(cam.sees([20.0, 0.0, -1.0]));
    }
}
