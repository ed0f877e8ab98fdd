//! GELU (tanh), SiLU and softmax against f64 references on every dispatch path.

mod ops_common;

use flowssc_kernels::Isa;
use flowssc_kernels::ops::{OpsError, gelu_tanh_in_place, silu_in_place, softmax_rows};
use ops_common::{EDGE_LENS, Tol, assert_close, in_pool, pseudo_random};
use proptest::prelude::*;

fn gelu_ref(x: f64) -> f64 {
    let u = (2.0 / std::f64::consts::PI).sqrt() * (x + 0.044715 * x * x * x);
    0.5 * x * (1.0 + u.tanh())
}

fn silu_ref(x: f64) -> f64 {
    x / (1.0 + (-x).exp())
}

fn softmax_ref(x: &[f32], cols: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(x.len());
    for row in x.chunks(cols) {
        let max = row
            .iter()
            .map(|&v| f64::from(v))
            .fold(f64::NEG_INFINITY, f64::max);
        let e: Vec<f64> = row.iter().map(|&v| (f64::from(v) - max).exp()).collect();
        let sum: f64 = e.iter().sum();
        out.extend(e.iter().map(|v| v / sum));
    }
    out
}

fn check_elementwise(x: &[f32]) {
    for isa in Isa::available() {
        let mut g = x.to_vec();
        gelu_tanh_in_place(isa, &mut g).unwrap();
        let want: Vec<f64> = x.iter().map(|&v| gelu_ref(v.into())).collect();
        assert_close(&g, &want, Tol::Close, &format!("gelu {isa} n={}", x.len()));
        let mut s = x.to_vec();
        silu_in_place(isa, &mut s).unwrap();
        let want: Vec<f64> = x.iter().map(|&v| silu_ref(v.into())).collect();
        assert_close(&s, &want, Tol::Close, &format!("silu {isa} n={}", x.len()));
    }
}

proptest! {
    #[test]
    fn gelu_and_silu_match_reference(x in prop::collection::vec(-12.0f32..12.0, 0..200)) {
        check_elementwise(&x);
    }

    #[test]
    fn softmax_matches_reference(
        rows in 0usize..6,
        cols in 1usize..70,
        seed in any::<u64>(),
        spread in 0.1f32..40.0,
    ) {
        let x = pseudo_random(rows * cols, seed, -spread, spread);
        for isa in Isa::available() {
            let mut y = x.clone();
            softmax_rows(isa, &mut y, rows, cols).unwrap();
            assert_close(&y, &softmax_ref(&x, cols), Tol::Close, &format!("softmax {isa}"));
        }
    }
}

#[test]
fn elementwise_edge_lengths_and_extremes() {
    for &n in EDGE_LENS {
        check_elementwise(&pseudo_random(n, n as u64, -9.0, 9.0));
    }
    let extremes = [
        -100.0f32, -30.0, -0.0, 0.0, 1e-30, 30.0, 100.0, 3.0e38, -3.0e38,
    ];
    for isa in Isa::available() {
        let mut g = extremes.to_vec();
        gelu_tanh_in_place(isa, &mut g).unwrap();
        for (&x, &y) in extremes.iter().zip(&g) {
            let want = if x > 0.0 { x } else { 0.0 };
            assert!(
                (y - want).abs() <= 1e-6 * x.abs().max(1.0),
                "gelu {isa} {x} -> {y}"
            );
        }
        let mut s = [f32::NAN];
        silu_in_place(isa, &mut s).unwrap();
        assert!(s[0].is_nan(), "silu {isa} NaN must stay NaN");
    }
}

#[test]
fn softmax_edge_cases() {
    for isa in Isa::available() {
        for &cols in EDGE_LENS.iter().filter(|&&c| c > 0) {
            let x = pseudo_random(3 * cols, cols as u64, -5.0, 5.0);
            let mut y = x.clone();
            softmax_rows(isa, &mut y, 3, cols).unwrap();
            assert_close(
                &y,
                &softmax_ref(&x, cols),
                Tol::Close,
                &format!("softmax {isa} {cols}"),
            );
        }
        // Masked (-inf) logits get exactly 0; huge logits do not overflow.
        let mut y = vec![f32::NEG_INFINITY, 1e30, f32::NEG_INFINITY, 1e30, 0.0];
        softmax_rows(isa, &mut y, 1, 5).unwrap();
        assert_eq!(y, [0.0, 0.5, 0.0, 0.5, 0.0], "softmax {isa}");
        let mut empty: [f32; 0] = [];
        softmax_rows(isa, &mut empty, 0, 7).unwrap();
    }
}

#[test]
fn softmax_rejects_a_wrong_length() {
    let mut x = vec![0.0f32; 10];
    let err = softmax_rows(Isa::Scalar, &mut x, 3, 4).unwrap_err();
    assert_eq!(
        err,
        OpsError::Length {
            op: "softmax_rows",
            buffer: "x",
            expected: 12,
            found: 10
        }
    );
}

#[test]
fn one_and_two_threads_are_bit_identical() {
    let x = pseudo_random(300_001, 7, -8.0, 8.0);
    for isa in Isa::available() {
        let run = |threads| {
            in_pool(threads, || {
                let mut g = x.clone();
                gelu_tanh_in_place(isa, &mut g).unwrap();
                let mut s = x.clone();
                silu_in_place(isa, &mut s).unwrap();
                let mut m = x[..300_000].to_vec();
                softmax_rows(isa, &mut m, 3000, 100).unwrap();
                (g, s, m)
            })
        };
        let (a, b) = (run(1), run(2));
        assert!(
            a.0.iter()
                .zip(&b.0)
                .all(|(p, q)| p.to_bits() == q.to_bits()),
            "gelu {isa}"
        );
        assert!(
            a.1.iter()
                .zip(&b.1)
                .all(|(p, q)| p.to_bits() == q.to_bits()),
            "silu {isa}"
        );
        assert!(
            a.2.iter()
                .zip(&b.2)
                .all(|(p, q)| p.to_bits() == q.to_bits()),
            "softmax {isa}"
        );
    }
}
