//! Property tests of the conv kernels against scalar f64 references, on every dispatch path
//! this CPU has, for f32 and bf16 weights.

#[path = "conv/reference.rs"]
mod reference;

use flowssc_kernels::Isa;
use flowssc_kernels::conv::{
    Activation, ArgmaxHead, BatchNorm, Conv, ConvError, ConvSpec, ConvTranspose, ConvWorkspace,
    Residual, ResidualAt, WeightDtype, fold_batch_norm,
};
use proptest::prelude::*;
use reference::{Tier, assert_close, round_bf16};

/// Channel counts around the SIMD width and the 16-column panels, plus 1.
const CHANNELS: [usize; 9] = [1, 2, 3, 15, 16, 17, 31, 32, 33];
const ACTIVATIONS: [Activation; 4] = [
    Activation::None,
    Activation::Relu,
    Activation::Silu,
    Activation::GeluTanh,
];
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

/// What the reference sees of an operand for a weight dtype.
fn as_seen(dtype: WeightDtype, values: &[f32]) -> Vec<f32> {
    match dtype {
        WeightDtype::F32 => values.to_vec(),
        WeightDtype::Bf16 => values.iter().map(|&v| round_bf16(v)).collect(),
    }
}

fn tier(dtype: WeightDtype) -> Tier {
    match dtype {
        WeightDtype::F32 => Tier::F32,
        WeightDtype::Bf16 => Tier::Bf16,
    }
}

fn with_threads<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
        .install(f)
}

/// Runs `conv` on every path and dtype and compares with the reference.
fn check_conv(
    spec: ConvSpec,
    in_dims: [usize; 3],
    act: Activation,
    residual_at: Option<ResidualAt>,
    seed: u64,
) {
    let (cin, cout) = (spec.in_channels, spec.out_channels);
    let weights = data(seed, cout * cin * spec.taps());
    let bias = data(seed + 1, cout);
    let input = data(seed + 2, in_dims.iter().product::<usize>() * cin);
    let out_len = spec.output_dims(in_dims).iter().product::<usize>() * cout;
    let residual_data = data(seed + 3, out_len);
    let residual = residual_at.map(|at| Residual {
        data: &residual_data,
        at,
    });
    let mut workspace = ConvWorkspace::new();
    for dtype in DTYPES {
        let exact = reference::conv(
            &spec,
            &as_seen(dtype, &weights),
            &bias,
            &as_seen(dtype, &input),
            in_dims,
        );
        let conv = Conv::new(spec, &weights, Some(&bias), act, dtype).unwrap();
        for isa in Isa::available() {
            let mut output = vec![f32::NAN; out_len];
            conv.forward(isa, &input, in_dims, residual, &mut output, &mut workspace)
                .unwrap();
            let what = format!("{isa} {dtype:?} {spec:?} dims {in_dims:?} {act:?} {residual_at:?}");
            let residual = residual_at.map(|at| (residual_data.as_slice(), at));
            assert_close(&what, tier(dtype), &output, &exact, act, residual);
        }
    }
}

fn residual_choice() -> impl Strategy<Value = Option<ResidualAt>> {
    prop_oneof![
        Just(None),
        Just(Some(ResidualAt::BeforeActivation)),
        Just(Some(ResidualAt::AfterActivation)),
    ]
}

