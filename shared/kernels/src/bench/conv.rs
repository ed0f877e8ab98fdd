//! Benchmark cases of the conv kernels at the model's shapes: the 3-D U-Net's 3x3x3 and 1x1x1
//! convs on the 128 x 128 x 16 latent grid (64 channels), its x2 transposed conv, a 3x3 conv of
//! the image backbone, the fused argmax head over the 256 x 256 x 32 output grid, and the edge
//! coarse predictor's transposed head (64 x 64 x 8 voxels, 32 channels, x4 to 20 classes).

use super::probe::values;
use super::{Case, PeakKind};
use crate::Isa;
use crate::conv::{
    Activation, ArgmaxHead, Conv, ConvSpec, ConvTranspose, ConvWorkspace, TransposedArgmaxHead,
    WeightDtype,
};

/// The latent grid of the 3-D convs, `[X, Y, Z]`.
const GRID: [usize; 3] = [128, 128, 16];
/// Voxels of the output grid (256 x 256 x 32) the head labels.
const HEAD_VOXELS: usize = 256 * 256 * 32;

fn label(dtype: WeightDtype) -> &'static str {
    match dtype {
        WeightDtype::F32 => "f32",
        WeightDtype::Bf16 => "bf16",
    }
}

fn peak(dtype: WeightDtype) -> PeakKind {
    match dtype {
        WeightDtype::F32 => PeakKind::F32Fma,
        WeightDtype::Bf16 => PeakKind::Bf16Dot,
    }
}

/// The conv cases, each in f32 and bf16 weights.
pub fn cases() -> Vec<Case> {
    let mut cases = Vec::new();
    let voxels: usize = GRID.iter().product();
    for dtype in [WeightDtype::F32, WeightDtype::Bf16] {
        let spec = ConvSpec::conv3d(64, 64, [3; 3], [1; 3], [1; 3]);
        let flops = 2.0 * (27 * 64 * 64 * voxels) as f64;
        let shape = "128x128x16 C=64->64 k=3x3x3";
        cases.push(conv_case("conv3d", spec, GRID, dtype, shape, flops));
        let spec = ConvSpec::conv3d(64, 64, [1; 3], [1; 3], [0; 3]);
        let flops = 2.0 * (64 * 64 * voxels) as f64;
        let shape = "128x128x16 C=64->64 k=1x1x1";
        cases.push(conv_case("conv3d", spec, GRID, dtype, shape, flops));
        cases.push(transpose_case(dtype));
        let spec = ConvSpec::conv2d(64, 64, [3, 3], [1, 1], [1, 1]);
        let flops = 2.0 * (9 * 64 * 64 * 92 * 305) as f64;
        let shape = "92x305 C=64->64 k=3x3";
        cases.push(conv_case("conv2d", spec, [1, 92, 305], dtype, shape, flops));
        let spec = ConvSpec::conv2d(3, 32, [7, 7], [2, 2], [3, 3]);
        let flops = 2.0 * (49 * 3 * 32 * 185 * 610) as f64;
        let shape = "370x1220 C=3->32 k=7x7 s=2";
        cases.push(conv_case(
            "conv2d",
            spec,
            [1, 370, 1220],
            dtype,
            shape,
            flops,
        ));
        cases.push(head_case(dtype));
        cases.push(transposed_head_case(dtype));
    }
    cases
}

/// A direct conv with bias and SiLU on the active path (inputs made on the warm-up call).
fn conv_case(
    kernel: &'static str,
    spec: ConvSpec,
    dims: [usize; 3],
    dtype: WeightDtype,
    shape: &str,
    flops: f64,
) -> Case {
    let init = move || {
        let weights = values(spec.out_channels * spec.in_channels * spec.taps(), 1);
        let bias = values(spec.out_channels, 2);
        let conv = Conv::new(spec, &weights, Some(&bias), Activation::Silu, dtype).expect("spec");
        let input = values(dims.iter().product::<usize>() * spec.in_channels, 3);
        let out_len = conv.output_dims(dims).iter().product::<usize>() * spec.out_channels;
        (conv, input, vec![0.0; out_len], ConvWorkspace::new())
    };
    let isa = Isa::active();
    let run =
        move |(conv, input, output, workspace): &mut (Conv, Vec<f32>, Vec<f32>, ConvWorkspace)| {
            conv.forward(isa, input, dims, None, output, workspace)
                .expect("shapes match");
        };
    Case::lazy(kernel, label(dtype), shape, flops, peak(dtype), init, run)
}

