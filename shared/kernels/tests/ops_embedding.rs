//! Timestep and Fourier embeddings against direct f64 evaluations and the documented layouts.

mod ops_common;

use flowssc_kernels::ops::{OpsError, fourier_embed, fourier_embed_dim, timestep_embedding};
use ops_common::{Tol, assert_close, in_pool, pseudo_random};
use proptest::prelude::*;

fn timestep_ref(ts: &[f32], dim: usize, max_period: f64) -> Vec<f64> {
    let half = dim / 2;
    let mut out = Vec::new();
    for &t in ts {
        let args: Vec<f64> = (0..half)
            .map(|i| f64::from(t) * max_period.powf(-(i as f64) / half as f64))
            .collect();
        out.extend(args.iter().map(|a| a.cos()));
        out.extend(args.iter().map(|a| a.sin()));
        if dim % 2 == 1 {
            out.push(0.0);
        }
    }
    out
}

fn fourier_ref(points: &[f32], dims: usize, k: usize) -> Vec<f64> {
    let mut out = Vec::new();
    for p in points.chunks(dims) {
        let args: Vec<f64> = p
            .iter()
            .flat_map(|&x| {
                (0..k).map(move |j| f64::from(x) * std::f64::consts::PI * 2f64.powi(j as i32))
            })
            .collect();
        out.extend(args.iter().map(|a| a.sin()));
        out.extend(args.iter().map(|a| a.cos()));
        out.extend(p.iter().map(|&x| f64::from(x)));
    }
    out
}

proptest! {
    #[test]
    fn timestep_embedding_matches_reference(
        ts in prop::collection::vec(0.0f32..1000.0, 0..6),
        dim in 0usize..300,
    ) {
        let mut out = vec![f32::NAN; ts.len() * dim];
        timestep_embedding(&ts, dim, 10_000.0, &mut out).unwrap();
        assert_close(&out, &timestep_ref(&ts, dim, 10_000.0), Tol::Close, "timestep");
    }

    #[test]
    fn fourier_embed_matches_reference(
        dims in 1usize..4,
        k in 0usize..20,
        n in 0usize..30,
        seed in any::<u64>(),
    ) {
        let points = pseudo_random(n * dims, seed, -1.0, 1.0);
        let mut out = vec![f32::NAN; n * fourier_embed_dim(dims, k)];
        fourier_embed(&points, dims, k, &mut out).unwrap();
        assert_close(&out, &fourier_ref(&points, dims, k), Tol::Close, "fourier");
    }
}

#[test]
fn point_embed_layout_is_sin_block_cos_block_then_xyz() {
    // 3DShape2VecSet PointEmbed: 8 frequencies per axis, 51 values per point.
    assert_eq!(fourier_embed_dim(3, 8), 51);
    let mut out = vec![0.0f32; 51];
    fourier_embed(&[0.5, 0.25, -1.0], 3, 8, &mut out).unwrap();
    let close = |i: usize, want: f32| assert!((out[i] - want).abs() < 1e-6, "[{i}] = {}", out[i]);
    close(0, 1.0); // sin(0.5 pi)
    close(1, 0.0); // sin(0.5 * 2 pi)
    close(8, std::f32::consts::FRAC_1_SQRT_2); // sin(0.25 pi): y block starts at 8
    close(9, 1.0); // sin(0.25 * 2 pi)
    close(16, 0.0); // sin(-pi): z block starts at 16
    close(24, 0.0); // cos(0.5 pi): cos block starts at 24
    close(25, -1.0); // cos(pi)
    close(40, -1.0); // cos(-pi)
    close(48, 0.5); // x
    close(49, 0.25); // y
    close(50, -1.0); // z
}

#[test]
fn timestep_layout_is_cos_then_sin() {
    let mut out = vec![0.0f32; 5];
    timestep_embedding(&[0.0], 5, 10_000.0, &mut out).unwrap();
    assert_eq!(out, [1.0, 1.0, 0.0, 0.0, 0.0]);
}

#[test]
fn bad_shapes_are_rejected() {
    let mut out = vec![0.0f32; 10];
    let err = fourier_embed(&[0.0; 4], 3, 2, &mut out).unwrap_err();
    assert!(matches!(
        err,
        OpsError::Dimension {
            dim: "points.len()",
            found: 4,
            ..
        }
    ));
    let err = fourier_embed(&[0.0; 3], 3, 2, &mut out).unwrap_err();
    assert!(matches!(
        err,
        OpsError::Length {
            expected: 15,
            found: 10,
            ..
        }
    ));
    let err = timestep_embedding(&[1.0, 2.0], 4, 10_000.0, &mut out).unwrap_err();
    assert!(matches!(
        err,
        OpsError::Length {
            expected: 8,
            found: 10,
            ..
        }
    ));
}

#[test]
fn one_and_two_threads_are_bit_identical() {
    let points = pseudo_random(3 * 5000, 5, -1.0, 1.0);
    let run = |threads| {
        in_pool(threads, || {
            let mut out = vec![0.0f32; 5000 * 51];
            fourier_embed(&points, 3, 8, &mut out).unwrap();
            out
        })
    };
    assert_eq!(run(1), run(2));
}
