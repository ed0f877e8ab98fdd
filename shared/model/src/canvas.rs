//! The roll-out canvas (spec section 1): the three triplane planes laid out on one
//! `[H + D, W + D, C]` image with the empty corner zero.

/// Writes the latent `z` (`[Nq, C]`, query order XY, XZ, YZ) onto `canvas`
/// (`[H + D, W + D, C]`): XY top-left, XZ top-right, YZ transposed bottom-left, corner 0.
pub fn compose(triplane: [usize; 3], channels: usize, z: &[f32], canvas: &mut [f32]) {
    let [h, w, d] = triplane;
    let (sw, c) = (w + d, channels);
    let (xy, rest) = z.split_at(h * w * c);
    let (xz, yz) = rest.split_at(h * d * c);
    for x in 0..h {
        let row = &mut canvas[x * sw * c..(x + 1) * sw * c];
        row[..w * c].copy_from_slice(&xy[x * w * c..(x + 1) * w * c]);
        row[w * c..].copy_from_slice(&xz[x * d * c..(x + 1) * d * c]);
    }
    for zz in 0..d {
        let row = &mut canvas[(h + zz) * sw * c..(h + zz + 1) * sw * c];
        for y in 0..w {
            row[y * c..(y + 1) * c].copy_from_slice(&yz[(y * d + zz) * c..][..c]);
        }
        row[w * c..].fill(0.0);
    }
}

/// Reads the latent (`[Nq, C]`, query order) back from `canvas`; the corner is dropped.
pub fn decompose(triplane: [usize; 3], channels: usize, canvas: &[f32], z: &mut [f32]) {
    let [h, w, d] = triplane;
    let (sw, c) = (w + d, channels);
    let (xy, rest) = z.split_at_mut(h * w * c);
    let (xz, yz) = rest.split_at_mut(h * d * c);
    for x in 0..h {
        let row = &canvas[x * sw * c..(x + 1) * sw * c];
        xy[x * w * c..(x + 1) * w * c].copy_from_slice(&row[..w * c]);
        xz[x * d * c..(x + 1) * d * c].copy_from_slice(&row[w * c..]);
    }
    for zz in 0..d {
        let row = &canvas[(h + zz) * sw * c..(h + zz + 1) * sw * c];
        for y in 0..w {
            yz[(y * d + zz) * c..][..c].copy_from_slice(&row[y * c..(y + 1) * c]);
        }
    }
}

/// Sets the corner `[H:, W:]` of a canvas to 0.
pub fn zero_corner(triplane: [usize; 3], channels: usize, canvas: &mut [f32]) {
    let [h, w, d] = triplane;
    let (sw, c) = (w + d, channels);
    for r in h..h + d {
        canvas[(r * sw + w) * c..(r + 1) * sw * c].fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_then_decompose_is_identity_and_corner_is_zero() {
        let (t, c) = ([3, 4, 2], 2);
        let nq = 3 * 4 + 3 * 2 + 4 * 2;
        let z: Vec<f32> = (0..nq * c).map(|v| v as f32 + 1.0).collect();
        let mut canvas = vec![f32::NAN; 5 * 6 * c];
        compose(t, c, &z, &mut canvas);
        assert!(canvas.iter().all(|v| v.is_finite()));
        for r in 3..5 {
            for col in 4..6 {
                assert_eq!(&canvas[(r * 6 + col) * c..][..c], &[0.0, 0.0]);
            }
        }
        // YZ is transposed: YZ[y=1, z=0] sits at canvas[H + 0, 1].
        let yz0 = (12 + 6 + 2) * c; // query index of YZ (y=1, z=0)
        assert_eq!(canvas[(3 * 6 + 1) * c], z[yz0]);
        let mut back = vec![0.0; z.len()];
        decompose(t, c, &canvas, &mut back);
        assert_eq!(back, z);
    }
}
