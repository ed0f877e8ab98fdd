//! LayerNorm (plain, affine, AdaLN modulate) against an f64 two-pass reference on every path.

mod ops_common;

use flowssc_kernels::Isa;
use flowssc_kernels::ops::{
    LAYER_NORM_BF16_MAX_DIM, LnAffine, OpsError, f32_to_bf16, layer_norm, layer_norm_bf16,
};
use half::bf16;
use ops_common::{EDGE_LENS, Tol, assert_close, in_pool, pseudo_random};
use proptest::prelude::*;

/// Which post-normalisation step a test applies (0 none, 1 affine, 2 modulate).
fn affine_of<'a>(kind: u8, a: &'a [f32], b: &'a [f32]) -> LnAffine<'a> {
    match kind {
        0 => LnAffine::None,
        1 => LnAffine::Affine { gamma: a, beta: b },
        _ => LnAffine::Modulate { scale: a, shift: b },
    }
}

fn reference(x: &[f32], dim: usize, eps: f32, kind: u8, a: &[f32], b: &[f32]) -> Vec<f64> {
    let mut out = Vec::with_capacity(x.len());
    for row in x.chunks(dim.max(1)) {
        let n = dim as f64;
        let mean = row.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = row
            .iter()
            .map(|&v| (f64::from(v) - mean).powi(2))
            .sum::<f64>()
            / n;
        let rstd = 1.0 / (var + f64::from(eps)).sqrt();
        for (d, &v) in row.iter().enumerate() {
            let y = (f64::from(v) - mean) * rstd;
            let (a, b) = (f64::from(a[d]), f64::from(b[d]));
            out.push(match kind {
                0 => y,
                1 => y * a + b,
                _ => y * (1.0 + a) + b,
            });
        }
    }
    out
}

fn check(rows: usize, dim: usize, seed: u64, offset: f32, spread: f32, kind: u8) {
    let x: Vec<f32> = pseudo_random(rows * dim, seed, -spread, spread)
        .into_iter()
        .map(|v| v + offset)
        .collect();
    let a = pseudo_random(dim, seed ^ 1, -1.5, 1.5);
    let b = pseudo_random(dim, seed ^ 2, -1.5, 1.5);
    let want = reference(&x, dim, 1e-6, kind, &a, &b);
    for isa in Isa::available() {
        let mut y = vec![f32::NAN; rows * dim];
        layer_norm(isa, &x, &mut y, rows, dim, 1e-6, affine_of(kind, &a, &b)).unwrap();
        let what = format!("layer_norm {isa} rows={rows} dim={dim} kind={kind} offset={offset}");
        assert_close(&y, &want, Tol::Approx, &what);
    }
}

proptest! {
    #[test]
    fn layer_norm_matches_reference(
        rows in 0usize..5,
        dim in 1usize..300,
        seed in any::<u64>(),
        offset in -20.0f32..20.0,
        spread in 0.05f32..10.0,
        kind in 0u8..3,
    ) {
        check(rows, dim, seed, offset, spread, kind);
    }
}

#[test]
fn layer_norm_edge_widths_and_model_width() {
    for &dim in EDGE_LENS.iter().chain(&[768, 1152]) {
        for kind in 0..3 {
            check(3, dim, dim as u64, 0.5, 3.0, kind);
        }
    }
    // A large mean against a small spread: the two-pass variance stays accurate.
    check(2, 768, 9, 1000.0, 1.0, 0);
}

#[test]
fn constant_row_normalises_to_zero() {
    for isa in Isa::available() {
        let x = vec![3.25f32; 17];
        let mut y = vec![1.0f32; 17];
        layer_norm(isa, &x, &mut y, 1, 17, 1e-6, LnAffine::None).unwrap();
        assert!(y.iter().all(|&v| v == 0.0), "{isa}: {y:?}");
    }
}

