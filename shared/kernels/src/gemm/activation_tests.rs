//! The epilogue activations of every path against their f64 definitions, over the whole f32
//! range the kernels can meet (including the exp clamp at |x| > 87).

use super::epilogue::{Activation, activate};
use crate::Isa;

const ACTS: [Activation; 4] = [
    Activation::None,
    Activation::GeluTanh,
    Activation::Silu,
    Activation::Relu,
];

fn reference(act: Activation, x: f64) -> f64 {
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

/// Inputs from -200 to 200, dense near zero, plus exact edge values.
fn inputs() -> Vec<f32> {
    let mut xs: Vec<f32> = (-20_000..=20_000).map(|i| i as f32 * 0.001).collect();
    xs.extend((-2000..=2000).map(|i| i as f32 * 0.1));
    xs.extend([
        0.0,
        -0.0,
        87.0,
        -87.0,
        88.5,
        -88.5,
        1e-30,
        -1e-30,
        f32::MAX,
        f32::MIN,
    ]);
    let pad = xs.len().next_multiple_of(16) - xs.len();
    xs.extend(std::iter::repeat_n(1.0, pad));
    xs
}

/// Relative error 2e-5 of the result (a few ulp of the exp, amplified by |u| in the sigmoid),
/// absolute 1e-7 near zero.
fn check(path: &str, act: Activation, xs: &[f32], got: &[f32]) {
    for (&x, &y) in xs.iter().zip(got) {
        let want = reference(act, f64::from(x));
        let err = (f64::from(y) - want).abs();
        let bound = 2e-5 * want.abs() + 1e-7;
        assert!(
            err <= bound || (want.is_infinite() && y.is_infinite()),
            "{path} {act:?}({x}) = {y}, want {want} (err {err:e})"
        );
    }
}

#[test]
fn scalar_activations_match_their_definitions() {
    let xs = inputs();
    for act in ACTS {
        let got: Vec<f32> = xs.iter().map(|&x| activate(act, x)).collect();
        check("scalar", act, &xs, &got);
    }
}

#[cfg(target_arch = "x86_64")]
#[test]
fn simd_activations_match_their_definitions() {
    use std::arch::x86_64::*;
    let xs = inputs();
    for act in ACTS {
        if Isa::Avx2.is_supported() {
            let mut got = vec![0f32; xs.len()];
            for (x, y) in xs.chunks_exact(8).zip(got.chunks_exact_mut(8)) {
                // SAFETY: AVX2 and FMA are supported (checked above); 8 lanes in and out.
                unsafe {
                    let v = super::avx2::activate(act, _mm256_loadu_ps(x.as_ptr()));
                    _mm256_storeu_ps(y.as_mut_ptr(), v);
                }
            }
            check("avx2", act, &xs, &got);
        }
        if Isa::Avx512.is_supported() {
            let mut got = vec![0f32; xs.len()];
            for (x, y) in xs.chunks_exact(16).zip(got.chunks_exact_mut(16)) {
                // SAFETY: AVX-512 F/DQ and FMA are supported (checked above); 16 lanes.
                unsafe {
                    let v = super::avx512::activate(act, _mm512_loadu_ps(x.as_ptr()));
                    _mm512_storeu_ps(y.as_mut_ptr(), v);
                }
            }
            check("avx512", act, &xs, &got);
        }
    }
}