/// The x2 transposed conv 64 -> 32 from the latent grid.
fn transpose_case(dtype: WeightDtype) -> Case {
    let (cin, cout) = (64, 32);
    let voxels: usize = GRID.iter().product();
    let init = move || {
        let weights = values(cin * cout * 8, 4);
        let up = ConvTranspose::new(cin, cout, [2; 3], &weights, None, Activation::None, dtype)
            .expect("spec");
        let input = values(voxels * cin, 5);
        (
            up,
            input,
            vec![0.0; voxels * 8 * cout],
            ConvWorkspace::new(),
        )
    };
    let isa = Isa::active();
    let run = move |(up, input, output, workspace): &mut (
        ConvTranspose,
        Vec<f32>,
        Vec<f32>,
        ConvWorkspace,
    )| {
        up.forward(isa, input, GRID, None, output, workspace)
            .expect("shapes match");
    };
    let flops = 2.0 * (cin * cout * 8 * voxels) as f64;
    let shape = "128x128x16 C=64->32 k=2 s=2";
    Case::lazy(
        "conv3d-transpose",
        label(dtype),
        shape,
        flops,
        peak(dtype),
        init,
        run,
    )
}

/// The fused 1x1x1 conv (32 features -> 20 classes) + argmax over the output grid.
fn head_case(dtype: WeightDtype) -> Case {
    let (channels, classes) = (32, 20);
    let init = move || {
        let weights = values(classes * channels, 6);
        let bias = values(classes, 7);
        let head = ArgmaxHead::new(channels, classes, &weights, Some(&bias), dtype).expect("spec");
        let features = values(HEAD_VOXELS * channels, 8);
        (
            head,
            features,
            vec![0_u8; HEAD_VOXELS],
            ConvWorkspace::new(),
        )
    };
    let isa = Isa::active();
    let run = move |(head, features, labels, workspace): &mut (
        ArgmaxHead,
        Vec<f32>,
        Vec<u8>,
        ConvWorkspace,
    )| {
        head.forward(isa, features, labels, None, workspace)
            .expect("shapes match");
    };
    let flops = 2.0 * (channels * classes * HEAD_VOXELS) as f64;
    let shape = "256x256x32 voxels C=32 -> 20 classes";
    Case::lazy(
        "argmax-head",
        label(dtype),
        shape,
        flops,
        peak(dtype),
        init,
        run,
    )
}

/// The edge coarse head: `ConvTranspose3d` x4 (32 channels -> 20 classes) + argmax from the
/// 64 x 64 x 8 grid to 256 x 256 x 32 labels.
fn transposed_head_case(dtype: WeightDtype) -> Case {
    const DIMS: [usize; 3] = [64, 64, 8];
    let (channels, classes, factor) = (32, 20, 4);
    let voxels: usize = DIMS.iter().product();
    let children = factor * factor * factor;
    let init = move || {
        let weights = values(channels * classes * children, 11);
        let bias = values(classes, 12);
        let head =
            TransposedArgmaxHead::new(channels, classes, [factor; 3], &weights, Some(&bias), dtype)
                .expect("spec");
        let features = values(voxels * channels, 13);
        (
            head,
            features,
            vec![0_u8; voxels * children],
            ConvWorkspace::new(),
        )
    };
    let isa = Isa::active();
    let run = move |(head, features, labels, workspace): &mut (
        TransposedArgmaxHead,
        Vec<f32>,
        Vec<u8>,
        ConvWorkspace,
    )| {
        head.forward(isa, features, DIMS, labels, workspace)
            .expect("shapes match");
    };
    let flops = 2.0 * (channels * classes * children * voxels) as f64;
    let shape = "64x64x8 C=32 -> 20 classes x4";
    Case::lazy(
        "transposed-argmax-head",
        label(dtype),
        shape,
        flops,
        peak(dtype),
        init,
        run,
    )
}
