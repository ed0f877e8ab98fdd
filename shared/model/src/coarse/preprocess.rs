//! Image preprocessing of the coarse predictor (spec section 4): ImageNet normalisation,
//! top-left crop / zero pad to `[Hi f, Wi f]`, `f x f` box average, and the matching
//! adaptation of the projection matrix.

/// ImageNet channel means (RGB).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Normalises the u8 RGB frame `rgb` (`[height][width][3]`) into `out` (`[hi][wi][3]` f32),
/// box-averaging `f x f` blocks of the top-left `[hi f, wi f]` crop (pixels beyond the frame
/// count as 0 after normalisation).
pub fn normalise_image(
    rgb: &[u8],
    width: usize,
    height: usize,
    hi: usize,
    wi: usize,
    f: usize,
    out: &mut [f32],
) {
    let divisor = (f * f) as f32;
    // Every u8 value's normalised f32 per channel, computed with the same operations as the
    // reference, so a table lookup gives the same bits as the arithmetic.
    let mut table = [[0.0f32; 256]; 3];
    for (ch, table) in table.iter_mut().enumerate() {
        for (value, entry) in table.iter_mut().enumerate() {
            *entry = (value as f32 / 255.0 - IMAGENET_MEAN[ch]) / IMAGENET_STD[ch];
        }
    }
    for oy in 0..hi {
        for ox in 0..wi {
            let mut acc = [0.0f32; 3];
            for dy in 0..f {
                for dx in 0..f {
                    let (y, x) = (oy * f + dy, ox * f + dx);
                    if y < height && x < width {
                        let px = &rgb[(y * width + x) * 3..][..3];
                        for ch in 0..3 {
                            acc[ch] += table[ch][usize::from(px[ch])];
                        }
                    }
                }
            }
            let o = &mut out[(oy * wi + ox) * 3..][..3];
            for ch in 0..3 {
                o[ch] = acc[ch] / divisor;
            }
        }
    }
}

/// The projection matrix of the network image: rows 0 and 1 of `p2` become
/// `P2[r] / f + c P2[2]` with `c = 0.5 / f - 0.5` (pixel centres stay at integers).
pub fn adapt_projection(p2: &[[f64; 4]; 3], f: usize) -> [[f64; 4]; 3] {
    let f = f as f64;
    let c = 0.5 / f - 0.5;
    let mut p = *p2;
    for r in 0..2 {
        for k in 0..4 {
            p[r][k] = p2[r][k] / f + c * p2[2][k];
        }
    }
    p
}
