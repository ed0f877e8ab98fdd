//! NumPy `.npy` label grids (format versions 1.0, 2.0 and 3.0), as MonoScene / VoxFormer store
//! preprocessed ground truth (`labels/SS/NNNNNN_1_1.npy`, float32, values 0-19 and 255) and other
//! methods store predictions.
//!
//! Accepted: dtypes uint8, uint16, int32, int64, float32, float64 (either byte order), C order,
//! shape `(nx, ny, nz)` or flat `(nx * ny * nz,)`. Rejected with an error naming the file:
//! Fortran order, any other shape or dtype, a truncated or oversized payload, NaN or non-integer
//! floats, and values that are not labels in the chosen [`LabelEncoding`].

use std::path::Path;

use crate::error::{Result, SceneError, read_file, write_file};
use crate::grid::{GridDims, LabelGrid};
use crate::labels::{self, IGNORE, NUM_CLASSES};

const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// How the numbers of a prediction or label file map to classes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LabelEncoding {
    /// SSC class indices 0..=19, 255 = ignore (MonoScene, preprocessed `.npy` ground truth).
    #[default]
    ClassIndices,
    /// SemanticKITTI original ids (`.label` files), mapped with the SSC rule.
    OriginalIds,
}

impl LabelEncoding {
    /// Maps one value to a class (0..20 or [`IGNORE`]); `None` when it is not a label.
    pub fn to_class(self, value: i64) -> Option<u8> {
        match self {
            LabelEncoding::ClassIndices => u8::try_from(value)
                .ok()
                .filter(|&v| (v as usize) < NUM_CLASSES || v == IGNORE),
            LabelEncoding::OriginalIds => u16::try_from(value)
                .ok()
                .and_then(labels::original_to_class),
        }
    }

    fn describe(self) -> &'static str {
        match self {
            LabelEncoding::ClassIndices => "a class index 0..=19 or 255",
            LabelEncoding::OriginalIds => "an original label id of semantic-kitti.yaml",
        }
    }
}

/// The element types accepted in `.npy` grids.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NpyDtype {
    /// `u1`.
    U8,
    /// `u2`.
    U16,
    /// `i4`.
    I32,
    /// `i8`.
    I64,
    /// `f4`.
    F32,
    /// `f8`.
    F64,
}

impl NpyDtype {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            NpyDtype::U8 => 1,
            NpyDtype::U16 => 2,
            NpyDtype::I32 | NpyDtype::F32 => 4,
            NpyDtype::I64 | NpyDtype::F64 => 8,
        }
    }

    /// The little-endian `descr` string numpy writes.
    pub fn descr(self) -> &'static str {
        match self {
            NpyDtype::U8 => "|u1",
            NpyDtype::U16 => "<u2",
            NpyDtype::I32 => "<i4",
            NpyDtype::I64 => "<i8",
            NpyDtype::F32 => "<f4",
            NpyDtype::F64 => "<f8",
        }
    }

    fn parse(descr: &str) -> Option<(NpyDtype, bool)> {
        let (big_endian, code) = match descr.as_bytes().first()? {
            b'<' | b'=' => (false, &descr[1..]),
            b'>' => (true, &descr[1..]),
            b'|' => (false, &descr[1..]),
            _ => (false, descr),
        };
        let dtype = match code {
            "u1" => NpyDtype::U8,
            "u2" => NpyDtype::U16,
            "i4" => NpyDtype::I32,
            "i8" => NpyDtype::I64,
            "f4" => NpyDtype::F32,
            "f8" => NpyDtype::F64,
            _ => return None,
        };
        Some((dtype, big_endian))
    }
}

/// The parsed header of a `.npy` file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NpyHeader {
    /// Element type.
    pub dtype: NpyDtype,
    /// Whether elements are big-endian.
    pub big_endian: bool,
    /// Whether the array is stored in Fortran order.
    pub fortran_order: bool,
    /// The array shape.
    pub shape: Vec<usize>,
    /// Byte offset of the data.
    pub data_offset: usize,
}

/// Parses the header of `.npy` bytes.
pub fn parse_header(bytes: &[u8], origin: &Path) -> Result<NpyHeader> {
    let err = |field: &str, expected: &str, found: String| {
        SceneError::format(origin, format!("npy {field}"), expected, found)
    };
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        let head: Vec<u8> = bytes.iter().take(6).copied().collect();
        return Err(err("magic", "\\x93NUMPY", format!("{head:?}")));
    }
    let (header_len, start): (usize, usize) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(err("version", "1, 2 or 3", format!("{v}"))),
    };
    let end = start
        .checked_add(header_len)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| {
            err(
                "header",
                &format!("{header_len} header bytes"),
                format!("{} bytes after the preamble", bytes.len() - start),
            )
        })?;
    let text = std::str::from_utf8(&bytes[start..end])
        .map_err(|_| err("header", "ASCII/UTF-8 text", "invalid bytes".into()))?;
    let dict = parse_dict(text).ok_or_else(|| {
        err(
            "header",
            "a dict {'descr': ..., 'fortran_order': ..., 'shape': (...)}",
            format!("{:?}", text.chars().take(80).collect::<String>()),
        )
    })?;
    let (dtype, big_endian) = NpyDtype::parse(&dict.descr).ok_or_else(|| {
        err(
            "descr",
            "uint8, uint16, int32, int64, float32 or float64",
            format!("{:?}", dict.descr),
        )
    })?;
    Ok(NpyHeader {
        dtype,
        big_endian,
        fortran_order: dict.fortran_order,
        shape: dict.shape,
        data_offset: end,
    })
}

