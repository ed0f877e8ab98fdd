//! Bilinear plane / triplane sampling against an f64 transcription of PyTorch's `grid_sample`
//! (bilinear, `padding_mode="border"`, `align_corners=False`) on every dispatch path.

mod ops_common;

use flowssc_kernels::Isa;
use flowssc_kernels::ops::{
    OpsError, Plane, Triplane, sample_plane_add, sample_triplane, sample_triplane_grid,
    triplane_grid_scratch_len,
};
use ops_common::{Tol, assert_close, in_pool, pseudo_random};
use proptest::prelude::*;

/// f64 `grid_sample` of a `rows x cols x c` plane at normalised `(row, col)`, written the way
/// PyTorch's CPU kernel does it: unnormalise, clip to the border, weights from the four corners.
fn grid_sample_ref(data: &[f32], rows: usize, cols: usize, c: usize, u: f32, v: f32) -> Vec<f64> {
    let unnorm = |x: f32, size: usize| {
        let p = ((f64::from(x) + 1.0) * size as f64 - 1.0) / 2.0;
        p.clamp(0.0, (size - 1) as f64)
    };
    let (iy, ix) = (unnorm(u, rows), unnorm(v, cols));
    let (iy_n, ix_w) = (iy.floor(), ix.floor());
    let (iy_s, ix_e) = (iy_n + 1.0, ix_w + 1.0);
    let corners = [
        (iy_n, ix_w, (ix_e - ix) * (iy_s - iy)),
        (iy_n, ix_e, (ix - ix_w) * (iy_s - iy)),
        (iy_s, ix_w, (ix_e - ix) * (iy - iy_n)),
        (iy_s, ix_e, (ix - ix_w) * (iy - iy_n)),
    ];
    let mut out = vec![0.0f64; c];
    for (y, x, w) in corners {
        // Out-of-range corners (only ever with weight 0 after clipping) contribute nothing.
        if y < rows as f64 && x < cols as f64 {
            let base = (y as usize * cols + x as usize) * c;
            for (o, &val) in out.iter_mut().zip(&data[base..base + c]) {
                *o += w * f64::from(val);
            }
        }
    }
    out
}

proptest! {
    #[test]
    fn plane_sampling_matches_grid_sample(
        rows in 1usize..9,
        cols in 1usize..9,
        c in 1usize..40,
        n in 0usize..40,
        seed in any::<u64>(),
        accumulate in any::<bool>(),
    ) {
        let data = pseudo_random(rows * cols * c, seed, -1.0, 1.0);
        // Coordinates reach beyond [-1, 1] to exercise the border clamp.
        let coords = pseudo_random(2 * n, seed ^ 7, -1.3, 1.3);
        let init = pseudo_random(n * c, seed ^ 9, -1.0, 1.0);
        let plane = Plane::new(&data, rows, cols, c).unwrap();
        let mut want = Vec::new();
        for (p, uv) in coords.chunks(2).enumerate() {
            let s = grid_sample_ref(&data, rows, cols, c, uv[0], uv[1]);
            let base = if accumulate { &init[p * c..(p + 1) * c] } else { &[][..] };
            want.extend(s.iter().enumerate().map(|(i, v)| v + base.get(i).map_or(0.0, |&b| f64::from(b))));
        }
        for isa in Isa::available() {
            let mut out = if accumulate { init.clone() } else { vec![f32::NAN; n * c] };
            sample_plane_add(isa, &plane, &coords, &mut out, accumulate).unwrap();
            assert_close(&out, &want, Tol::Close, &format!("plane {isa} {rows}x{cols}x{c}"));
        }
    }

    #[test]
    fn triplane_is_the_sum_of_three_plane_samples(
        x in 1usize..7, y in 1usize..7, z in 1usize..5,
        c in 1usize..35,
        n in 0usize..30,
        seed in any::<u64>(),
    ) {
        let xy = pseudo_random(x * y * c, seed, -1.0, 1.0);
        let xz = pseudo_random(x * z * c, seed ^ 1, -1.0, 1.0);
        let yz = pseudo_random(y * z * c, seed ^ 2, -1.0, 1.0);
        let points = pseudo_random(3 * n, seed ^ 3, -1.1, 1.1);
        let planes = Triplane::new(
            Plane::new(&xy, x, y, c).unwrap(),
            Plane::new(&xz, x, z, c).unwrap(),
            Plane::new(&yz, y, z, c).unwrap(),
        ).unwrap();
        let mut want = Vec::new();
        for p in points.chunks(3) {
            let a = grid_sample_ref(&xy, x, y, c, p[0], p[1]);
            let b = grid_sample_ref(&xz, x, z, c, p[0], p[2]);
            let d = grid_sample_ref(&yz, y, z, c, p[1], p[2]);
            want.extend((0..c).map(|i| a[i] + b[i] + d[i]));
        }
        for isa in Isa::available() {
            let mut out = vec![f32::NAN; n * c];
            sample_triplane(isa, &planes, &points, &mut out).unwrap();
            assert_close(&out, &want, Tol::Close, &format!("triplane {isa} c={c}"));
        }
    }
}

