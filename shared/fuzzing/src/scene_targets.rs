//! The scene formats: calibration, voxel files, `.npy` grids, PNG frames, camera TOML.

use std::path::Path;

use flowssc_ingest::PngFrame;
use flowssc_scene::camera::Camera;
use flowssc_scene::npy::{LabelEncoding, decode_grid};
use flowssc_scene::submission::check_prediction_bytes;
use flowssc_scene::voxel_io::{
    decode_label, decode_label_class_indices, decode_mask, encode_label, encode_mask,
};
use flowssc_scene::{Calib, GridDims, image_io};

use crate::scratch;

const ORIGIN: &str = "fuzz-input";

/// The grid sizes a voxel input is read as: its first byte picks one, so small grids let the
/// fuzzer reach the value checks with short inputs; the real 256x256x32 grid is among them.
const DIMS: [GridDims; 5] = [
    dims(256, 256, 32),
    dims(4, 4, 2),
    dims(3, 5, 7),
    dims(1, 1, 1),
    dims(16, 8, 4),
];

const fn dims(nx: usize, ny: usize, nz: usize) -> GridDims {
    GridDims { nx, ny, nz }
}

/// Splits off the first byte as a selector into `n` choices.
fn select(data: &[u8], n: usize) -> (usize, &[u8]) {
    match data.split_first() {
        Some((&b, rest)) => (b as usize % n, rest),
        None => (0, data),
    }
}

/// `calib.txt`: parse and plausibility check; a parsed calibration must survive its own text.
pub fn calib(data: &[u8]) -> bool {
    let origin = Path::new(ORIGIN);
    let Ok(calib) = Calib::parse_bytes(data, origin) else {
        return false;
    };
    let _ = calib.check_plausible(origin);
    let again = Calib::parse(&calib.to_text(), origin).expect("a calibration's own text parses");
    assert_eq!(bits(&calib), bits(&again), "calib.txt round trip");
    true
}

fn bits(calib: &Calib) -> Vec<u64> {
    calib
        .p2
        .iter()
        .chain(&calib.tr)
        .flatten()
        .map(|v| v.to_bits())
        .collect()
}

/// `.label` (original ids and class indices), `.invalid` / `.bin` masks, the submission check.
pub fn voxels(data: &[u8]) -> bool {
    let origin = Path::new(ORIGIN);
    let (pick, bytes) = select(data, DIMS.len());
    let dims = DIMS[pick];
    let mut accepted = false;
    if let Ok(grid) = decode_label(bytes, dims, origin) {
        let encoded = encode_label(&grid, origin).expect("a decoded grid encodes");
        let again = decode_label(&encoded, dims, origin).expect("an encoded grid decodes");
        assert_eq!(grid.as_slice(), again.as_slice(), ".label round trip");
        accepted = true;
    }
    accepted |= decode_label_class_indices(bytes, dims, origin).is_ok();
    if let Ok(mask) = decode_mask(bytes, dims, origin) {
        let again =
            decode_mask(&encode_mask(&mask), dims, origin).expect("an encoded mask decodes");
        assert!(mask == again, "mask round trip");
        accepted = true;
    }
    accepted |= check_prediction_bytes(bytes, origin).is_ok();
    accepted
}

/// `.npy` label grids in both encodings, shaped or flat.
pub fn npy(data: &[u8]) -> bool {
    let origin = Path::new(ORIGIN);
    let (pick, bytes) = select(data, DIMS.len() * 2);
    let encoding = if pick % 2 == 0 {
        LabelEncoding::ClassIndices
    } else {
        LabelEncoding::OriginalIds
    };
    let Ok(grid) = decode_grid(bytes, DIMS[pick / 2], encoding, origin) else {
        return false;
    };
    assert_eq!(grid.dims(), DIMS[pick / 2], "npy grid of the asked size");
    true
}

/// A PNG frame through `image_io::decode_png` and through ingest's in-place decoder (from a
/// file, as ingest reads it); where both accept it they must agree pixel for pixel.
pub fn png(data: &[u8]) -> bool {
    let origin = Path::new(ORIGIN);
    let reference = image_io::decode_png(data, origin);
    let path = scratch::file_with("frame.png", data);
    let Ok(frame) = PngFrame::open(&path) else {
        return false;
    };
    let (width, height) = (frame.width(), frame.height());
    let mut rgb = vec![0u8; frame.rgb_len()];
    let mut staging = Vec::new();
    if frame.decode_into(&mut rgb, &mut staging).is_err() {
        return false;
    }
    if let Ok(image) = reference {
        assert_eq!((image.width, image.height), (width, height), "PNG size");
        assert!(image.pixels == rgb, "the two PNG decoders disagree");
    }
    true
}

/// A camera TOML; an accepted camera must read back from its own TOML.
pub fn camera_toml(data: &[u8]) -> bool {
    let origin = Path::new(ORIGIN);
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let Ok(camera) = Camera::from_toml(text, origin) else {
        return false;
    };
    let again = Camera::from_toml(&camera.to_toml(), origin).expect("a camera's own TOML parses");
    assert_eq!(camera.config(), again.config(), "camera TOML round trip");
    true
}
