//! Pinhole cameras and the projection of voxel centres into the image.
//!
//! A [`Camera`] is intrinsics (fx, fy, cx, cy, zero skew), a 3x4 rigid transform from the LiDAR
//! (voxel grid) frame to the camera frame, and an image size. A voxel centre `c` projects as
//! `p = E [c; 1]`, `u = fx px / pz + cx`, `v = fy py / pz + cy`; it is in the field of view when
//! `pz > 0`, `0 <= u < width` and `0 <= v < height` (MonoScene's FOV mask, on unrounded pixels).
//!
//! From a KITTI `calib.txt` there are two conventions ([`Projection`]):
//! - [`Projection::Exact`] (CGFormer, and the default here): `P2 * Tr`. P2 is `K [I | t]` with a
//!   small baseline offset `t = K^-1 P2[:, 3]` of camera 2 relative to camera 0; it is folded into
//!   the extrinsic, so the projection equals `P2 * Tr` exactly.
//! - [`Projection::MonoScene`]: `K = P2[:3, :3]` applied to `Tr` alone, ignoring P2's
//!   translation (about 6 cm; MonoScene's authors acknowledge it as a mistake). Use it to
//!   reproduce MonoScene-family numbers bit for bit.
//!
//! Users' own cameras are described in TOML ([`CameraConfig`]):
//!
//! ```toml
//! width = 1220
//! height = 370
//! intrinsics = { fx = 707.0912, fy = 707.0912, cx = 601.8873, cy = 183.1104 }
//! # 3x4 row-major rigid transform, LiDAR/grid frame (x forward, y left, z up) -> camera frame
//! # (x right, y down, z forward).
//! lidar-to-camera = [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]]
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::calib::{Calib, Mat34};
use crate::error::{Result, SceneError, read_file, write_file};
use crate::grid::{GridDims, VoxelMask};

/// Which projection a KITTI calibration gives (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Projection {
    /// `P2 * Tr`, exactly.
    #[default]
    Exact,
    /// `K = P2[:3, :3]` times `Tr`, ignoring P2's translation, as MonoScene does.
    MonoScene,
}

/// Pinhole intrinsics in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Intrinsics {
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels.
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
}

/// A camera as users write it in TOML (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct CameraConfig {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Pinhole intrinsics.
    pub intrinsics: Intrinsics,
    /// 3x4 row-major rigid transform from the LiDAR (grid) frame to the camera frame.
    pub lidar_to_camera: Mat34,
}

/// A validated camera (see [`CameraConfig`] for the fields).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    config: CameraConfig,
}

impl Camera {
    /// Validates a configuration: positive size and focal lengths, finite numbers, and a
    /// rotation part with orthonormal rows (within 1e-3). `origin` names the file in errors.
    pub fn new(config: CameraConfig, origin: &Path) -> Result<Camera> {
        let bad = |field: &str, expected: &str, found: String| {
            SceneError::format(origin, field, expected, found)
        };
        if config.width == 0 || config.height == 0 {
            return Err(bad(
                "width/height",
                "positive pixels",
                format!("{}x{}", config.width, config.height),
            ));
        }
        let k = config.intrinsics;
        for (name, v) in [("fx", k.fx), ("fy", k.fy), ("cx", k.cx), ("cy", k.cy)] {
            if !v.is_finite() {
                return Err(bad(name, "a finite number", format!("{v}")));
            }
        }
        if k.fx <= 0.0 || k.fy <= 0.0 {
            return Err(bad("fx/fy", "positive", format!("{} / {}", k.fx, k.fy)));
        }
        let e = &config.lidar_to_camera;
        if let Some(v) = e.iter().flatten().find(|v| !v.is_finite()) {
            return Err(bad("lidar-to-camera", "finite numbers", format!("{v}")));
        }
        for a in 0..3 {
            for b in 0..3 {
                let dot: f64 = (0..3).map(|n| e[a][n] * e[b][n]).sum();
                let want = if a == b { 1.0 } else { 0.0 };
                if (dot - want).abs() > 1e-3 {
                    return Err(bad(
                        "lidar-to-camera",
                        "a rotation with orthonormal rows",
                        format!("row {a} . row {b} = {dot}"),
                    ));
                }
            }
        }
        Ok(Camera { config })
    }

    /// Builds the camera of a KITTI calibration for an image of `width x height` pixels.
    pub fn from_calib(calib: &Calib, width: u32, height: u32, projection: Projection) -> Camera {
        let p = &calib.p2;
        let (fx, fy, cx, cy) = (p[0][0], p[1][1], p[0][2], p[1][2]);
        let mut extrinsic = calib.tr;
        if projection == Projection::Exact {
            // t = K^-1 P2[:, 3] for K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]] (upper triangular).
            let s = p[0][1];
            let tz = p[2][3];
            let ty = (p[1][3] - cy * tz) / fy;
            let tx = (p[0][3] - s * ty - cx * tz) / fx;
            for (row, t) in extrinsic.iter_mut().zip([tx, ty, tz]) {
                row[3] += t;
            }
            // A non-zero skew (never in KITTI) would be lost in `Intrinsics`; fold it as a shear
            // of the first row instead.
            if s != 0.0 {
                let shear = s / fx;
                let second = extrinsic[1];
                for n in 0..4 {
                    extrinsic[0][n] += shear * second[n];
                }
            }
        }
        Camera {
            config: CameraConfig {
                width,
                height,
                intrinsics: Intrinsics { fx, fy, cx, cy },
                lidar_to_camera: extrinsic,
            },
        }
    }

