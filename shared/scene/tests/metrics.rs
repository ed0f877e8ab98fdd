//! Metrics against hand-computed confusion matrices and an independent straightforward
//! implementation of the official formulas (`evaluate_completion.py`, `np_ioueval.py`).

use flowssc_scene::grid::{GridDims, LabelGrid, VoxelMask};
use flowssc_scene::metrics::*;
use proptest::prelude::*;

const D: GridDims = GridDims {
    nx: 1,
    ny: 2,
    nz: 4,
};

fn grid(v: &[u8]) -> LabelGrid {
    LabelGrid::from_vec(
        GridDims {
            nx: 1,
            ny: 1,
            nz: v.len(),
        },
        v.to_vec(),
    )
    .unwrap()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

#[test]
fn hand_computed_frame() {
    // gt:    0  1  1  9  9  255 0  13
    // pred:  0  1  9  9  0  1   1  13
    // invalid set on voxel 7 (the 13 is not scored); voxel 5 is ignore.
    let gt = LabelGrid::from_vec(D, vec![0, 1, 1, 9, 9, 255, 0, 13]).unwrap();
    let pred = LabelGrid::from_vec(D, vec![0, 1, 9, 9, 0, 1, 1, 13]).unwrap();
    let mut invalid = VoxelMask::filled(D, false);
    invalid.as_mut_slice()[7] = true;
    let mut c = Confusion::new();
    c.add_frame(&pred, &gt, Some(&invalid), None).unwrap();
    let m = c.counts();
    // Scored pairs (pred, gt): (0,0) (1,1) (9,1) (9,9) (0,9) (1,0).
    assert_eq!(m[0][0], 1);
    assert_eq!(m[1][1], 1);
    assert_eq!(m[9][1], 1);
    assert_eq!(m[9][9], 1);
    assert_eq!(m[0][9], 1);
    assert_eq!(m[1][0], 1);
    assert_eq!(m.iter().flatten().sum::<u64>(), 6);
    let s = c.scores();
    // Car: tp 1, fp 1 (pred 1 gt 0), fn 1 (pred 9 gt 1) -> 1/3. Road: tp 1, fp 0... pred 9 on
    // gt 1 is a road fp, gt 9 pred 0 is a road fn -> 1/3. Building 13 only on an invalid voxel -> 0.
    assert!(close(s.class_iou[1], 1.0 / 3.0));
    assert!(close(s.class_iou[9], 1.0 / 3.0));
    assert_eq!(s.class_iou[13], 0.0);
    assert!(close(s.miou, (2.0 / 3.0) / 19.0));
    // Completion: TP = pred occ & gt occ = (1,1) (9,1) (9,9) = 3; FP = (1,0) = 1; FN = (0,9) = 1.
    assert!(close(s.iou, 3.0 / 5.0));
    assert!((s.precision - 3.0 / 4.0).abs() < 1e-6);
    assert!((s.recall - 3.0 / 4.0).abs() < 1e-6);
    assert_eq!(s.frames, 1);
}

#[test]
fn frames_are_summed_not_averaged() {
    let mut c = Confusion::new();
    // Frame 1: 1 correct car. Frame 2: 3 cars predicted empty.
    c.add_frame(&grid(&[1]), &grid(&[1]), None, None).unwrap();
    c.add_frame(&grid(&[0, 0, 0]), &grid(&[1, 1, 1]), None, None)
        .unwrap();
    let s = c.scores();
    assert!(close(s.class_iou[1], 0.25)); // per-frame average would give 0.5
    assert_eq!(s.frames, 2);
}

#[test]
fn errors_and_edge_cases() {
    let mut c = Confusion::new();
    let e = c
        .add_frame(&grid(&[255]), &grid(&[1]), None, None)
        .unwrap_err();
    assert_eq!(
        e,
        MetricsError::Prediction {
            voxel: 0,
            found: 255
        }
    );
    assert!(e.to_string().contains("voxel 0"));
    // A 255 in the prediction where the ground truth is ignored is fine (not scored).
    c.add_frame(&grid(&[255, 3]), &grid(&[255, 3]), None, None)
        .unwrap();
    assert!(c.add_frame(&grid(&[0]), &grid(&[20]), None, None).is_err());
    assert!(matches!(
        c.add_frame(&grid(&[0, 0]), &grid(&[0]), None, None),
        Err(MetricsError::Shape { .. })
    ));
    assert_eq!(c.frames(), 1);
    // All-empty: no division by zero, everything 0.
    let mut e = Confusion::new();
    e.add_frame(&grid(&[0, 0]), &grid(&[0, 0]), None, None)
        .unwrap();
    let s = e.scores();
    assert_eq!((s.iou, s.precision, s.recall, s.miou), (0.0, 0.0, 0.0, 0.0));
    assert!(close(s.class_iou[0], 1.0));
}

#[test]
fn range_masks() {
    let full = GridDims::FULL;
    assert_eq!(
        range_mask(full, RangeLimit::Full.metres()).count(),
        full.len()
    );
    assert_eq!(
        range_mask(full, RangeLimit::Mid.metres()).count(),
        128 * 256 * 32
    );
    let near = range_mask(full, RangeLimit::Near.metres());
    assert_eq!(near.count(), 64 * 128 * 32);
    let idx = |i, j, k| full.index(i, j, k);
    assert!(near.as_slice()[idx(63, 64, 0)] && near.as_slice()[idx(0, 191, 31)]);
    assert!(!near.as_slice()[idx(64, 128, 0)] && !near.as_slice()[idx(0, 63, 0)]);
    assert!(!near.as_slice()[idx(0, 192, 0)]);
}

/// The official computation written out directly: mask, then a dense confusion built with a
/// flat index (like `np.add.at`), then numpy's formulas on the matrix.
fn official(frames: &[(Vec<u8>, Vec<u8>, Vec<bool>)]) -> (f64, f64, f64, Vec<f64>, f64) {
    let mut conf = vec![0i64; 400];
    for (pred, gt, invalid) in frames {
        for n in 0..gt.len() {
            if gt[n] == 255 || invalid[n] {
                continue;
            }
            conf[pred[n] as usize * 20 + gt[n] as usize] += 1;
        }
    }
    let at = |r: usize, c: usize| conf[r * 20 + c];
    let mut iou = Vec::new();
    for k in 0..20 {
        let tp = at(k, k);
        let fp: i64 = (0..20).map(|c| at(k, c)).sum::<i64>() - tp;
        let fn_: i64 = (0..20).map(|r| at(r, k)).sum::<i64>() - tp;
        iou.push(tp as f64 / ((tp + fp + fn_) as f64 + 1e-15));
    }
    let miou = iou[1..].iter().sum::<f64>() / 19.0;
    let sum = |rows: std::ops::Range<usize>, cols: std::ops::Range<usize>| -> i64 {
        rows.flat_map(|r| cols.clone().map(move |c| (r, c)))
            .map(|(r, c)| at(r, c))
            .sum()
    };
    let eps = f64::from(f32::EPSILON);
    let tp = sum(1..20, 1..20) as f64;
    let precision = tp / (sum(1..20, 0..20) as f64 + eps);
    let recall = tp / (sum(0..20, 1..20) as f64 + eps);
    let denom = (sum(0..20, 0..20) - at(0, 0)) as f64;
    let completion = if denom == 0.0 { 0.0 } else { tp / denom };
    (completion, precision, recall, iou, miou)
}

fn frame_strategy() -> impl Strategy<Value = (Vec<u8>, Vec<u8>, Vec<bool>)> {
    let n = 64;
    (
        proptest::collection::vec(prop_oneof![5 => Just(0u8), 5 => 0u8..20], n),
        proptest::collection::vec(
            prop_oneof![5 => Just(0u8), 1 => Just(255u8), 4 => 1u8..20],
            n,
        ),
        proptest::collection::vec(prop::bool::weighted(0.1), n),
    )
}

proptest! {
    #[test]
    fn matches_the_official_formula(frames in proptest::collection::vec(frame_strategy(), 1..5)) {
        let dims = GridDims { nx: 4, ny: 4, nz: 4 };
        let mut c = Confusion::new();
        for (pred, gt, invalid) in &frames {
            c.add_frame(
                &LabelGrid::from_vec(dims, pred.clone()).unwrap(),
                &LabelGrid::from_vec(dims, gt.clone()).unwrap(),
                Some(&VoxelMask::from_vec(dims, invalid.clone()).unwrap()),
                None,
            ).unwrap();
        }
        let s = c.scores();
        let (iou, precision, recall, class_iou, miou) = official(&frames);
        prop_assert_eq!(s.iou, iou);
        prop_assert_eq!(s.precision, precision);
        prop_assert_eq!(s.recall, recall);
        prop_assert_eq!(s.class_iou.to_vec(), class_iou);
        prop_assert!((s.miou - miou).abs() < 1e-15);
        for v in [s.iou, s.precision, s.recall, s.miou].iter().chain(&s.class_iou) {
            prop_assert!((0.0..=1.0).contains(v));
        }
        // Merging per-frame matrices in any order gives the same matrix.
        let mut reversed = Confusion::new();
        for (pred, gt, invalid) in frames.iter().rev() {
            let mut one = Confusion::new();
            one.add_frame(
                &LabelGrid::from_vec(dims, pred.clone()).unwrap(),
                &LabelGrid::from_vec(dims, gt.clone()).unwrap(),
                Some(&VoxelMask::from_vec(dims, invalid.clone()).unwrap()),
                None,
            ).unwrap();
            reversed.merge(&one);
        }
        prop_assert_eq!(reversed, c);
    }
}
