//! Shared pieces of the gemm tests: random problems, the f64 reference, tolerance tiers.

#![allow(dead_code)]

use flowssc_kernels::Isa;
use flowssc_kernels::gemm::{
    Activation, Epilogue, PackedWeights, Residual, WeightDtype, gemm, gemm_bf16,
};
use half::bf16;
use proptest::prelude::*;
use proptest::test_runner::TestRng;

/// Named tolerance tiers: the unit roundoff of the accumulation each dtype promises.
#[derive(Clone, Copy, Debug)]
pub enum Tolerance {
    /// f32 inputs, f32 accumulation.
    F32,
    /// f16 weights widened exactly to f32, f32 accumulation.
    F16Weights,
    /// bf16 x bf16 products accumulated in f32 (`vdpbf16ps` may round its pair sums its own
    /// way, so a few bits of slack).
    Bf16,
}

impl Tolerance {
    /// For a weight dtype.
    pub fn of(dtype: WeightDtype) -> Self {
        match dtype {
            WeightDtype::F32 => Tolerance::F32,
            WeightDtype::F16 => Tolerance::F16Weights,
            WeightDtype::Bf16 => Tolerance::Bf16,
        }
    }

    fn unit(self) -> f64 {
        match self {
            Tolerance::F32 | Tolerance::F16Weights => 2f64.powi(-24),
            Tolerance::Bf16 => 2f64.powi(-22),
        }
    }

    /// The allowed error of a K-long dot product whose terms, bias, scale, shift and residual
    /// have magnitude `mag` (a rigorous `(K + c) u` bound, c covering the epilogue's roundings).
    pub fn bound(self, k: usize, mag: f64) -> f64 {
        (k as f64 + 24.0) * self.unit() * mag
    }
}

/// Residual choice of a test problem.
#[derive(Clone, Copy, Debug)]
pub enum ResidualKind {
    None,
    Matrix,
    InPlace,
}

/// The epilogue options of a test problem.
#[derive(Clone, Copy, Debug)]
pub struct EpiSpec {
    pub bias: bool,
    pub act: Activation,
    pub scale: bool,
    pub shift: bool,
    pub residual: ResidualKind,
}

impl EpiSpec {
    pub const PLAIN: EpiSpec = EpiSpec {
        bias: false,
        act: Activation::None,
        scale: false,
        shift: false,
        residual: ResidualKind::None,
    };
}

pub fn epi_strategy() -> impl Strategy<Value = EpiSpec> {
    let act = prop_oneof![
        Just(Activation::None),
        Just(Activation::GeluTanh),
        Just(Activation::Silu),
        Just(Activation::Relu)
    ];
    let res = prop_oneof![
        Just(ResidualKind::None),
        Just(ResidualKind::Matrix),
        Just(ResidualKind::InPlace)
    ];
    (any::<bool>(), act, any::<bool>(), any::<bool>(), res).prop_map(
        |(bias, act, scale, shift, residual)| EpiSpec {
            bias,
            act,
            scale,
            shift,
            residual,
        },
    )
}

/// A random problem: inputs, strides and the epilogue's operands.
pub struct Problem {
    pub m: usize,
    pub k: usize,
    pub n: usize,
    pub lda: usize,
    pub ldc: usize,
    pub a: Vec<f32>,
    /// `[N, K]` (PyTorch layout).
    pub w: Vec<f32>,
    pub bias: Vec<f32>,
    pub scale: Vec<f32>,
    pub shift: Vec<f32>,
    pub res: Vec<f32>,
    /// Initial contents of C (the in-place residual, and the sentinel in the stride padding).
    pub c0: Vec<f32>,
    pub spec: EpiSpec,
}

fn uniform(rng: &mut TestRng, len: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..len).map(|_| rng.random_range(lo..hi)).collect()
}

impl Problem {
    pub fn new(
        seed: u64,
        (m, k, n): (usize, usize, usize),
        pad: (usize, usize),
        spec: EpiSpec,
    ) -> Self {
        let mut rng = TestRng::from_seed(
            proptest::test_runner::RngAlgorithm::ChaCha,
            &[seed.to_le_bytes(), [7; 8], [9; 8], [1; 8]].concat(),
        );
        let (lda, ldc) = (k + pad.0, n + pad.1);
        let rows = |ld: usize| if m == 0 { 0 } else { (m - 1) * ld + ld };
        Problem {
            m,
            k,
            n,
            lda,
            ldc,
            a: uniform(&mut rng, rows(lda), -1.0, 1.0),
            w: uniform(&mut rng, n * k, -1.0, 1.0),
            bias: uniform(&mut rng, n, -1.0, 1.0),
            scale: uniform(&mut rng, n, -2.0, 2.0),
            shift: uniform(&mut rng, n, -1.0, 1.0),
            res: uniform(&mut rng, rows(ldc), -1.0, 1.0),
            c0: uniform(&mut rng, rows(ldc), -1.0, 1.0),
            spec,
        }
    }

