//! Scalar f64 references of the conv kernels, written from the definitions (PyTorch semantics),
//! plus the tolerance tiers the kernels are held to.

use flowssc_kernels::conv::{Activation, ConvSpec, ResidualAt};

/// A reference result: the exact value and the sum of absolute terms (the error scale).
pub struct Exact {
    pub value: Vec<f64>,
    pub abs_sum: Vec<f64>,
}

/// `bf16(x)` as f32 (round to nearest even).
pub fn round_bf16(x: f32) -> f32 {
    half::bf16::from_f32(x).to_f32()
}

/// Direct convolution, PyTorch `Conv3d` semantics, channels-last: `weights` `[Cout][Cin][k..]`.
pub fn conv(
    spec: &ConvSpec,
    weights: &[f32],
    bias: &[f32],
    input: &[f32],
    in_dims: [usize; 3],
) -> Exact {
    let out_dims = spec.output_dims(in_dims);
    let (cin, cout) = (spec.in_channels, spec.out_channels);
    let [k0, k1, k2] = spec.kernel;
    let positions: usize = out_dims.iter().product();
    let mut value = vec![0.0; positions * cout];
    let mut abs_sum = vec![0.0; positions * cout];
    for p in 0..positions {
        let o = [
            p / (out_dims[1] * out_dims[2]),
            (p / out_dims[2]) % out_dims[1],
            p % out_dims[2],
        ];
        for co in 0..cout {
            let mut sum = f64::from(bias[co]);
            let mut abs = f64::from(bias[co]).abs();
            for (t, kk) in (0..k0)
                .flat_map(|a| (0..k1).flat_map(move |b| (0..k2).map(move |c| [a, b, c])))
                .enumerate()
            {
                let i: [isize; 3] = std::array::from_fn(|a| {
                    (o[a] * spec.stride[a] + kk[a]) as isize - spec.padding[a] as isize
                });
                if (0..3).any(|a| i[a] < 0 || i[a] as usize >= in_dims[a]) {
                    continue;
                }
                let index =
                    (i[0] as usize * in_dims[1] + i[1] as usize) * in_dims[2] + i[2] as usize;
                for ci in 0..cin {
                    let term = f64::from(input[index * cin + ci])
                        * f64::from(weights[(co * cin + ci) * k0 * k1 * k2 + t]);
                    sum += term;
                    abs += term.abs();
                }
            }
            value[p * cout + co] = sum;
            abs_sum[p * cout + co] = abs;
        }
    }
    Exact { value, abs_sum }
}

/// Transposed convolution by its definition (scatter every input voxel through every kernel
/// offset, `out[i * s + k] += x[i] * w[k]`), kernel = stride = `factor`, no padding.
pub fn conv_transpose(
    cin: usize,
    cout: usize,
    factor: [usize; 3],
    weights: &[f32],
    bias: &[f32],
    input: &[f32],
    in_dims: [usize; 3],
) -> Exact {
    let out_dims: [usize; 3] = std::array::from_fn(|a| in_dims[a] * factor[a]);
    let positions: usize = out_dims.iter().product();
    let mut value = vec![0.0; positions * cout];
    let mut abs_sum = vec![0.0; positions * cout];
    for p in 0..positions {
        for co in 0..cout {
            value[p * cout + co] = f64::from(bias[co]);
            abs_sum[p * cout + co] = f64::from(bias[co]).abs();
        }
    }
    let children: usize = factor.iter().product();
    for x in 0..in_dims[0] {
        for y in 0..in_dims[1] {
            for z in 0..in_dims[2] {
                let i = (x * in_dims[1] + y) * in_dims[2] + z;
                for a in 0..factor[0] {
                    for b in 0..factor[1] {
                        for c in 0..factor[2] {
                            let o = ((x * factor[0] + a) * out_dims[1] + y * factor[1] + b)
                                * out_dims[2]
                                + z * factor[2]
                                + c;
                            let k = (a * factor[1] + b) * factor[2] + c;
                            for co in 0..cout {
                                for ci in 0..cin {
                                    let term = f64::from(input[i * cin + ci])
                                        * f64::from(weights[(ci * cout + co) * children + k]);
                                    value[o * cout + co] += term;
                                    abs_sum[o * cout + co] += term.abs();
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    Exact { value, abs_sum }
}

/// The activation in f64.
pub fn activate(act: Activation, x: f64) -> f64 {
    match act {
        Activation::None => x,
        Activation::Relu => x.max(0.0),
        Activation::Silu => x / (1.0 + (-x).exp()),
        Activation::GeluTanh => {
            let u = (2.0 / std::f64::consts::PI).sqrt() * (x + 0.044715 * x * x * x);
            0.5 * x * (1.0 + u.tanh())
        }
    }
}

/// Named tolerance tiers: relative to the sum of absolute terms of each output.
#[derive(Clone, Copy, Debug)]
pub enum Tier {
    /// f32 operands, f32 accumulation.
    F32,
    /// bf16-rounded operands (the reference sees the same rounding), f32 accumulation.
    Bf16,
}

impl Tier {
    fn relative(self) -> f64 {
        match self {
            Tier::F32 => 1e-5,
            Tier::Bf16 => 2e-5,
        }
    }
}

/// Checks `got` against the reference after the epilogue: `act(exact [+ residual]) [+ residual]`.
pub fn assert_close(
    what: &str,
    tier: Tier,
    got: &[f32],
    exact: &Exact,
    act: Activation,
    residual: Option<(&[f32], ResidualAt)>,
) {
    assert_eq!(got.len(), exact.value.len(), "{what}: output length");
    for (i, &g) in got.iter().enumerate() {
        let pre = exact.value[i];
        let res = residual.map_or(0.0, |(r, _)| f64::from(r[i]));
        let (want, scale) = match residual.map(|(_, at)| at) {
            None => (activate(act, pre), exact.abs_sum[i]),
            Some(ResidualAt::BeforeActivation) => {
                (activate(act, pre + res), exact.abs_sum[i] + res.abs())
            }
            Some(ResidualAt::AfterActivation) => {
                (activate(act, pre) + res, exact.abs_sum[i] + res.abs())
            }
        };
        let tol = 1.2 * tier.relative() * scale + 2e-6 * (1.0 + want.abs());
        let err = (f64::from(g) - want).abs();
        assert!(
            err <= tol,
            "{what}: output {i}: got {g}, want {want} (err {err:e} > tol {tol:e}, scale {scale})"
        );
    }
}