#[test]
fn convention_golden_values() {
    // A 2 x 2 single-channel plane [[0, 1], [2, 3]].
    let data = [0.0f32, 1.0, 2.0, 3.0];
    let plane = Plane::new(&data, 2, 2, 1).unwrap();
    let cases: [([f32; 2], f32); 6] = [
        ([0.0, 0.0], 1.5),   // centre of the plane: mean of the four cells
        ([-0.5, -0.5], 0.0), // centre of cell (0, 0) (half-pixel centres)
        ([0.5, 0.5], 3.0),   // centre of cell (1, 1)
        ([-1.0, -1.0], 0.0), // outer corner: border clamp to cell (0, 0)
        ([-5.0, 0.5], 1.0),  // far outside on the row axis: clamped to row 0
        ([0.5, 0.0], 2.5),   // row 1, halfway between its two columns
    ];
    for isa in Isa::available() {
        for (uv, want) in cases {
            let mut out = [f32::NAN];
            sample_plane_add(isa, &plane, &uv, &mut out, false).unwrap();
            assert_eq!(out[0], want, "{isa} at {uv:?}");
        }
        let mut out = [f32::NAN];
        sample_plane_add(isa, &plane, &[f32::NAN, f32::NAN], &mut out, false).unwrap();
        assert_eq!(out[0], 0.0, "{isa}: NaN coordinates land on cell 0");
    }
}

#[test]
fn bad_shapes_are_rejected() {
    let data = vec![0.0f32; 12];
    assert!(matches!(
        Plane::new(&data, 2, 2, 4),
        Err(OpsError::Length {
            buffer: "data",
            expected: 16,
            found: 12,
            ..
        })
    ));
    assert!(matches!(
        Plane::new(&[], 0, 2, 4),
        Err(OpsError::Dimension { dim: "rows", .. })
    ));
    let a = Plane::new(&data, 2, 2, 3).unwrap();
    let b = Plane::new(&data, 3, 2, 2).unwrap();
    assert!(Triplane::new(a, a, b).is_err());
    let mut out = vec![0.0f32; 3];
    let err = sample_plane_add(Isa::Scalar, &a, &[0.0; 3], &mut out, false).unwrap_err();
    assert!(matches!(
        err,
        OpsError::Dimension {
            dim: "coords.len()",
            found: 3,
            ..
        }
    ));
    let err = sample_plane_add(Isa::Scalar, &a, &[0.0; 4], &mut out, false).unwrap_err();
    assert!(matches!(
        err,
        OpsError::Length {
            buffer: "out",
            expected: 6,
            found: 3,
            ..
        }
    ));
}

#[test]
fn one_and_two_threads_are_bit_identical_at_model_channels() {
    let c = 64;
    let xy = pseudo_random(32 * 32 * c, 1, -1.0, 1.0);
    let xz = pseudo_random(32 * 4 * c, 2, -1.0, 1.0);
    let yz = pseudo_random(32 * 4 * c, 3, -1.0, 1.0);
    let planes = Triplane::new(
        Plane::new(&xy, 32, 32, c).unwrap(),
        Plane::new(&xz, 32, 4, c).unwrap(),
        Plane::new(&yz, 32, 4, c).unwrap(),
    )
    .unwrap();
    let n = 10_001;
    let points = pseudo_random(3 * n, 4, -1.0, 1.0);
    for isa in Isa::available() {
        let run = |threads| {
            in_pool(threads, || {
                let mut out = vec![0.0f32; n * c];
                sample_triplane(isa, &planes, &points, &mut out).unwrap();
                out
            })
        };
        let (a, b) = (run(1), run(2));
        assert!(
            a.iter().zip(&b).all(|(p, q)| p.to_bits() == q.to_bits()),
            "{isa}"
        );
    }
}

