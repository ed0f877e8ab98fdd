//! Portable scalar microkernels over the f32 packed layout (the path every CPU can run).

use super::KEY_BLOCK;
use super::kernel::{Kernel, MR};

/// The portable path.
pub(super) struct Scalar;

impl Kernel for Scalar {
    const V_KEYS_PER_ROW: usize = 1;

    unsafe fn scores(
        q: *const f32,
        q_row: usize,
        rows: usize,
        k: *const f32,
        n: usize,
        c: f32,
        bias: *const f32,
        s: *mut f32,
    ) {
        for r in 0..rows {
            for j in 0..n {
                let (panel, lane) = (j / 16, j % 16);
                let mut acc = 0.0f32;
                for w in 0..q_row {
                    // SAFETY: `w < q_row` within row `r < rows`; the panel of key `j < n` holds
                    // `q_row * 16` words (trait contract).
                    unsafe {
                        acc = (*q.add(r * q_row + w))
                            .mul_add(*k.add((panel * q_row + w) * 16 + lane), acc);
                    }
                }
                // SAFETY: `j < n <= KEY_BLOCK`, `r < rows <= MR` (trait contract).
                unsafe { *s.add(r * KEY_BLOCK + j) = acc.mul_add(c, *bias.add(j)) };
            }
        }
    }

    unsafe fn row_max(s: *const f32, n: usize) -> f32 {
        // SAFETY: `s` holds `n` values (trait contract).
        let s = unsafe { std::slice::from_raw_parts(s, n) };
        s.iter().fold(f32::NEG_INFINITY, |m, &x| m.max(x))
    }

    unsafe fn exp_row(s: *mut f32, n: usize, base: f32) -> f32 {
        // SAFETY: `s` holds `n` values (trait contract).
        let s = unsafe { std::slice::from_raw_parts_mut(s, n) };
        let mut total = 0.0f32;
        for x in s {
            *x = (*x - base).exp2(); // exactly 0 for masked keys (-inf)
            total += *x;
        }
        total
    }

    unsafe fn pv(
        p: *const f32,
        rows: usize,
        v: *const f32,
        head_dim: usize,
        dh16: usize,
        n: usize,
        alpha: &[f32; MR],
        o: *mut f32,
        o_stride: usize,
    ) {
        for (r, &a) in alpha.iter().enumerate().take(rows) {
            for d in 0..head_dim {
                // SAFETY: `r < rows`, `d < head_dim`, `j < n` are within the extents of the
                // trait contract.
                unsafe {
                    let out = o.add(r * o_stride + d);
                    let mut acc = *out * a;
                    for j in 0..n {
                        acc = (*p.add(r * KEY_BLOCK + j)).mul_add(*v.add(j * dh16 + d), acc);
                    }
                    *out = acc;
                }
            }
        }
    }
}