    /// Parses and validates a TOML camera description.
    pub fn from_toml(text: &str, origin: &Path) -> Result<Camera> {
        let config: CameraConfig = toml::from_str(text).map_err(|e| {
            let field = e
                .span()
                .map(|s| format!("TOML at byte {}", s.start))
                .unwrap_or_else(|| "TOML".into());
            SceneError::format(
                origin,
                field,
                "a camera description (width, height, intrinsics, lidar-to-camera)",
                e.message().to_string(),
            )
        })?;
        Camera::new(config, origin)
    }

    /// Reads a TOML camera description.
    pub fn read_toml(path: &Path) -> Result<Camera> {
        let bytes = read_file(path)?;
        let text = std::str::from_utf8(&bytes)
            .map_err(|_| SceneError::format(path, "text", "UTF-8", "invalid UTF-8"))?;
        Camera::from_toml(text, path)
    }

    /// Formats as TOML (parsed back by [`Camera::from_toml`]).
    pub fn to_toml(&self) -> String {
        toml::to_string(&self.config).expect("a camera config always serialises")
    }

    /// Writes the TOML description, creating parent directories.
    pub fn write_toml(&self, path: &Path) -> Result<()> {
        write_file(path, self.to_toml().as_bytes())
    }

    /// The configuration.
    pub fn config(&self) -> &CameraConfig {
        &self.config
    }

    /// The camera with the image cropped to its top-left `width x height` (the 1220x370 crop of
    /// MonoScene keeps the principal point).
    pub fn cropped(&self, width: u32, height: u32) -> Camera {
        let mut c = *self;
        c.config.width = width.min(self.config.width);
        c.config.height = height.min(self.config.height);
        c
    }

    /// The camera for an image scaled by `scale` (feature maps at 1/2, 1/4, 1/8): pixel
    /// centres stay aligned with `u' = scale * u`.
    pub fn scaled(&self, scale: f64) -> Camera {
        let mut c = *self;
        let k = &mut c.config.intrinsics;
        k.fx *= scale;
        k.fy *= scale;
        k.cx *= scale;
        k.cy *= scale;
        c.config.width = ((f64::from(self.config.width) * scale).round() as u32).max(1);
        c.config.height = ((f64::from(self.config.height) * scale).round() as u32).max(1);
        c
    }

    /// Projects a point of the LiDAR frame: (u, v, depth). Depth is the camera-frame z.
    pub fn project(&self, point: [f64; 3]) -> (f64, f64, f64) {
        let e = &self.config.lidar_to_camera;
        let cam: [f64; 3] = std::array::from_fn(|r| {
            e[r][0] * point[0] + e[r][1] * point[1] + e[r][2] * point[2] + e[r][3]
        });
        let k = &self.config.intrinsics;
        let u = k.fx * cam[0] / cam[2] + k.cx;
        let v = k.fy * cam[1] / cam[2] + k.cy;
        (u, v, cam[2])
    }

    /// Whether a projection lies in the image and in front of the camera.
    pub fn in_view(&self, u: f64, v: f64, depth: f64) -> bool {
        depth > 0.0
            && u >= 0.0
            && v >= 0.0
            && u < f64::from(self.config.width)
            && v < f64::from(self.config.height)
    }
}

/// Projections of every voxel centre of a grid, C order.
#[derive(Clone, Debug, PartialEq)]
pub struct VoxelProjection {
    /// Pixel coordinates (u, v) per voxel (meaningless where `fov` is false).
    pub pixels: Vec<[f32; 2]>,
    /// Camera-frame depth per voxel, metres.
    pub depth: Vec<f32>,
    /// Whether the voxel centre is in the field of view.
    pub fov: VoxelMask,
}

/// Projects every voxel centre of `dims` (for the full grid, MonoScene's `vox2pix`; for
/// 128x128x16, the FLoSP grid of 0.4 m voxels).
pub fn project_voxels(camera: &Camera, dims: GridDims) -> VoxelProjection {
    let n = dims.len();
    let mut pixels = Vec::with_capacity(n);
    let mut depth = Vec::with_capacity(n);
    let mut fov = Vec::with_capacity(n);
    for i in 0..dims.nx {
        for j in 0..dims.ny {
            for k in 0..dims.nz {
                let (u, v, d) = camera.project(dims.voxel_centre(i, j, k));
                pixels.push([u as f32, v as f32]);
                depth.push(d as f32);
                fov.push(camera.in_view(u, v, d));
            }
        }
    }
    VoxelProjection {
        pixels,
        depth,
        fov: VoxelMask::from_vec(dims, fov).expect("one flag per voxel"),
    }
}