struct HeaderDict {
    descr: String,
    fortran_order: bool,
    shape: Vec<usize>,
}

/// A small parser for the Python dict literal of the header.
fn parse_dict(text: &str) -> Option<HeaderDict> {
    let inner = text.trim().strip_prefix('{')?.strip_suffix('}')?;
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    let mut rest = inner.trim_start();
    while !rest.is_empty() {
        let (key, after) = take_quoted(rest)?;
        rest = after.trim_start().strip_prefix(':')?.trim_start();
        match key {
            "descr" => {
                let (v, after) = take_quoted(rest)?;
                descr = Some(v.to_string());
                rest = after;
            }
            "fortran_order" => {
                if let Some(after) = rest.strip_prefix("True") {
                    fortran = Some(true);
                    rest = after;
                } else {
                    fortran = Some(false);
                    rest = rest.strip_prefix("False")?;
                }
            }
            "shape" => {
                let body = rest.strip_prefix('(')?;
                let close = body.find(')')?;
                let dims: Option<Vec<usize>> = body[..close]
                    .split(',')
                    .map(str::trim)
                    .filter(|s| !s.is_empty())
                    .map(|s| s.trim_end_matches('L').parse().ok())
                    .collect();
                shape = Some(dims?);
                rest = &body[close + 1..];
            }
            _ => return None,
        }
        rest = rest.trim_start();
        rest = rest.strip_prefix(',').unwrap_or(rest).trim_start();
    }
    Some(HeaderDict {
        descr: descr?,
        fortran_order: fortran?,
        shape: shape?,
    })
}

fn take_quoted(s: &str) -> Option<(&str, &str)> {
    let quote = s.chars().next().filter(|c| *c == '\'' || *c == '"')?;
    let body = &s[1..];
    let end = body.find(quote)?;
    Some((&body[..end], &body[end + 1..]))
}

/// Decodes a `.npy` label grid of shape `dims` (or flat) into class values.
pub fn decode_grid(
    bytes: &[u8],
    dims: GridDims,
    encoding: LabelEncoding,
    origin: &Path,
) -> Result<LabelGrid> {
    let header = parse_header(bytes, origin)?;
    if header.fortran_order {
        return Err(SceneError::format(
            origin,
            "npy fortran_order",
            "False (C order)",
            "True",
        ));
    }
    let full = [dims.nx, dims.ny, dims.nz];
    if header.shape != full && header.shape != [dims.len()] {
        return Err(SceneError::format(
            origin,
            "npy shape",
            format!("{dims} or ({},)", dims.len()),
            format!("{:?}", header.shape),
        ));
    }
    let size = header.dtype.size();
    let payload = &bytes[header.data_offset..];
    if payload.len() != dims.len() * size {
        return Err(SceneError::format(
            origin,
            "npy data",
            format!("{} bytes", dims.len() * size),
            format!("{} bytes", payload.len()),
        ));
    }
    let mut classes = Vec::with_capacity(dims.len());
    for (n, chunk) in payload.chunks_exact(size).enumerate() {
        let value = element(chunk, header.dtype, header.big_endian).ok_or_else(|| {
            SceneError::format(
                origin,
                format!("element {n}"),
                "an integer value (no NaN, no fraction)",
                format!("{}", float_value(chunk, header.dtype, header.big_endian)),
            )
        })?;
        let class = encoding.to_class(value).ok_or_else(|| {
            SceneError::format(
                origin,
                format!("element {n}"),
                encoding.describe(),
                format!("{value}"),
            )
        })?;
        classes.push(class);
    }
    Ok(LabelGrid::from_vec(dims, classes).expect("one class per voxel"))
}

/// One element as an integer; `None` for NaN, infinite or fractional floats.
fn element(chunk: &[u8], dtype: NpyDtype, big_endian: bool) -> Option<i64> {
    let mut b = [0u8; 8];
    let n = chunk.len();
    b[..n].copy_from_slice(chunk);
    if big_endian {
        b[..n].reverse();
    }
    match dtype {
        NpyDtype::U8 => Some(i64::from(b[0])),
        NpyDtype::U16 => Some(i64::from(u16::from_le_bytes([b[0], b[1]]))),
        NpyDtype::I32 => Some(i64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]]))),
        NpyDtype::I64 => Some(i64::from_le_bytes(b)),
        NpyDtype::F32 | NpyDtype::F64 => {
            let v = float_value(chunk, dtype, big_endian);
            (v.is_finite() && v.fract() == 0.0 && v.abs() < 1e15).then_some(v as i64)
        }
    }
}

