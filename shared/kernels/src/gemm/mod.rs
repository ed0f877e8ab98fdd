//! GEMM with pre-packed weights and a fused epilogue: `C[M, N] = epilogue(A[M, K] x W[K, N])`.
//!
//! # Layouts
//! - **A** (activations): `M x K` row-major with row stride `lda >= K`, f32 ([`gemm`]) or bf16
//!   ([`gemm_bf16`]).
//! - **W** (weights): packed once at load time into [`PackedWeights`], from a PyTorch
//!   `nn.Linear` weight `[N = out, K = in]` ([`PackedWeights::from_out_in`]) or a `[K, N]`
//!   matrix ([`PackedWeights::from_in_out`]), stored as f32, bf16 or f16 ([`WeightDtype`]).
//! - **C** (output): `M x N` row-major with row stride `ldc >= N`, always f32.
//!
//! # Packing format
//! W is cut into panels of [`NR`] = 32 columns (the last one zero-padded), each holding all K
//! rows (K rounded up to even). f32 and f16 panels are row-major (`k * 32 + j`); bf16 panels
//! interleave K in pairs (`(k / 2) * 64 + 2 * j + k % 2`), the operand layout of `vdpbf16ps`. The
//! format is the same for every [`Isa`]. f16 weights stay f16 in memory (half the bytes); each
//! K block of a panel is widened to f32 (`vcvtph2ps`, via `half`) into a thread-local slice once
//! and then shared by all the row tiles of the block, so the conversion costs about 1%.
//!
//! # Numerics
//! - f32 and f16 weights: f32 multiply-accumulate.
//! - bf16 weights: A is rounded to bf16 (nearest even) while it is packed, products of bf16 pairs
//!   are accumulated in f32 (`vdpbf16ps` on [`Isa::Avx512Bf16`], widened f32 FMAs elsewhere).
//!
//! # Blocking, threads and memory
//! Goto/BLIS style: rayon tasks own blocks of C of MC = 144 rows by up to NC = 1536 columns
//! (narrower when the thread count needs more tasks to keep every thread busy); inside a task K
//! runs in blocks of KC = 768 (256 on AVX2), and for each K block the task packs its rows of A once (K-major
//! panels of MR rows: `A[r][k]` at `k * MR + r`, bf16 pairs for `vdpbf16ps`, rounded and
//! interleaved in registers on AVX-512 BF16), then walks the weight panels two by two, each
//! pair reused by all row tiles of the block. The AVX-512 and AVX2 kernels read A in place
//! instead (through its row stride) where it needs no conversion: f32 A with f32 / f16 weights,
//! bf16 A with bf16 weights (AVX-512 BF16). They compute 6 x 64 tiles (24 zmm accumulators over two panels; 6 x 32 on
//! a last odd panel), prefetch the weights ahead (wrapping to the slice start for the next tile),
//! the next tile's in-place rows of A and, in the last K block, the tile's lines of C; AVX2
//! computes 6 x 16 tiles, the first 16 columns of a panel over all row tiles, then the other
//! 16 (so each part's 256 x 16 weights stay in L1); the scalar path 4 x 32.
//!
//! The packed A block, the accumulators parked between K blocks (only when K > KC), the staging
//! rows of a converting A pack and the widened f16 slices live in **thread-local buffers that
//! grow once per thread** (at most about 432 KiB + 864 KiB + 18 KiB + 192 KiB) and are reused by
//! every later call: the hot path does not allocate. Because accumulators are
//! parked there, C is written once, by the epilogue of the last K block, which is what makes
//! [`Residual::InPlace`] (`C += ...`) possible. The kernels run in the current rayon pool
//! (install a pool of the size you want); each output element's K reduction order is fixed
//! (whatever the blocking), so results are bit-identical for any number of threads. Results may
//! differ in the last bits between [`Isa`] paths.
//!
//! # Example
//! ```
//! use flowssc_kernels::Isa;
//! use flowssc_kernels::gemm::{gemm, Activation, Epilogue, PackedWeights, WeightDtype};
//!
//! let (m, k, n) = (3, 4, 2);
//! // A PyTorch Linear(4 -> 2) weight, [out, in] row-major, and its bias.
//! let weight = [1.0f32, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0];
//! let bias = [0.5f32, -0.5];
//! let packed = PackedWeights::from_out_in(&weight, n, k, WeightDtype::F32).unwrap();
//! let a: Vec<f32> = (0..m * k).map(|v| v as f32).collect();
//! let mut c = vec![0.0f32; m * n];
//! let epi = Epilogue::default().with_bias(&bias).with_activation(Activation::Relu);
//! gemm(Isa::active(), m, &a, k, &packed, &mut c, n, &epi).unwrap();
//! assert_eq!(c, [0.5, 0.5, 4.5, 4.5, 8.5, 8.5]);
//! ```

