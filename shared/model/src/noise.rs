//! Deterministic Gaussian noise keyed by (seed, frame id), bit-exact with
//! `reference/flowssc_ref/noise.py` (spec: `docs/model-spec.md`, section 6).
//!
//! SplitMix64 -> uniform f64 in (0, 1) -> Box-Muller with `ln`, `sin`, `cos` built from `+ - * /`
//! only (no libm), so every platform and both languages produce the same bits.

const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;
// The f64 roundings of ln 2, sqrt(1/2) and pi/2: the same bits as the Python literals.
const LN2: f64 = std::f64::consts::LN_2;
const SQRT_HALF: f64 = std::f64::consts::FRAC_1_SQRT_2;
const FRAC_PI_2: f64 = std::f64::consts::FRAC_PI_2;

/// The SplitMix64 output mix.
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A stream of standard normal f32 values.
#[derive(Debug, Clone)]
pub struct NoiseStream {
    state: u64,
    spare: Option<f32>,
    taylor: [f64; 26],
}

impl NoiseStream {
    /// The stream of `(seed, frame_id)`.
    pub fn new(seed: u64, frame_id: u64) -> Self {
        let state = mix64(mix64(seed.wrapping_add(GAMMA)) ^ frame_id.wrapping_add(GAMMA));
        let mut taylor = [1.0f64; 26];
        for k in 1..26 {
            taylor[k] = taylor[k - 1] / k as f64;
        }
        Self {
            state,
            spare: None,
            taylor,
        }
    }

    /// The next raw SplitMix64 output.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GAMMA);
        mix64(self.state)
    }

    /// Uniform f64 in the open interval (0, 1).
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) * (1.0 / 9_007_199_254_740_992.0)
    }

    /// The next standard normal value.
    pub fn next_normal(&mut self) -> f32 {
        if let Some(z1) = self.spare.take() {
            return z1;
        }
        let u1 = self.uniform();
        let u2 = self.uniform();
        let r = (-2.0 * ln_det(u1)).sqrt();
        let (c, s) = self.cos_sin_turn(u2);
        self.spare = Some((r * s) as f32);
        (r * c) as f32
    }

    /// Fills `out` with consecutive normals.
    pub fn fill_normal(&mut self, out: &mut [f32]) {
        for v in out {
            *v = self.next_normal();
        }
    }

    /// `(cos, sin)` of the angle `2 pi u`, u in [0, 1).
    fn cos_sin_turn(&self, u: f64) -> (f64, f64) {
        let x = 4.0 * u;
        let q = x.floor();
        let a = (x - q) * FRAC_PI_2;
        let a2 = a * a;
        let t = &self.taylor;
        // Highest terms n = 12 (even sign): 1/25! and 1/24!.
        let mut ps = t[25];
        let mut pc = t[24];
        for n in (0..12).rev() {
            let sign = if n % 2 == 0 { 1.0 } else { -1.0 };
            ps = ps * a2 + sign * t[2 * n + 1];
            pc = pc * a2 + sign * t[2 * n];
        }
        let (s, c) = (a * ps, pc);
        match q as u32 {
            0 => (c, s),
            1 => (-s, c),
            2 => (-c, -s),
            _ => (s, -c),
        }
    }
}

/// Natural logarithm of u in (0, 1) with basic arithmetic only (see the spec).
pub fn ln_det(u: f64) -> f64 {
    let (mut m, mut e) = frexp(u);
    if m < SQRT_HALF {
        m *= 2.0;
        e -= 1;
    }
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let mut p = 1.0 / 23.0;
    let mut n = 21;
    while n >= 1 {
        p = p * s2 + 1.0 / f64::from(n);
        n -= 2;
    }
    f64::from(e) * LN2 + 2.0 * s * p
}

/// `u = m * 2^e` with m in [0.5, 1), for positive normal and subnormal u (as C `frexp`).
fn frexp(u: f64) -> (f64, i32) {
    let bits = u.to_bits();
    let exp = ((bits >> 52) & 0x7ff) as i32;
    if exp == 0 {
        // Subnormal: scale into the normal range first (exact).
        let (m, e) = frexp(u * 18_014_398_509_481_984.0); // 2^54
        return (m, e - 54);
    }
    let m = f64::from_bits((bits & !(0x7ff << 52)) | (1022 << 52));
    (m, exp - 1022)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ln_det_is_close_to_ln() {
        for &u in &[1e-300, 1e-10, 0.001, 0.3, 0.5, 0.7, 0.9, 0.999_999_9] {
            let err = (ln_det(u) - u.ln()).abs();
            assert!(err <= 1e-14 * u.ln().abs().max(1.0), "u = {u}: err {err}");
        }
    }

    #[test]
    fn cos_sin_are_close_to_libm() {
        let s = NoiseStream::new(0, 0);
        for i in 0..1000 {
            let u = (i as f64 + 0.37) / 1000.0;
            let (c, sn) = s.cos_sin_turn(u);
            let ang = std::f64::consts::TAU * u;
            assert!(
                (c - ang.cos()).abs() < 1e-14 && (sn - ang.sin()).abs() < 1e-14,
                "u = {u}"
            );
        }
    }

    #[test]
    fn frexp_matches_definition() {
        for &u in &[1.0e-310, 0.25, 0.75, 0.999] {
            let (m, e) = frexp(u);
            assert!((0.5..1.0).contains(&m));
            assert_eq!(m * 2f64.powi(e + 200) * 2f64.powi(-200), u);
        }
    }

    #[test]
    fn moments_are_standard_normal() {
        let mut s = NoiseStream::new(7, 3);
        let n = 200_000;
        let (mut sum, mut sq) = (0.0f64, 0.0f64);
        for _ in 0..n {
            let v = f64::from(s.next_normal());
            sum += v;
            sq += v * v;
        }
        let mean = sum / n as f64;
        let var = sq / n as f64 - mean * mean;
        assert!(
            mean.abs() < 0.01 && (var - 1.0).abs() < 0.02,
            "mean {mean} var {var}"
        );
    }
}