fn float_value(chunk: &[u8], dtype: NpyDtype, big_endian: bool) -> f64 {
    let mut b = [0u8; 8];
    let n = chunk.len().min(8);
    b[..n].copy_from_slice(&chunk[..n]);
    if big_endian {
        b[..n].reverse();
    }
    match dtype {
        NpyDtype::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        NpyDtype::F64 => f64::from_le_bytes(b),
        _ => f64::NAN,
    }
}

/// Encodes a grid as a version-1.0 `.npy` of shape `(nx, ny, nz)`, C order, little-endian.
/// With [`LabelEncoding::OriginalIds`] the values are written as original ids (ignore as
/// [`labels::IGNORE_ORIGINAL_ID`]); a value that is no class is an error naming `origin`.
pub fn encode_grid(
    grid: &LabelGrid,
    dtype: NpyDtype,
    encoding: LabelEncoding,
    origin: &Path,
) -> Result<Vec<u8>> {
    let dims = grid.dims();
    let mut out = npy_header(dtype.descr(), &[dims.nx, dims.ny, dims.nz]);
    out.reserve(dims.len() * dtype.size());
    for (voxel, &class) in grid.as_slice().iter().enumerate() {
        let value: u16 = match encoding {
            LabelEncoding::ClassIndices if labels::is_class_value(class) => u16::from(class),
            LabelEncoding::OriginalIds => match labels::class_to_original(class) {
                Some(id) => id,
                None => return Err(bad_class(origin, voxel, class)),
            },
            LabelEncoding::ClassIndices => return Err(bad_class(origin, voxel, class)),
        };
        match dtype {
            NpyDtype::U8 => match u8::try_from(value) {
                Ok(v) => out.push(v),
                Err(_) => {
                    return Err(SceneError::format(
                        origin,
                        format!("voxel {voxel}"),
                        "a value that fits uint8",
                        format!("{value}"),
                    ));
                }
            },
            NpyDtype::U16 => out.extend_from_slice(&value.to_le_bytes()),
            NpyDtype::I32 => out.extend_from_slice(&i32::from(value).to_le_bytes()),
            NpyDtype::I64 => out.extend_from_slice(&i64::from(value).to_le_bytes()),
            NpyDtype::F32 => out.extend_from_slice(&f32::from(value).to_le_bytes()),
            NpyDtype::F64 => out.extend_from_slice(&f64::from(value).to_le_bytes()),
        }
    }
    Ok(out)
}

/// The version-1.0 `.npy` header numpy writes for a C-order array of `descr` and `shape`:
/// magic, version, length, the dict padded with spaces and a newline to a multiple of 64 bytes.
fn npy_header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let shape = match dims.as_slice() {
        [one] => format!("({one},)"),
        _ => format!("({})", dims.join(", ")),
    };
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    let unpadded = MAGIC.len() + 2 + 2 + dict.len() + 1;
    let header_len = dict.len() + 1 + (64 - unpadded % 64) % 64;
    let mut out = Vec::with_capacity(10 + header_len);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    let header_len_u16 = u16::try_from(header_len).expect("a header of a few dims fits 64 KiB");
    out.extend_from_slice(&header_len_u16.to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.resize(10 + header_len - 1, b' ');
    out.push(b'\n');
    out
}

/// Encodes `values` as a version-1.0 little-endian `float32` `.npy` of `shape` (C order), the
/// bytes `np.save` writes for it; `shape`'s product must be `values.len()`.
pub fn encode_f32_array(shape: &[usize], values: &[f32], origin: &Path) -> Result<Vec<u8>> {
    let len: usize = shape.iter().product();
    if len != values.len() {
        return Err(SceneError::format(
            origin,
            "shape",
            format!("{len} values for shape {shape:?}"),
            format!("{} values", values.len()),
        ));
    }
    let mut out = npy_header(NpyDtype::F32.descr(), shape);
    out.reserve(values.len() * 4);
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    Ok(out)
}

/// Writes `values` of `shape` as a `float32` `.npy` file (see [`encode_f32_array`]).
pub fn write_f32_array(path: &Path, shape: &[usize], values: &[f32]) -> Result<()> {
    write_file(path, &encode_f32_array(shape, values, path)?)
}

fn bad_class(origin: &Path, voxel: usize, class: u8) -> SceneError {
    SceneError::format(
        origin,
        format!("voxel {voxel}"),
        "a class index 0..=19 or 255",
        format!("{class}"),
    )
}

/// Reads a full-resolution `.npy` label grid.
pub fn read_grid(path: &Path, encoding: LabelEncoding) -> Result<LabelGrid> {
    decode_grid(&read_file(path)?, GridDims::FULL, encoding, path)
}

/// Writes a `.npy` label grid (see [`encode_grid`]), creating parent directories.
pub fn write_grid(
    path: &Path,
    grid: &LabelGrid,
    dtype: NpyDtype,
    encoding: LabelEncoding,
) -> Result<()> {
    write_file(path, &encode_grid(grid, dtype, encoding, path)?)
}
