//! Property tests of the fused transposed-conv + argmax head: against the scalar f64 definition
//! of the transposed convolution, against one `ArgmaxHead` per child offset (bit for bit, on
//! every dispatch path and dtype), and for identical labels on one and two threads.

#[path = "conv/reference.rs"]
#[allow(dead_code)] // this test uses the transposed-conv reference only
mod reference;

use flowssc_kernels::Isa;
use flowssc_kernels::conv::{
    ArgmaxHead, ConvError, ConvWorkspace, TransposedArgmaxHead, WeightDtype,
};
use proptest::prelude::*;
use reference::round_bf16;

/// Channel counts around the SIMD width and the pair size, plus 1.
const CHANNELS: [usize; 9] = [1, 2, 3, 15, 16, 17, 31, 32, 33];
/// Class counts around the register chunks (multiples of 4, at most 24 per chunk).
const CLASSES: [usize; 12] = [1, 2, 3, 4, 5, 16, 19, 20, 21, 24, 25, 33];
const DTYPES: [WeightDtype; 2] = [WeightDtype::F32, WeightDtype::Bf16];

/// Deterministic uniform values in `[-1, 1)`.
fn data(seed: u64, len: usize) -> Vec<f32> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..len)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

fn as_seen(dtype: WeightDtype, values: &[f32]) -> Vec<f32> {
    match dtype {
        WeightDtype::F32 => values.to_vec(),
        WeightDtype::Bf16 => values.iter().map(|&v| round_bf16(v)).collect(),
    }
}

fn with_threads<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
        .install(f)
}

/// The labels of one `ArgmaxHead` per child offset, scattered to the output grid.
fn per_child_labels(
    isa: Isa,
    dtype: WeightDtype,
    (channels, classes, factor): (usize, usize, [usize; 3]),
    weights: &[f32],
    bias: &[f32],
    features: &[f32],
    dims: [usize; 3],
) -> Vec<u8> {
    let children: usize = factor.iter().product();
    let voxels: usize = dims.iter().product();
    let out: [usize; 3] = std::array::from_fn(|a| dims[a] * factor[a]);
    let mut labels = vec![0; voxels * children];
    let mut tap_labels = vec![0; voxels];
    for child in 0..children {
        let w: Vec<f32> = (0..classes * channels)
            .map(|i| weights[((i % channels) * classes + i / channels) * children + child])
            .collect();
        let head = ArgmaxHead::new(channels, classes, &w, Some(bias), dtype).unwrap();
        head.forward(
            isa,
            features,
            &mut tap_labels,
            None,
            &mut ConvWorkspace::new(),
        )
        .unwrap();
        let (a, b, c) = (
            child / (factor[1] * factor[2]),
            (child / factor[2]) % factor[1],
            child % factor[2],
        );
        for (v, &label) in tap_labels.iter().enumerate() {
            let (x, y, z) = (
                v / (dims[1] * dims[2]),
                (v / dims[2]) % dims[1],
                v % dims[2],
            );
            let o = ((x * factor[0] + a) * out[1] + y * factor[1] + b) * out[2] + z * factor[2] + c;
            labels[o] = label;
        }
    }
    labels
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn transposed_head_matches_definition_and_per_child_heads(
        // Y * Z spans 1 ..= 63 voxels per slab: blocks of 16 with and without a partial one.
        dims in [1_usize..=3, 1_usize..=7, 1_usize..=9],
        channels in proptest::sample::select(&CHANNELS[..]),
        classes in proptest::sample::select(&CLASSES[..]),
        factor in prop_oneof![
            Just([1_usize, 1, 1]), Just([2, 2, 2]), Just([1, 2, 2]), Just([3, 1, 2]), Just([4, 4, 4]),
        ],
        seed in any::<u64>(),
    ) {
        let children: usize = factor.iter().product();
        let voxels: usize = dims.iter().product();
        let weights = data(seed, channels * classes * children);
        let bias = data(seed + 1, classes);
        let features = data(seed + 2, voxels * channels);
        let mut workspace = ConvWorkspace::new();
        for dtype in DTYPES {
            let exact = reference::conv_transpose(
                channels, classes, factor, &as_seen(dtype, &weights), &bias,
                &as_seen(dtype, &features), dims,
            );
            let head = TransposedArgmaxHead::new(channels, classes, factor, &weights, Some(&bias), dtype)
                .unwrap();
            prop_assert_eq!(head.output_dims(dims), std::array::from_fn(|a| dims[a] * factor[a]));
            for isa in Isa::available() {
                let mut labels = vec![u8::MAX; voxels * children];
                head.forward(isa, &features, dims, &mut labels, &mut workspace).unwrap();
                let what = format!("{isa} {dtype:?} {dims:?} x{factor:?} {channels}->{classes}");
                let per_child = per_child_labels(
                    isa, dtype, (channels, classes, factor), &weights, &bias, &features, dims,
                );
                prop_assert_eq!(&labels, &per_child, "{}: against per-child heads", what);
                for (o, &label) in labels.iter().enumerate() {
                    let row = &exact.value[o * classes..(o + 1) * classes];
                    let scale = &exact.abs_sum[o * classes..(o + 1) * classes];
                    let mut order: Vec<usize> = (0..classes).collect();
                    order.sort_by(|&a, &b| row[b].total_cmp(&row[a]).then(a.cmp(&b)));
                    // Where the top two are apart by more than both errors can move them.
                    let tol = |c: usize| 1.2 * 2e-5 * scale[c] + 2e-6 * (1.0 + row[c].abs());
                    let clear = classes == 1
                        || row[order[0]] - row[order[1]] > tol(order[0]) + tol(order[1]);
                    if clear {
                        prop_assert_eq!(usize::from(label), order[0], "{}: voxel {}", what, o);
                    }
                }
            }
            let run = |threads| with_threads(threads, || {
                let mut labels = vec![0_u8; voxels * children];
                head.forward(Isa::detect(), &features, dims, &mut labels, &mut ConvWorkspace::new())
                    .unwrap();
                labels
            });
            prop_assert_eq!(run(1), run(2));
        }
    }
}