/// A kernel extent with a padding below it, and a stride.
fn axis() -> impl Strategy<Value = (usize, usize, usize)> {
    prop_oneof![Just(1_usize), Just(2), Just(3)].prop_flat_map(|k| (Just(k), 0..k, 1_usize..=2))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(40))]

    #[test]
    fn conv3d_matches_reference(
        in_dims in [1_usize..=9, 1_usize..=9, 1_usize..=9],
        cin in proptest::sample::select(&CHANNELS[..]),
        cout in proptest::sample::select(&CHANNELS[..]),
        axes in [axis(), axis(), axis()],
        act in proptest::sample::select(&ACTIVATIONS[..]),
        residual_at in residual_choice(),
        seed in any::<u64>(),
    ) {
        let spec = ConvSpec::conv3d(
            cin,
            cout,
            axes.map(|a| a.0),
            axes.map(|a| a.2),
            axes.map(|a| a.1),
        );
        check_conv(spec, in_dims, act, residual_at, seed);
    }

    #[test]
    fn conv2d_matches_reference(
        h in 1_usize..=12,
        w in 1_usize..=12,
        cin in proptest::sample::select(&CHANNELS[..]),
        cout in proptest::sample::select(&CHANNELS[..]),
        kernel in proptest::sample::select(&[1_usize, 3, 7][..]),
        pad_fraction in 0.0_f64..1.0,
        stride in 1_usize..=2,
        act in proptest::sample::select(&ACTIVATIONS[..]),
        residual_at in residual_choice(),
        seed in any::<u64>(),
    ) {
        let padding = ((kernel as f64) * pad_fraction) as usize;
        let spec = ConvSpec::conv2d(cin, cout, [kernel, kernel], [stride, stride], [padding, padding]);
        check_conv(spec, [1, h, w], act, residual_at, seed);
    }

    #[test]
    fn conv_is_bit_identical_on_one_and_two_threads(
        in_dims in [1_usize..=9, 1_usize..=9, 1_usize..=9],
        cin in proptest::sample::select(&CHANNELS[..]),
        cout in proptest::sample::select(&CHANNELS[..]),
        stride in 1_usize..=2,
        seed in any::<u64>(),
    ) {
        let spec = ConvSpec::conv3d(cin, cout, [3, 3, 3], [stride; 3], [1, 1, 1]);
        let weights = data(seed, cout * cin * 27);
        let input = data(seed + 1, in_dims.iter().product::<usize>() * cin);
        let out_len = spec.output_dims(in_dims).iter().product::<usize>() * cout;
        for dtype in DTYPES {
            let conv = Conv::new(spec, &weights, None, Activation::Silu, dtype).unwrap();
            // Every path: bf16 weights on AVX2 / AVX-512 without BF16 take the widened f32 path.
            for isa in Isa::available() {
                let run = |threads| with_threads(threads, || {
                    let mut output = vec![0.0_f32; out_len];
                    conv.forward(isa, &input, in_dims, None, &mut output, &mut ConvWorkspace::new())
                        .unwrap();
                    output.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
                });
                prop_assert_eq!(run(1), run(2), "{} {:?}", isa, dtype);
            }
        }
    }

    #[test]
    fn folded_batch_norm_equals_conv_then_batch_norm(
        in_dims in [1_usize..=5, 1_usize..=5, 1_usize..=5],
        cin in proptest::sample::select(&CHANNELS[..]),
        cout in proptest::sample::select(&CHANNELS[..]),
        seed in any::<u64>(),
    ) {
        let spec = ConvSpec::conv3d(cin, cout, [3, 3, 3], [1; 3], [1; 3]);
        let weights = data(seed, cout * cin * 27);
        let bias = data(seed + 1, cout);
        let gamma = data(seed + 2, cout);
        let beta = data(seed + 3, cout);
        let mean = data(seed + 4, cout);
        let var: Vec<f32> = data(seed + 5, cout).iter().map(|v| v.abs() + 0.1).collect();
        let bn = BatchNorm { gamma: &gamma, beta: &beta, running_mean: &mean, running_var: &var, eps: 1e-5 };
        let input = data(seed + 6, in_dims.iter().product::<usize>() * cin);
        let (folded_w, folded_b) = fold_batch_norm(&weights, Some(&bias), cout, &bn).unwrap();
        let conv = Conv::new(spec, &folded_w, Some(&folded_b), Activation::None, WeightDtype::F32).unwrap();
        let mut exact = reference::conv(&spec, &weights, &bias, &input, in_dims);
        for (i, (value, abs)) in exact.value.iter_mut().zip(&mut exact.abs_sum).enumerate() {
            let c = i % cout;
            let scale = f64::from(gamma[c]) / (f64::from(var[c]) + 1e-5).sqrt();
            *value = (*value - f64::from(mean[c])) * scale + f64::from(beta[c]);
            *abs = (*abs + f64::from(mean[c]).abs()) * scale.abs() + f64::from(beta[c]).abs();
        }
        for isa in Isa::available() {
            let mut output = vec![f32::NAN; exact.value.len()];
            conv.forward(isa, &input, in_dims, None, &mut output, &mut ConvWorkspace::new()).unwrap();
            assert_close(&format!("folded bn {isa}"), Tier::F32, &output, &exact, Activation::None, None);
        }
    }

    #[test]
    fn transposed_conv_matches_scatter_definition(
        // Y up to 13 so that rayon tasks span several input rows.
        in_dims in [1_usize..=6, 1_usize..=13, 1_usize..=6],
        cin in proptest::sample::select(&CHANNELS[..]),
        cout in proptest::sample::select(&CHANNELS[..]),
        factor in prop_oneof![Just([2_usize, 2, 2]), Just([1, 2, 2]), Just([2, 1, 2])],
        act in proptest::sample::select(&ACTIVATIONS[..]),
        residual_at in residual_choice(),
        seed in any::<u64>(),
    ) {
        let children: usize = factor.iter().product();
        let weights = data(seed, cin * cout * children);
        let bias = data(seed + 1, cout);
        let input = data(seed + 2, in_dims.iter().product::<usize>() * cin);
        let out_len = in_dims.iter().product::<usize>() * children * cout;
        let residual_data = data(seed + 3, out_len);
        let residual = residual_at.map(|at| Residual { data: &residual_data, at });
        let mut workspace = ConvWorkspace::new();
        for dtype in DTYPES {
            let exact = reference::conv_transpose(
                cin, cout, factor, &as_seen(dtype, &weights), &bias, &as_seen(dtype, &input), in_dims,
            );
            let up = ConvTranspose::new(cin, cout, factor, &weights, Some(&bias), act, dtype).unwrap();
            for isa in Isa::available() {
                let mut output = vec![f32::NAN; out_len];
                up.forward(isa, &input, in_dims, residual, &mut output, &mut workspace).unwrap();
                let what = format!("transpose {isa} {dtype:?} {factor:?} {in_dims:?} {cin}->{cout}");
                assert_close(&what, tier(dtype), &output, &exact, act, residual_at.map(|at| (residual_data.as_slice(), at)));
            }
            let run = |threads| with_threads(threads, || {
                let mut output = vec![0.0_f32; out_len];
                up.forward(Isa::detect(), &input, in_dims, residual, &mut output, &mut ConvWorkspace::new()).unwrap();
                output.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            });
            prop_assert_eq!(run(1), run(2));
        }
    }

    #[test]
    fn fused_argmax_equals_logits_then_argmax(
        voxels in 0_usize..=60,
        channels in proptest::sample::select(&CHANNELS[..]),
        classes in proptest::sample::select(&[1_usize, 2, 16, 19, 20, 21, 33][..]),
        seed in any::<u64>(),
    ) {
        let weights = data(seed, classes * channels);
        let bias = data(seed + 1, classes);
        let features = data(seed + 2, voxels * channels);
        let mut workspace = ConvWorkspace::new();
        for dtype in DTYPES {
            let spec = ConvSpec::conv3d(channels, classes, [1; 3], [1; 3], [0; 3]);
            let exact = reference::conv(
                &spec, &as_seen(dtype, &weights), &bias, &as_seen(dtype, &features), [1, 1, voxels],
            );
            let head = ArgmaxHead::new(channels, classes, &weights, Some(&bias), dtype).unwrap();
            for isa in Isa::available() {
                let mut labels = vec![u8::MAX; voxels];
                let mut logits = vec![f32::NAN; voxels * classes];
                head.forward(isa, &features, &mut labels, Some(&mut logits), &mut workspace).unwrap();
                assert_close(&format!("head logits {isa} {dtype:?}"), tier(dtype), &logits, &exact, Activation::None, None);
                let mut labels_only = vec![u8::MAX; voxels];
                head.forward(isa, &features, &mut labels_only, None, &mut workspace).unwrap();
                prop_assert_eq!(&labels, &labels_only);
                let run = |threads| with_threads(threads, || {
                    let mut labels = vec![0_u8; voxels];
                    let mut logits = vec![0.0_f32; voxels * classes];
                    head.forward(isa, &features, &mut labels, Some(&mut logits), &mut ConvWorkspace::new())
                        .unwrap();
                    (labels, logits.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
                });
                prop_assert_eq!(run(1), run(2));
                for v in 0..voxels {
                    let row = &logits[v * classes..(v + 1) * classes];
                    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    let first = row.iter().position(|&l| l == max).unwrap();
                    prop_assert_eq!(usize::from(labels[v]), first, "voxel {} of {:?}", v, row);
                    // Against the exact logits wherever the top two are clearly apart.
                    let exact_row = &exact.value[v * classes..(v + 1) * classes];
                    let mut sorted = exact_row.to_vec();
                    sorted.sort_by(|a, b| b.total_cmp(a));
                    if sorted.len() == 1 || sorted[0] - sorted[1] > 1e-3 {
                        let best = exact_row.iter().position(|&l| l == sorted[0]).unwrap();
                        prop_assert_eq!(usize::from(labels[v]), best);
                    }
                }
            }
        }
    }
}

