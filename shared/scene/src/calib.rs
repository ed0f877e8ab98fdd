//! KITTI odometry `calib.txt`: lines `KEY: v1 v2 ...`; the SSC pipelines use `P2` (the left
//! colour camera's 3x4 projection, rectified) and `Tr` (3x4 Velodyne -> rectified cam0), each 12
//! floats in row-major order. Other keys (`P0`, `P1`, `P3`, ...) are checked to hold numbers and
//! are otherwise ignored.

use std::path::Path;

use crate::error::{Result, SceneError, read_file, write_file};

/// A 3x4 row-major matrix.
pub type Mat34 = [[f64; 4]; 3];

/// The calibration the SSC pipelines need.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calib {
    /// Projection of the left colour camera (image_2), rectified coordinates -> pixels.
    pub p2: Mat34,
    /// Velodyne (LiDAR, voxel grid frame) -> rectified camera 0.
    pub tr: Mat34,
}

impl Calib {
    /// The intrinsic matrix `K = P2[:3, :3]`.
    pub fn intrinsics(&self) -> [[f64; 3]; 3] {
        let p = &self.p2;
        [
            [p[0][0], p[0][1], p[0][2]],
            [p[1][0], p[1][1], p[1][2]],
            [p[2][0], p[2][1], p[2][2]],
        ]
    }

    /// Formats as `calib.txt` text: a `P2:` and a `Tr:` line, shortest round-trip decimals.
    pub fn to_text(&self) -> String {
        format!("P2: {}\nTr: {}\n", join(&self.p2), join(&self.tr))
    }

    /// Parses `calib.txt` text; `origin` names the file in errors.
    pub fn parse(text: &str, origin: &Path) -> Result<Calib> {
        let mut p2 = None;
        let mut tr = None;
        for (n, line) in text.lines().enumerate() {
            let line_no = n + 1;
            if line.trim().is_empty() {
                continue;
            }
            let Some((key, values)) = line.split_once(':') else {
                return Err(SceneError::format(
                    origin,
                    format!("line {line_no}"),
                    "`KEY: numbers`",
                    format!("{:?}", truncate(line)),
                ));
            };
            let key = key.trim();
            let numbers = parse_numbers(values, origin, line_no, key)?;
            match key {
                "P2" => p2 = Some(to_mat34(&numbers, origin, line_no, key)?),
                "Tr" => tr = Some(to_mat34(&numbers, origin, line_no, key)?),
                _ => {}
            }
        }
        let missing =
            |key: &str| SceneError::format(origin, key, format!("a `{key}:` line"), "none");
        Ok(Calib {
            p2: p2.ok_or_else(|| missing("P2"))?,
            tr: tr.ok_or_else(|| missing("Tr"))?,
        })
    }

    /// Parses `calib.txt` bytes (must be UTF-8).
    pub fn parse_bytes(bytes: &[u8], origin: &Path) -> Result<Calib> {
        let text = std::str::from_utf8(bytes).map_err(|e| {
            SceneError::format(
                origin,
                format!("byte {}", e.valid_up_to()),
                "UTF-8 text",
                "invalid UTF-8",
            )
        })?;
        Self::parse(text, origin)
    }

    /// Reads and parses a `calib.txt` and checks that its geometry is usable
    /// ([`Calib::check_plausible`]).
    pub fn read(path: &Path) -> Result<Calib> {
        let calib = Self::parse_bytes(&read_file(path)?, path)?;
        calib.check_plausible(path)?;
        Ok(calib)
    }

    /// Whether the geometry can be used (what [`Calib::parse`], a pure format check, leaves
    /// open): positive focal lengths `P2[0][0]`, `P2[1][1]` and a positive `P2[2][2]` (1 in
    /// KITTI), and an invertible rotation part of `Tr` (a singular one maps the grid onto a
    /// plane and gives inf / NaN projections).
    pub fn check_plausible(&self, origin: &Path) -> Result<()> {
        let p = &self.p2;
        for (field, value, expected) in [
            ("P2 value 1 (fx)", p[0][0], "a positive focal length"),
            ("P2 value 6 (fy)", p[1][1], "a positive focal length"),
            ("P2 value 11", p[2][2], "a positive value (1 in KITTI)"),
        ] {
            if value <= 0.0 {
                return Err(SceneError::format(
                    origin,
                    field,
                    expected,
                    value.to_string(),
                ));
            }
        }
        let r = &self.tr;
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        if det.abs() < 1e-6 {
            return Err(SceneError::format(
                origin,
                "Tr rotation (values 1-3, 5-7, 9-11)",
                "an invertible 3x3 rotation (determinant 1 for a rigid transform)",
                format!("determinant {det:e}"),
            ));
        }
        Ok(())
    }

    /// Writes `calib.txt` (see [`Calib::to_text`]), creating parent directories.
    pub fn write(&self, path: &Path) -> Result<()> {
        write_file(path, self.to_text().as_bytes())
    }
}

fn join(m: &Mat34) -> String {
    m.iter()
        .flatten()
        .map(|v| format!("{v}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn truncate(line: &str) -> String {
    line.chars().take(60).collect()
}

fn parse_numbers(values: &str, origin: &Path, line_no: usize, key: &str) -> Result<Vec<f64>> {
    values
        .split_whitespace()
        .enumerate()
        .map(|(n, word)| match word.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(SceneError::format(
                origin,
                format!("line {line_no} ({key}) value {}", n + 1),
                "a finite number",
                format!("{:?}", truncate(word)),
            )),
        })
        .collect()
}

fn to_mat34(numbers: &[f64], origin: &Path, line_no: usize, key: &str) -> Result<Mat34> {
    if numbers.len() != 12 {
        return Err(SceneError::format(
            origin,
            format!("line {line_no} ({key})"),
            "12 numbers (3x4 row-major)",
            format!("{} numbers", numbers.len()),
        ));
    }
    let mut m = [[0.0; 4]; 3];
    for (n, &v) in numbers.iter().enumerate() {
        m[n / 4][n % 4] = v;
    }
    Ok(m)
}
