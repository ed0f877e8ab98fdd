//! Provisional per-layer speed probe of the coarse predictor's conv layers on a shared, noisy
//! machine: every conv of the edge or paper coarse predictor at its real shape, on the kernels
//! alone (random weights, ReLU epilogues, the residuals where the model has them).
//!
//! `cargo run --release -p flowssc-kernels --example conv_layers -- edge|paper [f32|bf16|both]
//! [THREADS] [ROUNDS]` (defaults: both dtypes, 1 thread, 3 rounds). Each round measures the
//! dtype's register-only peak, then every layer once; a layer's figure is its best on-CPU time
//! over the rounds (1 thread: the calling thread's `CLOCK_THREAD_CPUTIME_ID`; more: the
//! process's CPU time over the thread count) and its ratio to the best peak of the same run.
//! `head-per-child` is the former head (one `ArgmaxHead` per child offset, then a scatter),
//! kept for before/after comparisons in the same process.

use std::hint::black_box;

use flowssc_kernels::Isa;
use flowssc_kernels::bench::PeakKind;
use flowssc_kernels::bench::probe::{cpu_ns, pool_peak, values};
use flowssc_kernels::conv::{
    Activation, ArgmaxHead, Conv, ConvSpec, ConvTranspose, ConvWorkspace, Residual, ResidualAt,
    TransposedArgmaxHead, WeightDtype,
};

/// One coarse predictor's shapes.
struct Coarse {
    image: [usize; 2],
    backbone: [usize; 4],
    lift_dim: usize,
    grid: [usize; 3],
    unet: [usize; 2],
    factor: usize,
}

const EDGE: Coarse = Coarse {
    image: [185, 610],
    backbone: [16, 32, 64, 128],
    lift_dim: 32,
    grid: [64, 64, 8],
    unet: [32, 64],
    factor: 4,
};

const PAPER: Coarse = Coarse {
    image: [370, 1220],
    backbone: [32, 64, 128, 256],
    lift_dim: 64,
    grid: [128, 128, 16],
    unet: [64, 128],
    factor: 2,
};

const CLASSES: usize = 20;

/// A layer ready to run: its name, FLOPs and a closure over its buffers.
struct Layer {
    name: String,
    flops: f64,
    run: Box<dyn FnMut()>,
    best_ns: f64,
}

fn main() {
    let mut args = std::env::args().skip(1);
    let coarse = match args.next().as_deref() {
        Some("paper") => PAPER,
        Some("edge") | None => EDGE,
        Some(other) => panic!("`edge` or `paper`, not {other}"),
    };
    let dtypes = match args.next().as_deref() {
        Some("f32") => vec![WeightDtype::F32],
        Some("bf16") => vec![WeightDtype::Bf16],
        _ => vec![WeightDtype::F32, WeightDtype::Bf16],
    };
    let threads: usize = args.next().map_or(1, |t| t.parse().expect("THREADS"));
    let rounds: usize = args.next().map_or(3, |r| r.parse().expect("ROUNDS"));
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build();
    pool.expect("pool").install(|| {
        for dtype in dtypes {
            probe(&coarse, dtype, threads, rounds);
        }
    });
}

fn probe(coarse: &Coarse, dtype: WeightDtype, threads: usize, rounds: usize) {
    let mut layers = layers(coarse, dtype);
    for layer in &mut layers {
        (layer.run)(); // warm-up: workspaces, page faults
        layer.best_ns = f64::INFINITY;
    }
    let dot = dtype == WeightDtype::Bf16;
    let mut peak = 0.0_f64;
    for _ in 0..rounds {
        let kind = if dot {
            PeakKind::Bf16Dot
        } else {
            PeakKind::F32Fma
        };
        peak = peak.max(pool_peak(kind, 4_000_000, 3).cpu);
        for layer in &mut layers {
            let t = cpu_ns();
            (layer.run)();
            layer.best_ns = layer.best_ns.min(cpu_ns() - t);
        }
    }
    println!(
        "isa {} {dtype:?} threads {threads}: peak {peak:.1} GFLOP/s (on-CPU)",
        Isa::active().name()
    );
    let (mut total_ns, mut total_flops) = (0.0, 0.0);
    for layer in &layers {
        let rate = layer.flops / layer.best_ns;
        println!(
            "  {:<18} {:8.2} ms {:7.3} GFLOP {:6.1} GFLOP/s ({:.3})",
            layer.name,
            layer.best_ns / 1e6,
            layer.flops / 1e9,
            rate,
            rate / peak
        );
        if layer.name != "head-per-child" {
            total_ns += layer.best_ns;
            total_flops += layer.flops;
        }
    }
    let rate = total_flops / total_ns;
    println!(
        "  {:<18} {:8.2} ms {:7.3} GFLOP {:6.1} GFLOP/s ({:.3})",
        "total (new head)",
        total_ns / 1e6,
        total_flops / 1e9,
        rate,
        rate / peak
    );
}

