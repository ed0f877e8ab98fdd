//! The metrics against numbers printed by the OFFICIAL `evaluate_completion.py` of
//! semantic-kitti-api, on three full-size frames generated from splitmix64 hashes.
//! `data/official_eval/make_golden.py` writes the same frames and runs the script.

use flowssc_scene::grid::{GridDims, LabelGrid, VoxelMask};
use flowssc_scene::labels::{self, CLASS_NAMES, LEARNING_MAP_INV};
use flowssc_scene::metrics::Confusion;
use flowssc_scene::voxel_io;

const KEYS: [u16; 34] = [
    0, 1, 10, 11, 13, 15, 16, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 52, 60, 70, 71, 72, 80,
    81, 99, 252, 253, 254, 255, 256, 257, 258, 259,
];

fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The frame as files would hold it: gt and pred original ids, the packed `.invalid` bytes.
fn frame_files(frame: u64) -> (Vec<u8>, Vec<u8>, Vec<u8>) {
    let n_vox = GridDims::FULL.len();
    let (mut gt, mut pred, mut invalid) = (Vec::new(), Vec::new(), vec![false; n_vox]);
    for n in 0..n_vox as u64 {
        let draw = |k: u64| splitmix64(frame * (1 << 40) + n * 8 + k);
        let g = if draw(0) % 100 < 70 {
            0
        } else {
            KEYS[(draw(1) % 34) as usize]
        };
        let other = if draw(3) % 10 < 6 {
            0
        } else {
            LEARNING_MAP_INV[((draw(3) >> 8) % 20) as usize]
        };
        let p = if draw(2) % 2 == 0 {
            LEARNING_MAP_INV[labels::learning_map(g).unwrap() as usize]
        } else {
            other
        };
        gt.extend_from_slice(&g.to_le_bytes());
        pred.extend_from_slice(&p.to_le_bytes());
        invalid[n as usize] = draw(4) % 5 == 0;
    }
    (gt, pred, voxel_io::pack_bits(&invalid))
}

/// `scores.txt` of the official script on these frames (numpy 2.2, semantic-kitti-api master).
const OFFICIAL_CLASS_IOU: [(&str, f64); 19] = [
    ("car", 0.3296014233331164),
    ("bicycle", 0.24536345965914583),
    ("motorcycle", 0.2440409975051571),
    ("truck", 0.32896085859503954),
    ("other-vehicle", 0.4361764234161989),
    ("person", 0.3295335506023395),
    ("bicyclist", 0.3310276173536236),
    ("motorcyclist", 0.3303734445919093),
    ("road", 0.32896820208887145),
    ("parking", 0.24608923311879569),
    ("sidewalk", 0.24073107049608355),
    ("other-ground", 0.24715302300121286),
    ("building", 0.2449748608464412),
    ("fence", 0.2429086500111675),
    ("vegetation", 0.24644673077548543),
    ("trunk", 0.24214265901380502),
    ("terrain", 0.24213246410688055),
    ("pole", 0.24332123744198816),
    ("traffic-sign", 0.24085115460508774),
];
const OFFICIAL_COMPLETION_IOU: f64 = 0.4572689768115985;
const OFFICIAL_MIOU: f64 = 0.2810945821348605;
/// Printed rounded to 0.01 %.
const OFFICIAL_PRECISION_PCT: f64 = 57.52;
const OFFICIAL_RECALL_PCT: f64 = 69.04;

#[test]
fn matches_the_official_script() {
    let origin = std::path::Path::new("golden");
    let mut confusion = Confusion::new();
    for frame in 0..3 {
        let (gt, pred, invalid) = frame_files(frame);
        let gt: LabelGrid = voxel_io::decode_label(&gt, GridDims::FULL, origin).unwrap();
        let pred = voxel_io::decode_label(&pred, GridDims::FULL, origin).unwrap();
        let invalid: VoxelMask = voxel_io::decode_mask(&invalid, GridDims::FULL, origin).unwrap();
        confusion
            .add_frame(&pred, &gt, Some(&invalid), None)
            .unwrap();
    }
    let s = confusion.scores();
    for (c, (name, want)) in OFFICIAL_CLASS_IOU.iter().enumerate() {
        assert_eq!(CLASS_NAMES[c + 1], *name);
        assert_eq!(s.class_iou[c + 1], *want, "{name}");
    }
    assert_eq!(s.iou, OFFICIAL_COMPLETION_IOU);
    assert!(
        (s.miou - OFFICIAL_MIOU).abs() < 1e-15,
        "{} vs {}",
        s.miou,
        OFFICIAL_MIOU
    );
    assert!(((100.0 * s.precision * 100.0).round() / 100.0 - OFFICIAL_PRECISION_PCT).abs() < 1e-9);
    assert!(((100.0 * s.recall * 100.0).round() / 100.0 - OFFICIAL_RECALL_PCT).abs() < 1e-9);
}