#[test]
fn bad_lengths_are_named() {
    let x = vec![0.0f32; 12];
    let mut y = vec![0.0f32; 12];
    let short = vec![0.0f32; 3];
    let err = layer_norm(
        Isa::Scalar,
        &x,
        &mut y,
        3,
        4,
        1e-6,
        LnAffine::Modulate {
            scale: &short,
            shift: &short,
        },
    )
    .unwrap_err();
    assert_eq!(
        err,
        OpsError::Length {
            op: "layer_norm",
            buffer: "scale",
            expected: 4,
            found: 3
        }
    );
    let err = layer_norm(Isa::Scalar, &x, &mut y, 2, 4, 1e-6, LnAffine::None).unwrap_err();
    assert!(matches!(
        err,
        OpsError::Length {
            buffer: "x",
            expected: 8,
            found: 12,
            ..
        }
    ));
}

#[test]
fn one_and_two_threads_are_bit_identical() {
    let (rows, dim) = (1000, 768);
    let x = pseudo_random(rows * dim, 3, -4.0, 4.0);
    let scale = pseudo_random(dim, 4, -1.0, 1.0);
    let shift = pseudo_random(dim, 5, -1.0, 1.0);
    for isa in Isa::available() {
        let run = |threads| {
            in_pool(threads, || {
                let mut y = vec![0.0f32; rows * dim];
                let affine = LnAffine::Modulate {
                    scale: &scale,
                    shift: &shift,
                };
                layer_norm(isa, &x, &mut y, rows, dim, 1e-6, affine).unwrap();
                y
            })
        };
        let (a, b) = (run(1), run(2));
        assert!(
            a.iter().zip(&b).all(|(p, q)| p.to_bits() == q.to_bits()),
            "{isa}"
        );
    }
}

proptest! {
    #[test]
    fn bf16_output_is_the_rounded_f32_output(
        rows in 0usize..4,
        dim in 1usize..200,
        seed in any::<u64>(),
        kind in 0u8..3,
    ) {
        let x = pseudo_random(rows * dim, seed, -3.0, 3.0);
        let a = pseudo_random(dim, seed ^ 1, -1.5, 1.5);
        let b = pseudo_random(dim, seed ^ 2, -1.5, 1.5);
        for isa in Isa::available() {
            let mut y = vec![0.0f32; rows * dim];
            layer_norm(isa, &x, &mut y, rows, dim, 1e-6, affine_of(kind, &a, &b)).unwrap();
            let mut h = vec![bf16::ZERO; rows * dim];
            layer_norm_bf16(isa, &x, &mut h, rows, dim, 1e-6, affine_of(kind, &a, &b)).unwrap();
            let want: Vec<bf16> = y.iter().map(|&v| bf16::from_f32(v)).collect();
            prop_assert_eq!(&h, &want, "{} rows={} dim={}", isa, rows, dim);
        }
    }

    #[test]
    fn f32_to_bf16_rounds_to_nearest_even_on_every_path(
        bits in prop::collection::vec(any::<u32>(), 0..70),
    ) {
        // Normal and zero values only (vcvtneps2bf16 treats denormals as zero).
        let src: Vec<f32> = bits
            .iter()
            .map(|&b| f32::from_bits(b))
            .map(|v| if v.is_finite() && (v == 0.0 || v.is_normal()) { v } else { 1.5 })
            .collect();
        let want: Vec<bf16> = src.iter().map(|&v| bf16::from_f32(v)).collect();
        for isa in Isa::available() {
            let mut got = vec![bf16::ZERO; src.len()];
            f32_to_bf16(isa, &src, &mut got).unwrap();
            prop_assert_eq!(&got, &want, "{}", isa);
        }
    }
}

#[test]
fn bf16_rejects_rows_wider_than_its_staging_buffer() {
    let dim = LAYER_NORM_BF16_MAX_DIM + 1;
    let x = vec![0.0f32; dim];
    let mut h = vec![bf16::ZERO; dim];
    let err = layer_norm_bf16(Isa::Scalar, &x, &mut h, 1, dim, 1e-6, LnAffine::None).unwrap_err();
    assert!(matches!(err, OpsError::Dimension { dim: "dim", .. }));
}