/// Every conv layer of the coarse predictor, in model order.
fn layers(c: &Coarse, dtype: WeightDtype) -> Vec<Layer> {
    let mut out = Vec::new();
    let [h, w] = c.image;
    let conv2 =
        |cin, cout, k: usize, s| ConvSpec::conv2d(cin, cout, [k, k], [s, s], [k / 2, k / 2]);
    let stem = conv2(3, c.backbone[0], 3, 2);
    out.push(conv_layer("stem".into(), stem, [1, h, w], dtype, false));
    let mut dims = stem.output_dims([1, h, w]);
    let mut ch = c.backbone[0];
    for (l, &cl) in c.backbone.iter().enumerate() {
        if l > 0 {
            out.push(conv_layer(
                format!("L{l}.down"),
                conv2(ch, cl, 3, 2),
                dims,
                dtype,
                false,
            ));
            dims = conv2(ch, cl, 3, 2).output_dims(dims);
        }
        ch = cl;
        out.push(conv_layer(
            format!("L{l}.conv1"),
            conv2(cl, cl, 3, 1),
            dims,
            dtype,
            false,
        ));
        out.push(conv_layer(
            format!("L{l}.conv2+res"),
            conv2(cl, cl, 3, 1),
            dims,
            dtype,
            true,
        ));
        out.push(conv_layer(
            format!("L{l}.lateral"),
            conv2(cl, c.lift_dim, 1, 1),
            dims,
            dtype,
            false,
        ));
    }
    let conv3 = |cin, cout, s| ConvSpec::conv3d(cin, cout, [3; 3], [s; 3], [1; 3]);
    let [u0, u1] = c.unet;
    out.push(conv_layer(
        "enc0".into(),
        conv3(c.lift_dim, u0, 1),
        c.grid,
        dtype,
        false,
    ));
    out.push(conv_layer(
        "down".into(),
        conv3(u0, u1, 2),
        c.grid,
        dtype,
        false,
    ));
    let half = conv3(u0, u1, 2).output_dims(c.grid);
    out.push(conv_layer(
        "enc1".into(),
        conv3(u1, u1, 1),
        half,
        dtype,
        false,
    ));
    out.push(up_layer(u1, u0, half, dtype));
    out.push(conv_layer(
        "dec0".into(),
        conv3(u0, u0, 1),
        c.grid,
        dtype,
        false,
    ));
    out.push(head_layer(u0, c.factor, c.grid, dtype));
    out.push(head_per_child_layer(u0, c.factor, c.grid, dtype));
    out
}

fn conv_layer(
    name: String,
    spec: ConvSpec,
    dims: [usize; 3],
    dtype: WeightDtype,
    res: bool,
) -> Layer {
    let weights = values(spec.out_channels * spec.in_channels * spec.taps(), 1);
    let bias = values(spec.out_channels, 2);
    let conv = Conv::new(spec, &weights, Some(&bias), Activation::Relu, dtype).expect("spec");
    let input = values(dims.iter().product::<usize>() * spec.in_channels, 3);
    let out_dims = conv.output_dims(dims);
    let out_len = out_dims.iter().product::<usize>() * spec.out_channels;
    let residual = values(out_len, 4);
    let mut output = vec![0.0; out_len];
    let mut ws = ConvWorkspace::new();
    let flops = 2.0 * (out_len * spec.in_channels * spec.taps()) as f64;
    let isa = Isa::active();
    Layer {
        name,
        flops,
        best_ns: 0.0,
        run: Box::new(move || {
            let r = res.then_some(Residual {
                data: &residual,
                at: ResidualAt::BeforeActivation,
            });
            conv.forward(isa, &input, dims, r, &mut output, &mut ws)
                .expect("shapes");
            black_box(&output);
        }),
    }
}

