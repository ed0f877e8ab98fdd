//! Benchmark cases of the memory-bound ops at model shapes, compared against stream-copy
//! bandwidth. Work is bytes moved: every input byte read once plus every output byte written
//! once (an in-place op counts its buffer twice).
//!
//! Inputs are built on the first (untimed) call, so filtered-out cases allocate nothing.

use super::{Case, PeakKind};
use crate::Isa;
use crate::ops::{
    LnAffine, Plane, Triplane, argmax_rows, gelu_tanh_in_place, layer_norm, layer_norm_bf16,
    sample_triplane, sample_triplane_grid, triplane_grid_scratch_len,
};

/// Bytes per f32.
const F32: f64 = 4.0;
/// DiT-B/2 tokens over the 144 x 144 composed triplane.
const TOKENS: usize = 5184;
/// DiT-B width.
const WIDTH: usize = 768;
/// Voxel grid the decoder samples (256 x 256 x 32 = 2,097,152 points).
const GRID: [usize; 3] = [256, 256, 32];
/// Triplane resolution (X, Y, Z) and channels.
const PLANES: [usize; 3] = [128, 128, 16];
/// Triplane channels.
const CHANNELS: usize = 64;
/// SemanticKITTI classes.
const CLASSES: usize = 20;

/// The ops cases at model shapes.
pub fn cases() -> Vec<Case> {
    vec![
        layernorm_case(),
        layernorm_bf16_case(),
        gelu_case(),
        triplane_case(),
        triplane_grid_case(),
        argmax_case(),
    ]
}

/// A deterministic ramp of values in `[-2, 2)`, cheap to build.
fn ramp(n: usize, seed: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i.wrapping_mul(2_654_435_761).wrapping_add(seed) % 4096) as f32) / 1024.0 - 2.0)
        .collect()
}

fn layernorm_case() -> Case {
    let (rows, dim) = (TOKENS, WIDTH);
    let n = rows * dim;
    let work = F32 * (2 * n + 2 * dim) as f64;
    let shape = format!("rows={rows} dim={dim} adaln-modulate");
    Case::lazy(
        "layernorm",
        "f32",
        shape,
        work,
        PeakKind::Bandwidth,
        move || (ramp(n, 1), vec![0.0f32; n], ramp(dim, 2), ramp(dim, 3)),
        move |(x, out, scale, shift)| {
            let affine = LnAffine::Modulate { scale, shift };
            let result = layer_norm(Isa::active(), x, out, rows, dim, 1e-6, affine);
            debug_assert!(result.is_ok());
        },
    )
}

fn layernorm_bf16_case() -> Case {
    let (rows, dim) = (TOKENS, WIDTH);
    let n = rows * dim;
    // f32 in, bf16 out.
    let work = F32 * (n + 2 * dim) as f64 + 2.0 * n as f64;
    let shape = format!("rows={rows} dim={dim} adaln-modulate -> bf16");
    Case::lazy(
        "layernorm",
        "bf16",
        shape,
        work,
        PeakKind::Bandwidth,
        move || {
            (
                ramp(n, 1),
                vec![half::bf16::ZERO; n],
                ramp(dim, 2),
                ramp(dim, 3),
            )
        },
        move |(x, out, scale, shift)| {
            let affine = LnAffine::Modulate { scale, shift };
            let result = layer_norm_bf16(Isa::active(), x, out, rows, dim, 1e-6, affine);
            debug_assert!(result.is_ok());
        },
    )
}

fn gelu_case() -> Case {
    let n = TOKENS * 4 * WIDTH;
    let shape = format!("rows={TOKENS} cols={} in-place", 4 * WIDTH);
    Case::lazy(
        "gelu",
        "f32",
        shape,
        F32 * (2 * n) as f64,
        PeakKind::Bandwidth,
        move || ramp(n, 4),
        // Repeated GELU stays finite (it maps [-2, 2) into itself), so every call does the
        // same work.
        |x| {
            let result = gelu_tanh_in_place(Isa::active(), x);
            debug_assert!(result.is_ok());
        },
    )
}

/// Normalised voxel-centre coordinates of the decoder grid, (x, y, z) per point.
fn voxel_centres() -> Vec<f32> {
    let [gx, gy, gz] = GRID;
    let centre = |i: usize, size: usize| (2 * i + 1) as f32 / size as f32 - 1.0;
    let mut points = Vec::with_capacity(gx * gy * gz * 3);
    for x in 0..gx {
        for y in 0..gy {
            for z in 0..gz {
                points.extend([centre(x, gx), centre(y, gy), centre(z, gz)]);
            }
        }
    }
    points
}

