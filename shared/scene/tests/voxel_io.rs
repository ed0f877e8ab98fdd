//! Voxel files: bit packing against hand-computed bytes, `.label` round trips, grid geometry.

use std::path::Path;

use flowssc_scene::grid::*;
use flowssc_scene::labels::IGNORE;
use flowssc_scene::voxel_io::*;
use proptest::prelude::*;

fn p() -> &'static Path {
    Path::new("mem.bin")
}

#[test]
fn pack_is_msb_first_by_hand() {
    // Voxel 0 in bit 7 of byte 0; voxel 9 in bit 6 of byte 1.
    let mut bits = vec![false; 16];
    bits[0] = true;
    bits[7] = true;
    bits[9] = true;
    assert_eq!(pack_bits(&bits), vec![0b1000_0001, 0b0100_0000]);
    assert_eq!(
        unpack_bits(&[0b1000_0001, 0b0100_0000], 16, p()).unwrap(),
        bits
    );
    // numpy.packbits pads the last byte with zeros: [1, 1, 1] -> 0b1110_0000.
    assert_eq!(pack_bits(&[true, true, true]), vec![0b1110_0000]);
    assert_eq!(unpack_bits(&[0xFF], 3, p()).unwrap(), vec![true; 3]);
    assert!(pack_bits(&[]).is_empty());
}

#[test]
fn full_mask_sizes_and_errors() {
    let mut mask = VoxelMask::filled(GridDims::FULL, false);
    mask.as_mut_slice()[linear_index(1, 2, 3)] = true;
    let bytes = encode_mask(&mask);
    assert_eq!(bytes.len(), 262_144);
    let idx = 8192 + 64 + 3;
    assert_eq!(bytes[idx / 8], 1 << (7 - idx % 8));
    assert_eq!(decode_mask(&bytes, GridDims::FULL, p()).unwrap(), mask);
    let err = decode_mask(&bytes[1..], GridDims::FULL, Path::new("x.invalid")).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("x.invalid") && msg.contains("262144") && msg.contains("262143"),
        "{msg}"
    );
}

#[test]
fn label_round_trip_and_byte_layout() {
    let mut grid = LabelGrid::empty_full();
    grid.set(0, 0, 1, 1); // car -> id 10
    grid.set(255, 255, 31, 19); // traffic-sign -> 81
    grid.set(0, 0, 2, IGNORE); // ignore -> 1 (outlier)
    let bytes = encode_label(&grid, p()).unwrap();
    assert_eq!(bytes.len(), 4_194_304);
    assert_eq!(&bytes[2..4], &[10, 0]);
    assert_eq!(&bytes[4..6], &[1, 0]);
    assert_eq!(&bytes[bytes.len() - 2..], &[81, 0]);
    assert_eq!(decode_label(&bytes, GridDims::FULL, p()).unwrap(), grid);

    // Original ids through the SSC map: 252 (moving-car) -> car, 52 -> ignore, 256 needs 2 bytes.
    let small = GridDims {
        nx: 1,
        ny: 1,
        nz: 4,
    };
    let raw: Vec<u8> = [252u16, 52, 256, 0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let g = decode_label(&raw, small, p()).unwrap();
    assert_eq!(g.as_slice(), &[1, IGNORE, 5, 0]);

    // Unknown id, odd size, wrong class on encode.
    let bad: Vec<u8> = [0u16, 2, 0, 0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let msg = decode_label(&bad, small, Path::new("f.label"))
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("f.label") && msg.contains("voxel 1") && msg.contains("id 2"),
        "{msg}"
    );
    assert!(decode_label(&raw[..7], small, p()).is_err());
    let mut wrong = LabelGrid::filled(small, 0);
    wrong.as_mut_slice()[3] = 20;
    let msg = encode_label(&wrong, p()).unwrap_err().to_string();
    assert!(msg.contains("voxel 3") && msg.contains("20"), "{msg}");
}

#[test]
fn class_index_labels() {
    let small = GridDims {
        nx: 1,
        ny: 1,
        nz: 3,
    };
    let raw: Vec<u8> = [19u16, 255, 0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let g = decode_label_class_indices(&raw, small, p()).unwrap();
    assert_eq!(g.as_slice(), &[19, 255, 0]);
    let raw: Vec<u8> = [20u16, 0, 0].iter().flat_map(|v| v.to_le_bytes()).collect();
    assert!(decode_label_class_indices(&raw, small, p()).is_err());
}

#[test]
fn geometry() {
    assert_eq!(VOXELS, 2_097_152);
    assert_eq!(linear_index(1, 0, 0), 8192);
    assert_eq!(linear_index(0, 1, 0), 32);
    assert_eq!(
        GridDims::FULL.coords(linear_index(7, 200, 31)),
        (7, 200, 31)
    );
    let c = voxel_centre(0, 0, 0);
    assert!(
        (c[0] - 0.1).abs() < 1e-12 && (c[1] + 25.5).abs() < 1e-12 && (c[2] + 1.9).abs() < 1e-12
    );
    let c = voxel_centre(255, 255, 31);
    assert!((c[0] - 51.1).abs() < 1e-9 && (c[1] - 25.5).abs() < 1e-9 && (c[2] - 4.3).abs() < 1e-9);
    let half = GridDims::FULL.downsampled(2).unwrap();
    assert_eq!(
        half,
        GridDims {
            nx: 128,
            ny: 128,
            nz: 16
        }
    );
    assert!((half.voxel_size() - 0.4).abs() < 1e-12);
    let c = half.voxel_centre(0, 0, 0);
    assert!((c[0] - 0.2).abs() < 1e-12);
    assert!(GridDims::FULL.downsampled(3).is_none());
}

proptest! {
    #[test]
    fn pack_round_trips(bits in proptest::collection::vec(any::<bool>(), 0..200)) {
        let packed = pack_bits(&bits);
        prop_assert_eq!(packed.len(), bits.len().div_ceil(8));
        prop_assert_eq!(unpack_bits(&packed, bits.len(), p()).unwrap(), bits);
    }

    #[test]
    fn decoders_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..64), n in 0usize..40) {
        let dims = GridDims { nx: 1, ny: 1, nz: n };
        let _ = decode_mask(&bytes, dims, p());
        let _ = decode_label(&bytes, dims, p());
        let _ = decode_label_class_indices(&bytes, dims, p());
    }

    #[test]
    fn label_round_trips(values in proptest::collection::vec(prop_oneof![0u8..20, Just(255u8)], 1..100)) {
        let dims = GridDims { nx: 1, ny: 1, nz: values.len() };
        let grid = LabelGrid::from_vec(dims, values).unwrap();
        let bytes = encode_label(&grid, p()).unwrap();
        prop_assert_eq!(decode_label(&bytes, dims, p()).unwrap(), grid);
    }
}