#[test]
fn argmax_ties_resolve_to_the_lowest_class() {
    let (channels, classes) = (17, 20);
    let weights = vec![0.0; classes * channels];
    let mut bias = vec![-1.0; classes];
    bias[3] = 2.0;
    bias[7] = 2.0;
    bias[19] = 2.0;
    let features = data(9, 5 * channels);
    for dtype in DTYPES {
        let head = ArgmaxHead::new(channels, classes, &weights, Some(&bias), dtype).unwrap();
        for isa in Isa::available() {
            let mut labels = vec![0; 5];
            head.forward(isa, &features, &mut labels, None, &mut ConvWorkspace::new())
                .unwrap();
            assert_eq!(labels, vec![3; 5], "{isa} {dtype:?}");
        }
    }
}

#[test]
fn fully_padded_outputs_are_the_epilogue_of_the_bias() {
    // An empty X axis with padding 2 on a kernel of 3 yields 2 output slabs of pure padding.
    let spec = ConvSpec::conv3d(4, 3, [3, 1, 1], [1; 3], [2, 0, 0]);
    let conv = Conv::new(
        spec,
        &data(1, 3 * 4 * 3),
        Some(&[1.0, -2.0, 0.5]),
        Activation::Relu,
        WeightDtype::F32,
    )
    .unwrap();
    assert_eq!(conv.output_dims([0, 2, 1]), [2, 2, 1]);
    for isa in Isa::available() {
        let mut output = vec![f32::NAN; 2 * 2 * 3];
        conv.forward(
            isa,
            &[],
            [0, 2, 1],
            None,
            &mut output,
            &mut ConvWorkspace::new(),
        )
        .unwrap();
        assert_eq!(output, [1.0, 0.0, 0.5].repeat(4), "{isa}");
    }
}