#[cfg(test)]
mod activation_tests;
#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
#[cfg(target_arch = "x86_64")]
mod avx512_pack;
mod driver;
mod epilogue;
mod pack;
mod packed;
mod scalar;
mod tile;

use half::bf16;

pub use epilogue::{Activation, Epilogue, Residual};
pub use packed::{PackedWeights, WeightDtype, WeightElem};

use crate::Isa;
use driver::Problem;
use pack::ActivationElem;

/// Columns per weight panel (the microkernels' tile width).
pub const NR: usize = 32;

/// Why a GEMM call or a packing was rejected.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum GemmError {
    /// A weight slice does not hold `rows x cols` elements.
    #[error("{what}: expected {rows} x {cols} elements, found {found}")]
    WeightLength {
        /// Which layout was being packed.
        what: &'static str,
        /// Rows of the layout.
        rows: usize,
        /// Columns of the layout.
        cols: usize,
        /// Elements given.
        found: usize,
    },
    /// A row stride is smaller than the row it must hold.
    #[error("gemm: {what} row stride {found} is smaller than its row length {expected}")]
    Stride {
        /// Which operand (`"A"`, `"C"`, `"residual"`).
        what: &'static str,
        /// The minimum stride.
        expected: usize,
        /// The stride given.
        found: usize,
    },
    /// A slice is too short for its dims and stride.
    #[error("gemm: {what} needs at least {expected} elements, found {found}")]
    Length {
        /// Which operand (`"A"`, `"C"`, `"residual"`, `"bias"`, `"scale"`, `"shift"`).
        what: &'static str,
        /// The minimum length.
        expected: usize,
        /// The length given.
        found: usize,
    },
    /// The path cannot run on this CPU.
    #[error("gemm: dispatch path {0} is not supported by this CPU")]
    Unsupported(Isa),
}

/// `C = epilogue(A x W)` with f32 activations: `A` is `m x w.k()` (row stride `lda`), `C` is
/// `m x w.n()` (row stride `ldc`). Runs on `isa` in the current rayon pool.
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    isa: Isa,
    m: usize,
    a: &[f32],
    lda: usize,
    w: &PackedWeights,
    c: &mut [f32],
    ldc: usize,
    epilogue: &Epilogue<'_>,
) -> Result<(), GemmError> {
    run(isa, m, a, lda, w, c, ldc, epilogue)
}

/// [`gemm`] with bf16 activations (fed straight to `vdpbf16ps` with bf16 weights; widened to f32
/// for f32 / f16 weights).
#[allow(clippy::too_many_arguments)]
pub fn gemm_bf16(
    isa: Isa,
    m: usize,
    a: &[bf16],
    lda: usize,
    w: &PackedWeights,
    c: &mut [f32],
    ldc: usize,
    epilogue: &Epilogue<'_>,
) -> Result<(), GemmError> {
    run(isa, m, a, lda, w, c, ldc, epilogue)
}

#[allow(clippy::too_many_arguments)]
fn run<T: ActivationElem>(
    isa: Isa,
    m: usize,
    a: &[T],
    lda: usize,
    w: &PackedWeights,
    c: &mut [f32],
    ldc: usize,
    epi: &Epilogue<'_>,
) -> Result<(), GemmError> {
    if !isa.is_supported() {
        return Err(GemmError::Unsupported(isa));
    }
    let (k, n) = (w.k(), w.n());
    check_matrix("A", a.len(), m, k, lda)?;
    check_matrix("C", c.len(), m, n, ldc)?;
    for (what, v) in [
        ("bias", epi.bias),
        ("scale", epi.scale),
        ("shift", epi.shift),
    ] {
        if let Some(v) = v
            && v.len() != n
        {
            return Err(GemmError::Length {
                what,
                expected: n,
                found: v.len(),
            });
        }
    }
    if let Residual::Matrix { data, ld } = epi.residual {
        check_matrix("residual", data.len(), m, n, ld)?;
    }
    let problem = Problem {
        m,
        a,
        lda,
        w,
        ldc,
        epi,
    };
    driver::run(isa, &problem, c);
    Ok(())
}

/// Checks that a `rows x cols` matrix with row stride `ld` fits in `len` elements.
fn check_matrix(
    what: &'static str,
    len: usize,
    rows: usize,
    cols: usize,
    ld: usize,
) -> Result<(), GemmError> {
    if rows == 0 || cols == 0 {
        return Ok(());
    }
    if ld < cols {
        return Err(GemmError::Stride {
            what,
            expected: cols,
            found: ld,
        });
    }
    let expected = (rows - 1) * ld + cols;
    if len < expected {
        return Err(GemmError::Length {
            what,
            expected,
            found: len,
        });
    }
    Ok(())
}
