//! Portable vector helpers of the VAE kernels.
//!
//! They are plain Rust written so that LLVM vectorises them: reductions keep [`LANES`] explicit
//! partial sums combined in a fixed tree, and every multiply-add is an explicit `mul_add`, so a
//! result has the same bits whatever the vector width the code is compiled for (AVX-512, AVX2 or
//! scalar, where `mul_add` is the correctly rounded libm `fmaf`). [`isa_fn!`] compiles a kernel
//! once per instruction set and picks one at run time.

/// Partial sums per reduction: one AVX-512 register of f32.
pub(super) const LANES: usize = 16;

/// Defines `fn $name(isa: Isa, args..)` running the `#[inline(always)]` function `$imp` compiled
/// for AVX-512 (`Isa::Avx512*`), AVX2 + FMA (`Isa::Avx2`) or portable code (`Isa::Scalar`, or a
/// path this CPU does not support). The variants give the same bits (see the module doc).
macro_rules! isa_fn {
    ($(#[$meta:meta])* $vis:vis fn $name:ident = $imp:ident($($arg:ident: $ty:ty),* $(,)?)) => {
        $(#[$meta])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name(isa: flowssc_kernels::Isa, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
                fn avx512($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                use flowssc_kernels::Isa;
                match isa {
                    Isa::Avx512 | Isa::Avx512Bf16 if isa.is_supported() => {
                        // SAFETY: the CPU supports AVX-512 F/VL, AVX2 and FMA (checked above).
                        return unsafe { avx512($($arg),*) };
                    }
                    Isa::Avx2 if isa.is_supported() => {
                        // SAFETY: the CPU supports AVX2 and FMA (checked above).
                        return unsafe { avx2($($arg),*) };
                    }
                    _ => {}
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            let _ = isa;
            $imp($($arg),*)
        }
    };
}
pub(super) use isa_fn;

/// `sum a[i] b[i]` over [`LANES`] partial sums (then the tree of [`hsum`]).
#[inline(always)]
pub(super) fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..LANES {
            acc[l] = x[l].mul_add(y[l], acc[l]);
        }
    }
    for (l, (x, y)) in ra.iter().zip(rb).enumerate() {
        acc[l] = x.mul_add(*y, acc[l]);
    }
    hsum(acc)
}

/// `sum a[i]` over [`LANES`] partial sums.
#[inline(always)]
pub(super) fn sum(a: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let chunks = a.chunks_exact(LANES);
    let rest = chunks.remainder();
    for x in chunks {
        for l in 0..LANES {
            acc[l] += x[l];
        }
    }
    for (l, x) in rest.iter().enumerate() {
        acc[l] += x;
    }
    hsum(acc)
}

/// `max a[i]` (`-inf` when empty) over [`LANES`] partial maxima.
#[inline(always)]
pub(super) fn max(a: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; LANES];
    let chunks = a.chunks_exact(LANES);
    let rest = chunks.remainder();
    for x in chunks {
        for l in 0..LANES {
            acc[l] = acc[l].max(x[l]);
        }
    }
    for (l, &x) in rest.iter().enumerate() {
        acc[l] = acc[l].max(x);
    }
    acc.into_iter().fold(f32::NEG_INFINITY, f32::max)
}

/// The lanes summed as a balanced tree (halves added lane-wise).
#[inline(always)]
pub(super) fn hsum(mut v: [f32; LANES]) -> f32 {
    let mut width = LANES;
    while width > 1 {
        width /= 2;
        for l in 0..width {
            v[l] += v[l + width];
        }
    }
    v[0]
}

/// Hints the CPU to bring `data` into the L1 cache (one hint per 64 bytes; no effect on
/// results).
#[inline(always)]
pub(super) fn prefetch(data: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    for line in data.chunks(16) {
        // SAFETY: a prefetch is a hint that never faults; the pointer is in bounds anyway.
        #[allow(unused_unsafe)]
        unsafe {
            use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
            _mm_prefetch::<_MM_HINT_T0>(line.as_ptr().cast());
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = data;
}

/// `log2(e)`.
const LOG2E: f32 = std::f32::consts::LOG2_E;
/// High part of `ln 2` (few bits, so `n * LN2_HI` is exact).
pub(super) const LN2_HI: f32 = 355.0 / 512.0;
/// `ln 2 - LN2_HI`.
pub(super) const LN2_LO: f32 = -2.121_944_4e-4;
/// Cephes `expf` coefficients of `(e^r - 1 - r) / r^2`, highest degree first.
pub(super) const EXP_POLY: [f32; 6] = [
    1.987_569_2e-4,
    1.398_2e-3,
    8.333_452e-3,
    4.166_579_6e-2,
    1.666_666_5e-1,
    0.5,
];

/// `e^x` within a few ulp for `x` in `[-87, 88]`; inputs outside are clamped there (so `-inf`
/// gives about `1.6e-38`, not 0) and NaN gives a finite value: callers pass finite arguments.
#[inline(always)]
pub(super) fn exp(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let n = (x * LOG2E).round_ties_even();
    let r = n.mul_add(-LN2_HI, x);
    let r = n.mul_add(-LN2_LO, r);
    let mut p = EXP_POLY[0];
    for &c in &EXP_POLY[1..] {
        p = p.mul_add(r, c);
    }
    let y = p.mul_add(r * r, r + 1.0);
    // n is in [-126, 127], so 2^n is a normal number (built from its bits: no saturating
    // float-to-int conversion, which would keep this loop from vectorising).
    y * flowssc_kernels::ops::pow2_of_integer(n)
}

/// Tanh-approximated GELU written as `x sigmoid(2 sqrt(2/pi) (x + 0.044715 x^3))` (PyTorch
/// `gelu(approximate="tanh")`).
#[inline(always)]
pub(super) fn gelu_tanh(x: f32) -> f32 {
    const TWO_SQRT_2_OVER_PI: f32 = 2.0 * 0.797_884_6;
    let z = TWO_SQRT_2_OVER_PI * x * 0.044_715f32.mul_add(x * x, 1.0);
    x / (1.0 + exp(-z))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_within_a_few_ulp_of_std() {
        for i in -870..=879 {
            let x = i as f32 * 0.1 + 0.013;
            let (ours, want) = (exp(x), x.exp());
            let ulp = want * f32::EPSILON;
            assert!(
                (ours - want).abs() <= 4.0 * ulp,
                "exp({x}): {ours} vs {want}"
            );
        }
        assert!(exp(f32::NEG_INFINITY) < 1e-37);
    }

    #[test]
    fn gelu_matches_the_tanh_formula() {
        for i in -400..=400 {
            let x = i as f32 * 0.025;
            let want = 0.5 * x * (1.0 + (0.797_884_6 * (x + 0.044_715 * x * x * x)).tanh());
            assert!(
                (gelu_tanh(x) - want).abs() <= 1e-6 * (1.0 + x.abs()),
                "gelu({x})"
            );
        }
        assert!(gelu_tanh(-100.0).abs() < 1e-30);
        assert_eq!(gelu_tanh(100.0), 100.0);
    }

    #[test]
    fn reductions_match_f64_sums_at_odd_lengths() {
        for n in [0, 1, 15, 16, 17, 31, 64, 65] {
            let a: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
            let d: f64 = a.iter().zip(&b).map(|(&x, &y)| x as f64 * y as f64).sum();
            let s: f64 = a.iter().map(|&x| x as f64).sum();
            assert!((dot(&a, &b) as f64 - d).abs() <= 1e-5, "dot n = {n}");
            assert!((sum(&a) as f64 - s).abs() <= 1e-5, "sum n = {n}");
        }
    }
}