#[test]
fn bad_lengths_and_parameters_are_named() {
    let spec = ConvSpec::conv3d(2, 3, [3; 3], [1; 3], [1; 3]);
    let err = Conv::new(spec, &[0.0; 5], None, Activation::None, WeightDtype::F32).unwrap_err();
    assert_eq!(
        err,
        ConvError::Length {
            op: "conv pack",
            what: "weights",
            expected: 162,
            found: 5
        }
    );
    assert!(
        err.to_string()
            .contains("weights has 5 elements, expected 162")
    );
    let conv = Conv::new(spec, &[0.0; 162], None, Activation::None, WeightDtype::F32).unwrap();
    let mut output = vec![0.0; 3 * 8];
    let err = conv
        .forward(
            Isa::Scalar,
            &[0.0; 7],
            [2, 2, 2],
            None,
            &mut output,
            &mut ConvWorkspace::new(),
        )
        .unwrap_err();
    assert_eq!(
        err,
        ConvError::Length {
            op: "conv forward",
            what: "input",
            expected: 16,
            found: 7
        }
    );
    let residual = Residual {
        data: &[0.0; 2],
        at: ResidualAt::AfterActivation,
    };
    let err = conv
        .forward(
            Isa::Scalar,
            &[0.0; 16],
            [2, 2, 2],
            Some(residual),
            &mut output,
            &mut ConvWorkspace::new(),
        )
        .unwrap_err();
    assert!(matches!(
        err,
        ConvError::Length {
            what: "residual",
            expected: 24,
            found: 2,
            ..
        }
    ));
    let bad = ConvSpec::conv3d(2, 3, [3; 3], [0, 1, 1], [1; 3]);
    assert!(matches!(
        Conv::new(bad, &[0.0; 162], None, Activation::None, WeightDtype::F32),
        Err(ConvError::Parameter {
            what: "stride[0]",
            ..
        })
    ));
    assert!(matches!(
        ArgmaxHead::new(4, 300, &[0.0; 1200], None, WeightDtype::F32),
        Err(ConvError::Parameter {
            what: "classes",
            found: 300,
            ..
        })
    ));
    let bn = BatchNorm {
        gamma: &[1.0; 3],
        beta: &[0.0; 2],
        running_mean: &[0.0; 3],
        running_var: &[1.0; 3],
        eps: 1e-5,
    };
    assert!(matches!(
        fold_batch_norm(&[0.0; 162], None, 3, &bn),
        Err(ConvError::Length {
            what: "beta",
            expected: 3,
            found: 2,
            ..
        })
    ));
}

#[test]
fn wide_inputs_take_the_tap_by_tap_path_and_match_the_reference() {
    // 305 input channels: a tile's weights (27 taps x 305 channels x 32 columns) exceed what
    // one microkernel call streams, so blocks of tiles go tap by tap; 60 output positions
    // span several tiles and blocks, odd channels pad the bf16 pairs.
    for (stride, cout, residual_at) in [
        (1, 33, Some(ResidualAt::BeforeActivation)),
        (2, 17, None),
        (1, 16, Some(ResidualAt::AfterActivation)),
    ] {
        let spec = ConvSpec::conv3d(305, cout, [3; 3], [stride; 3], [1; 3]);
        check_conv(
            spec,
            [3, 4, 5],
            Activation::Relu,
            residual_at,
            77 + cout as u64,
        );
    }
}
