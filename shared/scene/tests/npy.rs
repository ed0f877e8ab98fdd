//! `.npy` label grids: bytes identical to numpy's `np.save`, round trips, and rejections.
//!
//! The expected headers were produced by numpy 2 with
//! `np.save(f, np.array([0, 1, 19, 255, 0, 7], dtype=DT).reshape(1, 2, 3))`: a 118-byte header
//! (62-byte dict, 55 spaces, newline) so that the data starts at byte 128.

use std::path::Path;

use flowssc_scene::grid::{GridDims, LabelGrid};
use flowssc_scene::npy::*;
use proptest::prelude::*;

const DIMS: GridDims = GridDims {
    nx: 1,
    ny: 2,
    nz: 3,
};
const VALUES: [u8; 6] = [0, 1, 19, 255, 0, 7];

fn p() -> &'static Path {
    Path::new("grid.npy")
}

fn numpy_header(descr: &str, shape: &str) -> Vec<u8> {
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    let total = 10 + dict.len() + 1;
    let pad = (64 - total % 64) % 64;
    let header_len = dict.len() + 1 + pad;
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header_len as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.extend(std::iter::repeat_n(b' ', pad));
    out.push(b'\n');
    out
}

#[test]
fn encodes_like_numpy() {
    let grid = LabelGrid::from_vec(DIMS, VALUES.to_vec()).unwrap();
    let header = numpy_header("|u1", "(1, 2, 3)");
    assert_eq!(header.len(), 128);
    assert_eq!(&header[8..10], &[0x76, 0]);
    let mut want = header.clone();
    want.extend_from_slice(&VALUES);
    assert_eq!(
        encode_grid(&grid, NpyDtype::U8, LabelEncoding::ClassIndices, p()).unwrap(),
        want
    );

    let mut want = numpy_header("<f4", "(1, 2, 3)");
    for v in VALUES {
        want.extend_from_slice(&f32::from(v).to_le_bytes());
    }
    assert_eq!(
        encode_grid(&grid, NpyDtype::F32, LabelEncoding::ClassIndices, p()).unwrap(),
        want
    );

    // Original ids: class 1 -> 10, 19 -> 81, 255 -> 1, 7 -> 31.
    let mut want = numpy_header("<u2", "(1, 2, 3)");
    for v in [0u16, 10, 81, 1, 0, 31] {
        want.extend_from_slice(&v.to_le_bytes());
    }
    assert_eq!(
        encode_grid(&grid, NpyDtype::U16, LabelEncoding::OriginalIds, p()).unwrap(),
        want
    );
    assert_eq!(
        decode_grid(&want, DIMS, LabelEncoding::OriginalIds, p()).unwrap(),
        grid
    );
}

#[test]
fn round_trips_every_dtype_and_flat_shape() {
    let grid = LabelGrid::from_vec(DIMS, VALUES.to_vec()).unwrap();
    for dtype in [
        NpyDtype::U8,
        NpyDtype::U16,
        NpyDtype::I32,
        NpyDtype::I64,
        NpyDtype::F32,
        NpyDtype::F64,
    ] {
        let bytes = encode_grid(&grid, dtype, LabelEncoding::ClassIndices, p()).unwrap();
        assert_eq!(
            decode_grid(&bytes, DIMS, LabelEncoding::ClassIndices, p()).unwrap(),
            grid,
            "{dtype:?}"
        );
    }
    let mut flat = numpy_header("<i8", "(6,)");
    for v in VALUES {
        flat.extend_from_slice(&i64::from(v).to_le_bytes());
    }
    assert_eq!(
        decode_grid(&flat, DIMS, LabelEncoding::ClassIndices, p()).unwrap(),
        grid
    );
    // Big-endian uint16 is read too.
    let mut be = numpy_header(">u2", "(1, 2, 3)");
    for v in VALUES {
        be.extend_from_slice(&u16::from(v).to_be_bytes());
    }
    assert_eq!(
        decode_grid(&be, DIMS, LabelEncoding::ClassIndices, p()).unwrap(),
        grid
    );
}