#[test]
fn ties_go_to_the_lowest_class_and_the_first_nan_wins() {
    let (channels, classes, factor) = (5, 21, [2, 1, 2]);
    let weights = vec![0.0; channels * classes * 4];
    let features = data(3, 2 * 3 * 5 * channels);
    let mut tie = vec![-1.0; classes];
    tie[4] = 2.0;
    tie[9] = 2.0;
    let mut nan = vec![0.0; classes];
    nan[6] = f32::NAN;
    nan[7] = 5.0;
    nan[17] = f32::NAN;
    for (bias, want) in [(tie, 4), (nan, 6)] {
        for dtype in DTYPES {
            let head =
                TransposedArgmaxHead::new(channels, classes, factor, &weights, Some(&bias), dtype)
                    .unwrap();
            for isa in Isa::available() {
                let mut labels = vec![0; 2 * 3 * 5 * 4];
                head.forward(
                    isa,
                    &features,
                    [2, 3, 5],
                    &mut labels,
                    &mut ConvWorkspace::new(),
                )
                .unwrap();
                assert!(
                    labels.iter().all(|&l| l == want),
                    "{isa} {dtype:?} {labels:?}"
                );
            }
        }
    }
}

#[test]
fn bad_shapes_are_named() {
    let err =
        TransposedArgmaxHead::new(4, 3, [2; 3], &[0.0; 5], None, WeightDtype::F32).unwrap_err();
    assert_eq!(
        err,
        ConvError::Length {
            op: "transposed argmax head pack",
            what: "weights",
            expected: 96,
            found: 5
        }
    );
    assert!(matches!(
        TransposedArgmaxHead::new(4, 0, [2; 3], &[], None, WeightDtype::F32),
        Err(ConvError::Parameter {
            what: "classes",
            found: 0,
            ..
        })
    ));
    assert!(matches!(
        TransposedArgmaxHead::new(4, 3, [2, 0, 2], &[], None, WeightDtype::F32),
        Err(ConvError::Parameter {
            what: "factor",
            found: 0,
            ..
        })
    ));
    let head =
        TransposedArgmaxHead::new(4, 3, [2; 3], &[0.0; 96], None, WeightDtype::Bf16).unwrap();
    let mut labels = vec![0; 8 * 6];
    let err = head
        .forward(
            Isa::Scalar,
            &[0.0; 20],
            [1, 2, 3],
            &mut labels,
            &mut ConvWorkspace::new(),
        )
        .unwrap_err();
    assert_eq!(
        err,
        ConvError::Length {
            op: "transposed argmax head forward",
            what: "features",
            expected: 24,
            found: 20
        }
    );
    let err = head
        .forward(
            Isa::Scalar,
            &[0.0; 24],
            [1, 2, 3],
            &mut labels[1..],
            &mut ConvWorkspace::new(),
        )
        .unwrap_err();
    assert!(matches!(
        err,
        ConvError::Length {
            what: "labels",
            expected: 48,
            found: 47,
            ..
        }
    ));
    // Empty grids are fine.
    head.forward(
        Isa::Scalar,
        &[],
        [0, 2, 3],
        &mut [],
        &mut ConvWorkspace::new(),
    )
    .unwrap();
}