    pub fn epilogue(&self) -> Epilogue<'_> {
        let s = self.spec;
        Epilogue {
            bias: s.bias.then_some(&self.bias[..]),
            activation: s.act,
            scale: s.scale.then_some(&self.scale[..]),
            shift: s.shift.then_some(&self.shift[..]),
            residual: match s.residual {
                ResidualKind::None => Residual::None,
                ResidualKind::Matrix => Residual::Matrix {
                    data: &self.res,
                    ld: self.ldc,
                },
                ResidualKind::InPlace => Residual::InPlace,
            },
        }
    }

    pub fn pack(&self, dtype: WeightDtype) -> PackedWeights {
        PackedWeights::from_out_in(&self.w, self.n, self.k, dtype).unwrap()
    }

    /// Runs the kernel; `bf16_a` feeds A as bf16 (`gemm_bf16`).
    pub fn run(&self, isa: Isa, w: &PackedWeights, bf16_a: bool) -> Vec<f32> {
        let mut c = self.c0.clone();
        let epi = self.epilogue();
        if bf16_a {
            let a: Vec<bf16> = self.a.iter().map(|&v| bf16::from_f32(v)).collect();
            gemm_bf16(isa, self.m, &a, self.lda, w, &mut c, self.ldc, &epi).unwrap();
        } else {
            gemm(isa, self.m, &self.a, self.lda, w, &mut c, self.ldc, &epi).unwrap();
        }
        c
    }

    /// Checks `got` against the f64 reference evaluated on the inputs as the kernel sees them
    /// (A rounded to bf16 where it is, W as stored); stride padding must be untouched.
    pub fn check(&self, got: &[f32], w: &PackedWeights, a_rounded: bool, tol: Tolerance) {
        let s = self.spec;
        let a_at = |i: usize, kk: usize| {
            let v = self.a[i * self.lda + kk];
            f64::from(if a_rounded {
                bf16::from_f32(v).to_f32()
            } else {
                v
            })
        };
        assert_eq!(got.len(), self.c0.len());
        for i in 0..self.m {
            for j in 0..self.ldc {
                let idx = i * self.ldc + j;
                if j >= self.n {
                    assert_eq!(
                        got[idx].to_bits(),
                        self.c0[idx].to_bits(),
                        "padding ({i}, {j})"
                    );
                    continue;
                }
                let (mut acc, mut mag) = (0f64, 0f64);
                for kk in 0..self.k {
                    let term = a_at(i, kk) * f64::from(w.get(kk, j));
                    acc += term;
                    mag += term.abs();
                }
                let bias = if s.bias { f64::from(self.bias[j]) } else { 0.0 };
                let scale = if s.scale {
                    f64::from(self.scale[j])
                } else {
                    1.0
                };
                let shift = if s.shift {
                    f64::from(self.shift[j])
                } else {
                    0.0
                };
                let res = match s.residual {
                    ResidualKind::None => 0.0,
                    ResidualKind::Matrix => f64::from(self.res[idx]),
                    ResidualKind::InPlace => f64::from(self.c0[idx]),
                };
                let want = res + activate(s.act, acc + bias) * scale + shift;
                let mag = (mag + bias.abs() + 1.0) * scale.abs().max(1.0) + shift.abs() + res.abs();
                let err = (f64::from(got[idx]) - want).abs();
                assert!(
                    err <= tol.bound(self.k, mag),
                    "({i}, {j}) of {}x{}x{} {s:?}: got {} want {want} (err {err:e}, bound {:e})",
                    self.m,
                    self.k,
                    self.n,
                    got[idx],
                    tol.bound(self.k, mag)
                );
            }
        }
    }
}

/// The activations in f64, from their definitions.
pub fn activate(act: Activation, x: f64) -> f64 {
    match act {
        Activation::None => x,
        Activation::GeluTanh => {
            let c = (2.0 / std::f64::consts::PI).sqrt();
            0.5 * x * (1.0 + (c * (x + 0.044715 * x * x * x)).tanh())
        }
        Activation::Silu => x / (1.0 + (-x).exp()),
        Activation::Relu => x.max(0.0),
    }
}

pub const DTYPES: [WeightDtype; 3] = [WeightDtype::F32, WeightDtype::Bf16, WeightDtype::F16];

/// Runs one problem on every available path and every weight dtype (and bf16 A for bf16
/// weights), checking each against the reference.
pub fn check_all_paths(p: &Problem) {
    for dtype in DTYPES {
        let w = p.pack(dtype);
        let tol = Tolerance::of(dtype);
        for isa in Isa::available() {
            let rounded = dtype == WeightDtype::Bf16;
            p.check(&p.run(isa, &w, false), &w, rounded, tol);
            p.check(&p.run(isa, &w, true), &w, true, tol);
        }
    }
}
