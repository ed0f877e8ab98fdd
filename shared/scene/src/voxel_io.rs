//! SemanticKITTI voxel files in `sequences/SS/voxels/`.
//!
//! - `.bin`, `.invalid`, `.occluded`: one bit per voxel, bit-packed MSB first (byte `b` holds
//!   voxels `8b..8b+8`, voxel `8b` in bit 7: numpy's `unpackbits` default order); 262,144 bytes
//!   for the full grid. A grid whose voxel count is not a multiple of 8 has its last byte padded
//!   with zero bits (numpy's `packbits`).
//! - `.label`: one little-endian uint16 ORIGINAL label id per voxel (0 = empty), 4,194,304 bytes.
//!   Reading maps the ids through the SSC rule ([`crate::labels::SSC_LUT`]); ids the yaml does not
//!   define are rejected. Writing maps class indices back with `learning_map_inv`.

use std::path::Path;

use crate::error::{Result, SceneError, read_file, write_file};
use crate::grid::{GridDims, LabelGrid, VoxelMask};
use crate::labels::{self, IGNORE, NUM_CLASSES};

/// Packs flags MSB first, eight voxels per byte, zero-padding the last byte.
pub fn pack_bits(bits: &[bool]) -> Vec<u8> {
    let mut out = Vec::with_capacity(bits.len().div_ceil(8));
    pack_bits_into(bits, &mut out);
    out
}

/// [`pack_bits`] into a caller-provided buffer (cleared first).
pub fn pack_bits_into(bits: &[bool], out: &mut Vec<u8>) {
    out.clear();
    out.extend(bits.chunks(8).map(|chunk| {
        chunk
            .iter()
            .enumerate()
            .fold(0u8, |byte, (n, &b)| byte | (u8::from(b) << (7 - n)))
    }));
}

/// Unpacks `count` flags stored MSB first; the byte count must be exactly `ceil(count / 8)`.
pub fn unpack_bits(bytes: &[u8], count: usize, origin: &Path) -> Result<Vec<bool>> {
    let expected = count.div_ceil(8);
    if bytes.len() != expected {
        return Err(SceneError::format(
            origin,
            "file size",
            format!("{expected} bytes (bit-packed {count} voxels)"),
            format!("{} bytes", bytes.len()),
        ));
    }
    let mut out = Vec::with_capacity(count);
    for &byte in bytes {
        for n in 0..8 {
            if out.len() == count {
                break;
            }
            out.push((byte >> (7 - n)) & 1 == 1);
        }
    }
    Ok(out)
}

/// Decodes a bit-packed mask (`.bin`, `.invalid`, `.occluded`) of the given shape.
pub fn decode_mask(bytes: &[u8], dims: GridDims, origin: &Path) -> Result<VoxelMask> {
    let bits = unpack_bits(bytes, dims.len(), origin)?;
    Ok(VoxelMask::from_vec(dims, bits).expect("unpack_bits returns dims.len() flags"))
}

/// Encodes a mask bit-packed MSB first.
pub fn encode_mask(mask: &VoxelMask) -> Vec<u8> {
    pack_bits(mask.as_slice())
}

/// Reads a full-resolution bit-packed mask file (`.bin`, `.invalid`, `.occluded`).
pub fn read_mask(path: &Path) -> Result<VoxelMask> {
    decode_mask(&read_file(path)?, GridDims::FULL, path)
}

/// Writes a bit-packed mask file, creating parent directories.
pub fn write_mask(path: &Path, mask: &VoxelMask) -> Result<()> {
    write_file(path, &encode_mask(mask))
}

/// Decodes little-endian uint16 values; the byte count must be exactly `2 * count`.
pub fn decode_u16_values(bytes: &[u8], count: usize, origin: &Path) -> Result<Vec<u16>> {
    if bytes.len() != 2 * count {
        return Err(SceneError::format(
            origin,
            "file size",
            format!("{} bytes ({count} little-endian uint16)", 2 * count),
            format!("{} bytes", bytes.len()),
        ));
    }
    Ok(bytes
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect())
}

/// Decodes a `.label` of original ids into SSC class indices (0..20, [`IGNORE`]).
pub fn decode_label(bytes: &[u8], dims: GridDims, origin: &Path) -> Result<LabelGrid> {
    let ids = decode_u16_values(bytes, dims.len(), origin)?;
    let mut classes = Vec::with_capacity(ids.len());
    for (voxel, &id) in ids.iter().enumerate() {
        match labels::original_to_class(id) {
            Some(class) => classes.push(class),
            None => {
                return Err(SceneError::format(
                    origin,
                    format!("voxel {voxel}"),
                    "an original label id of semantic-kitti.yaml (0, 1, 10, 11, ... 259)",
                    format!("id {id}"),
                ));
            }
        }
    }
    Ok(LabelGrid::from_vec(dims, classes).expect("one class per voxel"))
}

/// Decodes a `.label` that holds class indices (0..20, or 255 for ignore) instead of original
/// ids, as CGFormer writes without `--test_mapping`.
pub fn decode_label_class_indices(
    bytes: &[u8],
    dims: GridDims,
    origin: &Path,
) -> Result<LabelGrid> {
    let values = decode_u16_values(bytes, dims.len(), origin)?;
    let mut classes = Vec::with_capacity(values.len());
    for (voxel, &v) in values.iter().enumerate() {
        if (v as usize) < NUM_CLASSES || v == u16::from(IGNORE) {
            classes.push(v as u8);
        } else {
            return Err(SceneError::format(
                origin,
                format!("voxel {voxel}"),
                "a class index 0..=19 or 255",
                format!("{v}"),
            ));
        }
    }
    Ok(LabelGrid::from_vec(dims, classes).expect("one class per voxel"))
}

/// Encodes class indices as a `.label` of original ids into `out` (cleared first).
/// [`IGNORE`] is written as [`labels::IGNORE_ORIGINAL_ID`]; other values out of range are an
/// error naming `origin` and the voxel.
pub fn encode_label_into(grid: &LabelGrid, origin: &Path, out: &mut Vec<u8>) -> Result<()> {
    out.clear();
    out.reserve(2 * grid.as_slice().len());
    for (voxel, &class) in grid.as_slice().iter().enumerate() {
        let id = labels::class_to_original(class).ok_or_else(|| {
            SceneError::format(
                origin,
                format!("voxel {voxel}"),
                "a class index 0..=19 or 255",
                format!("{class}"),
            )
        })?;
        out.extend_from_slice(&id.to_le_bytes());
    }
    Ok(())
}

/// Encodes class indices as a `.label` of original ids (see [`encode_label_into`]).
pub fn encode_label(grid: &LabelGrid, origin: &Path) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    encode_label_into(grid, origin, &mut out)?;
    Ok(out)
}

/// Reads a full-resolution `.label` of original ids as class indices.
pub fn read_label(path: &Path) -> Result<LabelGrid> {
    decode_label(&read_file(path)?, GridDims::FULL, path)
}

/// Reads a full-resolution `.label` holding class indices (see [`decode_label_class_indices`]).
pub fn read_label_class_indices(path: &Path) -> Result<LabelGrid> {
    decode_label_class_indices(&read_file(path)?, GridDims::FULL, path)
}

/// Writes class indices as a `.label` of original ids, creating parent directories.
pub fn write_label(path: &Path, grid: &LabelGrid) -> Result<()> {
    write_file(path, &encode_label(grid, path)?)
}