fn f32_file(values: &[f32], shape: &str) -> Vec<u8> {
    let mut out = numpy_header("<f4", shape);
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

fn err(bytes: &[u8]) -> String {
    decode_grid(
        bytes,
        DIMS,
        LabelEncoding::ClassIndices,
        Path::new("bad.npy"),
    )
    .unwrap_err()
    .to_string()
}

#[test]
fn rejections_name_file_and_field() {
    let msg = err(&f32_file(&[0.0, 1.0, f32::NAN, 0.0, 0.0, 0.0], "(1, 2, 3)"));
    assert!(
        msg.contains("bad.npy") && msg.contains("element 2") && msg.contains("NaN"),
        "{msg}"
    );
    let msg = err(&f32_file(&[0.0, 1.5, 0.0, 0.0, 0.0, 0.0], "(1, 2, 3)"));
    assert!(msg.contains("element 1") && msg.contains("1.5"), "{msg}");
    let msg = err(&f32_file(&[0.0, 20.0, 0.0, 0.0, 0.0, 0.0], "(1, 2, 3)"));
    assert!(msg.contains("element 1") && msg.contains("20"), "{msg}");
    let msg = err(&f32_file(&[0.0, -1.0, 0.0, 0.0, 0.0, 0.0], "(1, 2, 3)"));
    assert!(msg.contains("-1"), "{msg}");
    let msg = err(&f32_file(&[0.0; 6], "(3, 2, 1)"));
    assert!(msg.contains("shape") && msg.contains("[3, 2, 1]"), "{msg}");
    let msg = err(&f32_file(&[0.0; 5], "(1, 2, 3)"));
    assert!(
        msg.contains("24 bytes") && msg.contains("20 bytes"),
        "{msg}"
    );
    let mut fortran = f32_file(&[0.0; 6], "(1, 2, 3)");
    let pos = fortran.windows(5).position(|w| w == b"False").unwrap();
    fortran.splice(pos..pos + 5, b"True ".iter().copied());
    let msg = err(&fortran);
    assert!(msg.contains("fortran_order"), "{msg}");
    let mut other = numpy_header("<c8", "(1, 2, 3)");
    other.extend_from_slice(&[0; 48]);
    assert!(err(&other).contains("descr"));
    assert!(err(b"not an npy file").contains("magic"));
    // Unknown original id.
    let mut ids = numpy_header("<u2", "(1, 2, 3)");
    for v in [0u16, 10, 2, 0, 0, 0] {
        ids.extend_from_slice(&v.to_le_bytes());
    }
    let msg = decode_grid(&ids, DIMS, LabelEncoding::OriginalIds, Path::new("ids.npy"))
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("ids.npy") && msg.contains("element 2"),
        "{msg}"
    );
}

#[test]
fn full_grid_file_round_trip() {
    let dir = std::env::temp_dir().join(format!("flowssc-npy-{}", std::process::id()));
    let path = dir.join("000000_1_1.npy");
    let mut grid = LabelGrid::empty_full();
    grid.as_mut_slice()[12345] = 13;
    grid.as_mut_slice()[0] = 255;
    write_grid(&path, &grid, NpyDtype::F32, LabelEncoding::ClassIndices).unwrap();
    assert_eq!(std::fs::metadata(&path).unwrap().len(), 128 + 4 * 2_097_152);
    assert_eq!(read_grid(&path, LabelEncoding::ClassIndices).unwrap(), grid);
    std::fs::remove_dir_all(&dir).unwrap();
}

proptest! {
    #[test]
    fn never_panics_on_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let _ = decode_grid(&bytes, DIMS, LabelEncoding::ClassIndices, p());
        let _ = parse_header(&bytes, p());
    }

    #[test]
    fn never_panics_on_mutated_files(pos in 0usize..160, byte in any::<u8>(), cut in 0usize..200) {
        let grid = LabelGrid::from_vec(DIMS, VALUES.to_vec()).unwrap();
        let mut bytes = encode_grid(&grid, NpyDtype::F32, LabelEncoding::ClassIndices, p()).unwrap();
        if pos < bytes.len() {
            bytes[pos] = byte;
        }
        bytes.truncate(cut);
        let _ = decode_grid(&bytes, DIMS, LabelEncoding::OriginalIds, p());
    }
}

#[test]
fn float32_arrays_encode_like_numpy() {
    // `np.save(f, np.arange(120, dtype='<f4').reshape(2, 3, 4, 5) / 8)`: header
    // `(2, 3, 4, 5)`, data from byte 128; and a flat `(7,)` array.
    let values: Vec<f32> = (0..120).map(|i| i as f32 / 8.0).collect();
    let bytes = encode_f32_array(&[2, 3, 4, 5], &values, p()).unwrap();
    assert_eq!(bytes, f32_file(&values, "(2, 3, 4, 5)"));
    assert_eq!(bytes.len(), 128 + 120 * 4);
    let header = parse_header(&bytes, p()).unwrap();
    assert_eq!(header.shape, [2, 3, 4, 5]);
    assert_eq!((header.dtype, header.data_offset), (NpyDtype::F32, 128));
    let flat = encode_f32_array(&[7], &values[..7], p()).unwrap();
    assert_eq!(flat, f32_file(&values[..7], "(7,)"));
    let wrong = encode_f32_array(&[2, 3], &values, p())
        .unwrap_err()
        .to_string();
    assert!(
        wrong.contains("grid.npy") && wrong.contains("6 values") && wrong.contains("120"),
        "{wrong}"
    );
}