fn triplane_case() -> Case {
    let [px, py, pz] = PLANES;
    let c = CHANNELS;
    let points = GRID.iter().product::<usize>();
    let plane_elems = (px * py + px * pz + py * pz) * c;
    let work = F32 * (3 * points + points * c + plane_elems) as f64;
    let shape = format!(
        "XY {px}x{py} XZ {px}x{pz} YZ {py}x{pz} C={c}, {points} points ({}x{}x{} voxel centres)",
        GRID[0], GRID[1], GRID[2]
    );
    Case::lazy(
        "triplane",
        "f32",
        shape,
        work,
        PeakKind::Bandwidth,
        move || (make_planes(), voxel_centres(), vec![0.0f32; points * c]),
        move |(planes, pts, out)| {
            let result =
                view_planes(planes).and_then(|p| sample_triplane(Isa::active(), &p, pts, out));
            debug_assert!(result.is_ok());
        },
    )
}

/// The three planes with deterministic contents.
fn make_planes() -> [Vec<f32>; 3] {
    let [px, py, pz] = PLANES;
    let c = CHANNELS;
    [
        ramp(px * py * c, 5),
        ramp(px * pz * c, 6),
        ramp(py * pz * c, 7),
    ]
}

/// Views the planes made by [`make_planes`].
fn view_planes([xy, xz, yz]: &[Vec<f32>; 3]) -> Result<Triplane<'_>, crate::ops::OpsError> {
    let [px, py, pz] = PLANES;
    let c = CHANNELS;
    Triplane::new(
        Plane::new(xy, px, py, c)?,
        Plane::new(xz, px, pz, c)?,
        Plane::new(yz, py, pz, c)?,
    )
}

fn triplane_grid_case() -> Case {
    let [px, py, pz] = PLANES;
    let c = CHANNELS;
    let points = GRID.iter().product::<usize>();
    let scratch = triplane_grid_scratch_len(GRID, c);
    // Output written once; planes and the per-plane sample scratch read (and written) once.
    let plane_elems = (px * py + px * pz + py * pz) * c;
    let work = F32 * (points * c + plane_elems + 2 * scratch) as f64;
    let shape = format!(
        "XY {px}x{py} XZ {px}x{pz} YZ {py}x{pz} C={c}, {}x{}x{} voxel grid (separable)",
        GRID[0], GRID[1], GRID[2]
    );
    Case::lazy(
        "triplane-grid",
        "f32",
        shape,
        work,
        PeakKind::Bandwidth,
        move || {
            (
                make_planes(),
                vec![0.0f32; scratch],
                vec![0.0f32; points * c],
            )
        },
        move |(planes, scratch, out)| {
            let result = view_planes(planes)
                .and_then(|p| sample_triplane_grid(Isa::active(), &p, GRID, scratch, out));
            debug_assert!(result.is_ok());
        },
    )
}

fn argmax_case() -> Case {
    let rows = GRID.iter().product::<usize>();
    let work = F32 * (rows * CLASSES) as f64 + rows as f64;
    let shape = format!("rows={rows} classes={CLASSES} -> u8");
    Case::lazy(
        "argmax",
        "f32",
        shape,
        work,
        PeakKind::Bandwidth,
        move || (ramp(rows * CLASSES, 8), vec![0u8; rows]),
        move |(logits, labels)| {
            let result = argmax_rows(Isa::active(), logits, rows, CLASSES, labels);
            debug_assert!(result.is_ok());
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cases_are_memory_bound_and_lazily_built() {
        // Building the list must be cheap: the inputs (over 600 MB) are made on first call.
        let cases = cases();
        let kernels: Vec<&str> = cases.iter().map(|c| c.kernel).collect();
        assert_eq!(
            kernels,
            [
                "layernorm",
                "layernorm",
                "gelu",
                "triplane",
                "triplane-grid",
                "argmax"
            ]
        );
        assert!(
            cases
                .iter()
                .all(|c| c.peak == PeakKind::Bandwidth && c.work > 1e7)
        );
    }

    #[test]
    fn voxel_centres_follow_the_half_pixel_convention() {
        let pts = voxel_centres();
        assert_eq!(pts.len(), 3 * 256 * 256 * 32);
        assert_eq!(&pts[..3], &[-255.0 / 256.0, -255.0 / 256.0, -31.0 / 32.0]);
        assert_eq!(
            &pts[pts.len() - 3..],
            &[255.0 / 256.0, 255.0 / 256.0, 31.0 / 32.0]
        );
    }
}