fn up_layer(cin: usize, cout: usize, dims: [usize; 3], dtype: WeightDtype) -> Layer {
    let up = ConvTranspose::new(
        cin,
        cout,
        [2; 3],
        &values(cin * cout * 8, 5),
        None,
        Activation::Relu,
        dtype,
    )
    .expect("spec");
    let input = values(dims.iter().product::<usize>() * cin, 6);
    let out_len = dims.iter().product::<usize>() * 8 * cout;
    let residual = values(out_len, 7);
    let mut output = vec![0.0; out_len];
    let mut ws = ConvWorkspace::new();
    let isa = Isa::active();
    Layer {
        name: "up+skip".into(),
        flops: 2.0 * (out_len * cin) as f64,
        best_ns: 0.0,
        run: Box::new(move || {
            let r = Residual {
                data: &residual,
                at: ResidualAt::AfterActivation,
            };
            up.forward(isa, &input, dims, Some(r), &mut output, &mut ws)
                .expect("shapes");
            black_box(&output);
        }),
    }
}

fn head_layer(channels: usize, f: usize, dims: [usize; 3], dtype: WeightDtype) -> Layer {
    let children = f * f * f;
    let weights = values(channels * CLASSES * children, 8);
    let head = TransposedArgmaxHead::new(
        channels,
        CLASSES,
        [f; 3],
        &weights,
        Some(&values(CLASSES, 9)),
        dtype,
    )
    .expect("spec");
    let voxels: usize = dims.iter().product();
    let features = values(voxels * channels, 10);
    let mut labels = vec![0_u8; voxels * children];
    let mut ws = ConvWorkspace::new();
    let isa = Isa::active();
    Layer {
        name: "head".into(),
        flops: 2.0 * (voxels * children * channels * CLASSES) as f64,
        best_ns: 0.0,
        run: Box::new(move || {
            head.forward(isa, &features, dims, &mut labels, &mut ws)
                .expect("shapes");
            black_box(&labels);
        }),
    }
}

/// The former head: one fused 1x1 + argmax head per child offset, then a scatter.
fn head_per_child_layer(channels: usize, f: usize, dims: [usize; 3], dtype: WeightDtype) -> Layer {
    let children = f * f * f;
    let heads: Vec<ArgmaxHead> = (0..children)
        .map(|_| {
            ArgmaxHead::new(
                channels,
                CLASSES,
                &values(CLASSES * channels, 8),
                Some(&values(CLASSES, 9)),
                dtype,
            )
            .expect("spec")
        })
        .collect();
    let voxels: usize = dims.iter().product();
    let features = values(voxels * channels, 10);
    let mut labels = vec![0_u8; voxels * children];
    let mut tap = vec![0_u8; voxels];
    let mut ws = ConvWorkspace::new();
    let isa = Isa::active();
    let [_, y, z] = dims;
    let (gy, gz) = (y * f, z * f);
    Layer {
        name: "head-per-child".into(),
        flops: 2.0 * (voxels * children * channels * CLASSES) as f64,
        best_ns: 0.0,
        run: Box::new(move || {
            for (t, head) in heads.iter().enumerate() {
                let (dx, dy, dz) = (t / (f * f), (t / f) % f, t % f);
                head.forward(isa, &features, &mut tap, None, &mut ws)
                    .expect("shapes");
                for (v, &label) in tap.iter().enumerate() {
                    let (i, j, k) = (v / (y * z), (v / z) % y, v % z);
                    labels[((i * f + dx) * gy + (j * f + dy)) * gz + (k * f + dz)] = label;
                }
            }
            black_box(&labels);
        }),
    }
}