#[test]
fn unrolled_channel_counts_match_grid_sample() {
    // 16, 32 and 64 channels take the unrolled AVX-512 kernel; 48 and 80 the generic blend.
    for c in [16usize, 32, 48, 64, 80] {
        let (x, y, z) = (9, 7, 5);
        let xy = pseudo_random(x * y * c, 1, -1.0, 1.0);
        let xz = pseudo_random(x * z * c, 2, -1.0, 1.0);
        let yz = pseudo_random(y * z * c, 3, -1.0, 1.0);
        let planes = Triplane::new(
            Plane::new(&xy, x, y, c).unwrap(),
            Plane::new(&xz, x, z, c).unwrap(),
            Plane::new(&yz, y, z, c).unwrap(),
        )
        .unwrap();
        let points = pseudo_random(3 * 50, c as u64, -1.2, 1.2);
        let mut want = Vec::new();
        for p in points.chunks(3) {
            let a = grid_sample_ref(&xy, x, y, c, p[0], p[1]);
            let b = grid_sample_ref(&xz, x, z, c, p[0], p[2]);
            let d = grid_sample_ref(&yz, y, z, c, p[1], p[2]);
            want.extend((0..c).map(|i| a[i] + b[i] + d[i]));
        }
        for isa in Isa::available() {
            let mut out = vec![f32::NAN; 50 * c];
            sample_triplane(isa, &planes, &points, &mut out).unwrap();
            assert_close(&out, &want, Tol::Close, &format!("triplane {isa} c={c}"));
        }
    }
}

/// Voxel-centre points of a grid, x-major, z fastest.
fn grid_points(grid: [usize; 3]) -> Vec<f32> {
    let centre = |i: usize, g: usize| (2 * i + 1) as f32 / g as f32 - 1.0;
    let mut pts = Vec::new();
    for x in 0..grid[0] {
        for y in 0..grid[1] {
            for z in 0..grid[2] {
                pts.extend([centre(x, grid[0]), centre(y, grid[1]), centre(z, grid[2])]);
            }
        }
    }
    pts
}

proptest! {
    #[test]
    fn grid_sampling_matches_pointwise_reference(
        px in 1usize..6, py in 1usize..6, pz in 1usize..4,
        gx in 0usize..7, gy in 0usize..7, gz in 0usize..6,
        c in prop::sample::select(vec![1usize, 3, 16, 17, 64, 65]),
        seed in any::<u64>(),
    ) {
        let xy = pseudo_random(px * py * c, seed, -1.0, 1.0);
        let xz = pseudo_random(px * pz * c, seed ^ 1, -1.0, 1.0);
        let yz = pseudo_random(py * pz * c, seed ^ 2, -1.0, 1.0);
        let planes = Triplane::new(
            Plane::new(&xy, px, py, c).unwrap(),
            Plane::new(&xz, px, pz, c).unwrap(),
            Plane::new(&yz, py, pz, c).unwrap(),
        ).unwrap();
        let grid = [gx, gy, gz];
        let points = grid_points(grid);
        let mut want = Vec::new();
        for p in points.chunks(3) {
            let a = grid_sample_ref(&xy, px, py, c, p[0], p[1]);
            let b = grid_sample_ref(&xz, px, pz, c, p[0], p[2]);
            let d = grid_sample_ref(&yz, py, pz, c, p[1], p[2]);
            want.extend((0..c).map(|i| a[i] + b[i] + d[i]));
        }
        for isa in Isa::available() {
            let mut scratch = vec![f32::NAN; triplane_grid_scratch_len(grid, c)];
            let mut out = vec![f32::NAN; gx * gy * gz * c];
            sample_triplane_grid(isa, &planes, grid, &mut scratch, &mut out).unwrap();
            assert_close(&out, &want, Tol::Close, &format!("grid {isa} {grid:?} c={c}"));
        }
    }
}

#[test]
fn grid_sampling_is_thread_count_independent_and_checks_scratch() {
    let c = 64;
    let xy = pseudo_random(16 * 16 * c, 1, -1.0, 1.0);
    let xz = pseudo_random(16 * 4 * c, 2, -1.0, 1.0);
    let yz = pseudo_random(16 * 4 * c, 3, -1.0, 1.0);
    let planes = Triplane::new(
        Plane::new(&xy, 16, 16, c).unwrap(),
        Plane::new(&xz, 16, 4, c).unwrap(),
        Plane::new(&yz, 16, 4, c).unwrap(),
    )
    .unwrap();
    let grid = [32, 32, 8];
    let n = 32 * 32 * 8 * c;
    for isa in Isa::available() {
        let run = |threads| {
            in_pool(threads, || {
                let mut scratch = vec![0.0f32; triplane_grid_scratch_len(grid, c)];
                let mut out = vec![0.0f32; n];
                sample_triplane_grid(isa, &planes, grid, &mut scratch, &mut out).unwrap();
                out
            })
        };
        let (a, b) = (run(1), run(2));
        assert!(
            a.iter().zip(&b).all(|(p, q)| p.to_bits() == q.to_bits()),
            "{isa}"
        );
    }
    let mut short = vec![0.0f32; 10];
    let mut out = vec![0.0f32; n];
    let err = sample_triplane_grid(Isa::Scalar, &planes, grid, &mut short, &mut out).unwrap_err();
    assert!(matches!(
        err,
        OpsError::Length {
            buffer: "scratch",
            found: 10,
            ..
        }
    ));
}
