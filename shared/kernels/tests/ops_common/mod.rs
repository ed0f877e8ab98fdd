//! Helpers shared by the ops tests: tolerance tiers, comparison against f64 references, and
//! running a closure inside a rayon pool of a given size.

#![allow(dead_code)]

/// How closely a kernel must match its f64 reference: `|got - want| <= atol + rtol * |want|`.
#[derive(Clone, Copy, Debug)]
pub enum Tol {
    /// Bit-exact (integer outputs, copies).
    Exact,
    /// A few f32 ulp: elementwise maths with one polynomial `exp` (GELU, SiLU, softmax, sampling).
    Close,
    /// Reductions over hundreds of f32 terms (LayerNorm).
    Approx,
}

impl Tol {
    /// `(atol, rtol)` of the tier.
    pub fn bounds(self) -> (f64, f64) {
        match self {
            Tol::Exact => (0.0, 0.0),
            Tol::Close => (2e-6, 1e-5),
            Tol::Approx => (1e-4, 1e-4),
        }
    }
}

/// Asserts `got` matches `want` element by element within `tol`, naming the first bad index.
pub fn assert_close(got: &[f32], want: &[f64], tol: Tol, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let (atol, rtol) = tol.bounds();
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let err = (f64::from(g) - w).abs();
        assert!(
            err <= atol + rtol * w.abs(),
            "{what}: element {i}: got {g}, want {w} (err {err:e}, tier {tol:?})"
        );
    }
}

/// Runs `f` inside a fresh rayon pool of `threads` threads.
pub fn in_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("rayon pool")
        .install(f)
}

/// Deterministic pseudo-random f32 values in `[lo, hi)` (SplitMix64), for inputs too large to
/// draw from proptest.
pub fn pseudo_random(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
    let mut state = seed;
    (0..n)
        .map(|_| {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            let unit = (z >> 40) as f32 / (1u64 << 24) as f32;
            lo + (hi - lo) * unit
        })
        .collect()
}

/// Lengths around the SIMD widths (8, 16) and a few blocks, plus empty and single.
pub const EDGE_LENS: &[usize] = &[
    0, 1, 2, 7, 8, 9, 15, 16, 17, 31, 32, 33, 47, 63, 64, 65, 100,
];
