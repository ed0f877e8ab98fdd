//! Argmax over classes against the scalar definition (ties to the lowest index) on every path.

mod ops_common;

use flowssc_kernels::Isa;
use flowssc_kernels::ops::{OpsError, argmax_rows};
use ops_common::{EDGE_LENS, in_pool, pseudo_random};
use proptest::prelude::*;

fn reference(logits: &[f32], classes: usize) -> Vec<u16> {
    logits
        .chunks(classes)
        .map(|row| {
            let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            row.iter().position(|&v| v == max).unwrap() as u16
        })
        .collect()
}

/// Logits drawn from a few integer levels, so ties are common.
fn tied_logits(n: usize, seed: u64, levels: f32) -> Vec<f32> {
    pseudo_random(n, seed, 0.0, levels)
        .into_iter()
        .map(f32::floor)
        .collect()
}

fn check(rows: usize, classes: usize, logits: &[f32]) {
    let want = reference(logits, classes);
    for isa in Isa::available() {
        let mut l16 = vec![u16::MAX; rows];
        argmax_rows(isa, logits, rows, classes, &mut l16).unwrap();
        assert_eq!(l16, want, "u16 {isa} rows={rows} classes={classes}");
        if classes <= 256 {
            let mut l8 = vec![u8::MAX; rows];
            argmax_rows(isa, logits, rows, classes, &mut l8).unwrap();
            let want8: Vec<u8> = want.iter().map(|&v| v as u8).collect();
            assert_eq!(l8, want8, "u8 {isa} rows={rows} classes={classes}");
        }
    }
}

proptest! {
    #[test]
    fn argmax_matches_reference(
        rows in 0usize..40,
        classes in 1usize..80,
        seed in any::<u64>(),
        levels in 1.0f32..6.0,
    ) {
        check(rows, classes, &tied_logits(rows * classes, seed, levels));
        check(rows, classes, &pseudo_random(rows * classes, seed, -30.0, 30.0));
    }
}

#[test]
fn edge_class_counts_and_infinities() {
    for &classes in EDGE_LENS.iter().filter(|&&c| c > 0).chain(&[20, 300]) {
        check(5, classes, &tied_logits(5 * classes, classes as u64, 3.0));
    }
    // All -inf: the first class; the last class alone holding +inf wins.
    let mut row = vec![f32::NEG_INFINITY; 20];
    check(1, 20, &row);
    row[19] = f32::INFINITY;
    check(1, 20, &row);
}

#[test]
fn nan_rows_get_a_label_in_range() {
    for isa in Isa::available() {
        let logits = [f32::NAN, 1.0, 2.0, f32::NAN, 0.5, f32::NAN];
        let mut labels = [0u8; 2];
        argmax_rows(isa, &logits, 2, 3, &mut labels).unwrap();
        assert!(labels.iter().all(|&l| l < 3), "{isa}: {labels:?}");
    }
}

#[test]
fn bad_class_counts_and_lengths_are_rejected() {
    let logits = vec![0.0f32; 300];
    let mut labels = [0u8; 1];
    let err = argmax_rows(Isa::Scalar, &logits, 1, 300, &mut labels).unwrap_err();
    assert!(matches!(
        err,
        OpsError::Dimension {
            dim: "classes",
            found: 300,
            ..
        }
    ));
    let err = argmax_rows(Isa::Scalar, &logits[..10], 1, 0, &mut labels).unwrap_err();
    assert!(matches!(
        err,
        OpsError::Dimension {
            dim: "classes",
            found: 0,
            ..
        }
    ));
    let mut labels = [0u16; 2];
    let err = argmax_rows(Isa::Scalar, &logits, 1, 300, &mut labels).unwrap_err();
    assert!(matches!(
        err,
        OpsError::Length {
            buffer: "labels",
            expected: 1,
            found: 2,
            ..
        }
    ));
}

#[test]
fn one_and_two_threads_are_bit_identical() {
    let (rows, classes) = (100_003, 20);
    let logits = tied_logits(rows * classes, 11, 4.0);
    for isa in Isa::available() {
        let run = |threads| {
            in_pool(threads, || {
                let mut labels = vec![0u8; rows];
                argmax_rows(isa, &logits, rows, classes, &mut labels).unwrap();
                labels
            })
        };
        assert_eq!(run(1), run(2), "{isa}");
    }
}
