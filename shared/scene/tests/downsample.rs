//! SSCNet-rule downsampling against hand-computed blocks.

use flowssc_scene::downsample::downsample;
use flowssc_scene::grid::{GridDims, LabelGrid};
use proptest::prelude::*;

fn block(values: &[u8]) -> LabelGrid {
    LabelGrid::from_vec(
        GridDims {
            nx: 2,
            ny: 2,
            nz: 2,
        },
        values.to_vec(),
    )
    .unwrap()
}

fn one(values: &[u8]) -> u8 {
    downsample(&block(values), 2).unwrap().as_slice()[0]
}

#[test]
fn two_by_two_by_two_blocks_by_hand() {
    // 8 voxels: threshold 0.95 * 8 = 7.6, so only an all-empty/ignore block is empty/ignore.
    assert_eq!(one(&[0; 8]), 0);
    assert_eq!(one(&[255; 8]), 255);
    assert_eq!(one(&[0, 0, 0, 0, 0, 255, 255, 255]), 0); // 5 zeros > 3 ignores
    assert_eq!(one(&[0, 0, 0, 0, 255, 255, 255, 255]), 255); // tie -> 255
    assert_eq!(one(&[0, 0, 0, 0, 0, 0, 0, 9]), 9); // 7 <= 7.6: the single label wins
    assert_eq!(one(&[0, 255, 9, 9, 13, 13, 13, 0]), 13); // majority of labels 1..254
    assert_eq!(one(&[13, 9, 13, 9, 0, 0, 0, 0]), 9); // tie 9 vs 13 -> lowest
    assert_eq!(one(&[19, 1, 255, 255, 255, 255, 255, 255]), 1);
}

#[test]
fn four_blocks_threshold() {
    // 64 voxels: threshold 60.8 -> 61 empty/ignore make the block empty.
    let dims = GridDims {
        nx: 4,
        ny: 4,
        nz: 4,
    };
    let mut v = vec![0u8; 64];
    v[..3].copy_from_slice(&[5, 5, 5]); // 61 zeros
    let g = LabelGrid::from_vec(dims, v.clone()).unwrap();
    assert_eq!(downsample(&g, 4).unwrap().as_slice(), &[0]);
    v[3] = 6; // 60 zeros -> labels: 5 x3, 6 x1
    let g = LabelGrid::from_vec(dims, v).unwrap();
    assert_eq!(downsample(&g, 4).unwrap().as_slice(), &[5]);
}

#[test]
fn block_positions_follow_c_order() {
    let dims = GridDims {
        nx: 4,
        ny: 2,
        nz: 2,
    };
    let mut g = LabelGrid::filled(dims, 0);
    // Block (1, 0, 0) covers i in 2..4.
    for j in 0..2 {
        for k in 0..2 {
            g.set(2, j, k, 11);
        }
    }
    let d = downsample(&g, 2).unwrap();
    assert_eq!(
        d.dims(),
        GridDims {
            nx: 2,
            ny: 1,
            nz: 1
        }
    );
    assert_eq!(d.as_slice(), &[0, 11]);
    assert!(downsample(&g, 3).is_none());
    let full = LabelGrid::empty_full();
    for f in [2, 4, 8] {
        let d = downsample(&full, f).unwrap();
        assert_eq!(
            d.dims(),
            GridDims {
                nx: 256 / f,
                ny: 256 / f,
                nz: 32 / f
            }
        );
    }
}

/// The rule as MonoScene writes it, with floats and a bincount, for random blocks.
fn reference(values: &[u8]) -> u8 {
    let zeros = values.iter().filter(|&&v| v == 0).count();
    let ignores = values.iter().filter(|&&v| v == 255).count();
    if (zeros + ignores) as f64 > 0.95 * values.len() as f64 {
        return if zeros > ignores { 0 } else { 255 };
    }
    let mut bins = vec![0usize; 255];
    for &v in values.iter().filter(|&&v| v > 0 && v < 255) {
        bins[v as usize] += 1;
    }
    let max = *bins.iter().max().unwrap();
    bins.iter().position(|&c| c == max).unwrap() as u8
}

proptest! {
    #[test]
    fn matches_reference(values in proptest::collection::vec(prop_oneof![4 => Just(0u8), 2 => Just(255u8), 3 => 1u8..20], 64)) {
        let g = LabelGrid::from_vec(GridDims { nx: 4, ny: 4, nz: 4 }, values.clone()).unwrap();
        prop_assert_eq!(downsample(&g, 4).unwrap().as_slice()[0], reference(&values));
        // 1:2 on the same grid: eight blocks, each checked.
        let d = downsample(&g, 2).unwrap();
        for bi in 0..2 { for bj in 0..2 { for bk in 0..2 {
            let mut b = Vec::new();
            for i in 0..2 { for j in 0..2 { for k in 0..2 {
                b.push(g.get(bi * 2 + i, bj * 2 + j, bk * 2 + k).unwrap());
            }}}
            prop_assert_eq!(d.get(bi, bj, bk).unwrap(), reference(&b));
        }}}
    }
}
