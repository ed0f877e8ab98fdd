//! FLoSP lifting (spec section 4.3): project the lift-grid voxel centres into the image and
//! sum the bilinear samples of every feature level; voxels outside the field of view get 0.

use crate::config::{CoarseConfig, GridConfig, Projection};

/// Pixel coordinates `(u, v)` of every lift voxel (Z fastest) and whether it is in the FOV.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Projected {
    /// `(u, v)` per voxel, (0, 0) outside the FOV.
    pub uv: Vec<[f64; 2]>,
    /// FOV flag per voxel.
    pub fov: Vec<bool>,
}

/// Projects the lift-grid centres through `tr` (velodyne -> camera) and `p` (the network
/// image's projection), with the configured convention.
pub fn project(
    grid: &GridConfig,
    coarse: &CoarseConfig,
    p: &[[f64; 4]; 3],
    tr: &[[f64; 4]; 3],
) -> Projected {
    let mut out = Projected::default();
    project_into(grid, coarse, p, tr, &mut out);
    out
}

/// [`project`] into the buffers of `out` (the per-frame path: no allocation once grown).
pub fn project_into(
    grid: &GridConfig,
    coarse: &CoarseConfig,
    p: &[[f64; 4]; 3],
    tr: &[[f64; 4]; 3],
    out: &mut Projected,
) {
    let [lx, ly, lz] = coarse.lift_grid;
    let [hi, wi] = coarse.image;
    let axis = |a: usize, i: usize, n: usize| {
        grid.extent_min[a] + (i as f64 + 0.5) * (grid.extent_max[a] - grid.extent_min[a]) / n as f64
    };
    let Projected { uv, fov } = out;
    uv.clear();
    fov.clear();
    uv.reserve(lx * ly * lz);
    fov.reserve(lx * ly * lz);
    for i in 0..lx {
        for j in 0..ly {
            for k in 0..lz {
                let c = [axis(0, i, lx), axis(1, j, ly), axis(2, k, lz)];
                let cam: [f64; 3] = std::array::from_fn(|r| {
                    c[0] * tr[r][0] + c[1] * tr[r][1] + c[2] * tr[r][2] + tr[r][3]
                });
                let (u, v, w) = match coarse.projection {
                    Projection::Exact => {
                        let abw: [f64; 3] = std::array::from_fn(|r| {
                            cam[0] * p[r][0] + cam[1] * p[r][1] + cam[2] * p[r][2] + p[r][3]
                        });
                        (abw[0] / abw[2], abw[1] / abw[2], abw[2])
                    }
                    Projection::Monoscene => {
                        let w = cam[2];
                        (
                            p[0][0] * cam[0] / w + p[0][2],
                            p[1][1] * cam[1] / w + p[1][2],
                            w,
                        )
                    }
                };
                let inside = w > 0.0
                    && u + 0.5 >= 0.0
                    && u + 0.5 < wi as f64
                    && v + 0.5 >= 0.0
                    && v + 0.5 < hi as f64;
                uv.push(if inside { [u, v] } else { [0.0, 0.0] });
                fov.push(inside);
            }
        }
    }
}

/// A feature map `[rows][cols][channels]` and its stride in image pixels.
struct Level<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    /// Stride `s_l` in network-image pixels.
    stride: f64,
}

/// `out[v] = fov[v] * sum_l bilerp(level_l, v_l, u_l)` (`[voxels][channels]`), with the
/// reference's f32 arithmetic (border clamp, `align_corners=False` pixel coordinates). Level l
/// is `laterals[l]` (`[rows][cols][channels]`, `dims[l] = [1, rows, cols]`) at stride `2^(l+1)`.
pub fn lift(
    projected: &Projected,
    laterals: &[Vec<f32>],
    dims: &[[usize; 3]],
    channels: usize,
    out: &mut [f32],
) {
    use rayon::prelude::*;
    let level = |l: usize| Level {
        data: &laterals[l],
        rows: dims[l][1],
        cols: dims[l][2],
        stride: f64::from(1u32 << (l + 1)),
    };
    let levels = dims.len().min(laterals.len());
    out.par_chunks_mut(channels)
        .zip(projected.uv.par_iter().zip(projected.fov.par_iter()))
        .for_each(|(o, (&[u, v], &inside))| {
            o.fill(0.0);
            if !inside {
                return;
            }
            for l in 0..levels {
                let level = level(l);
                let col = ((u + 0.5) / level.stride - 0.5) as f32;
                let row = ((v + 0.5) / level.stride - 0.5) as f32;
                let taps = bilinear_taps(row, col, level.rows, level.cols);
                let [p0, p1, p2, p3] = taps.at.map(|(r, c)| {
                    let start = (r * level.cols + c) * channels;
                    &level.data[start..start + channels]
                });
                let [w0, w1, w2, w3] = taps.w;
                // Channel slices zipped so the loop vectorises; the arithmetic (and its
                // order) is the reference's, per channel.
                let pixels = p0.iter().zip(p1).zip(p2.iter().zip(p3));
                for (out, ((&f0, &f1), (&f2, &f3))) in o.iter_mut().zip(pixels) {
                    let sample = (w0 * f0 + w1 * f1) + (w2 * f2 + w3 * f3);
                    if l == 0 {
                        *out = sample;
                    } else {
                        *out += sample;
                    }
                }
            }
        });
}

/// The four taps of a border-clamped bilinear sample and their weights, in the reference's
/// order `(r0,c0), (r0,c1), (r1,c0), (r1,c1)`.
struct Taps {
    at: [(usize, usize); 4],
    w: [f32; 4],
}

fn bilinear_taps(row: f32, col: f32, rows: usize, cols: usize) -> Taps {
    let r = row.clamp(0.0, rows as f32 - 1.0);
    let c = col.clamp(0.0, cols as f32 - 1.0);
    let (r0, c0) = (r.floor(), c.floor());
    let (wr1, wc1) = (r - r0, c - c0);
    let (wr0, wc0) = (1.0 - wr1, 1.0 - wc1);
    let (r0i, c0i) = (r0 as usize, c0 as usize);
    let (r1i, c1i) = ((r0i + 1).min(rows - 1), (c0i + 1).min(cols - 1));
    Taps {
        at: [(r0i, c0i), (r0i, c1i), (r1i, c0i), (r1i, c1i)],
        w: [wr0 * wc0, wr0 * wc1, wr1 * wc0, wr1 * wc1],
    }
}
