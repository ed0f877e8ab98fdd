//! Weights pre-packed once, at load time, into the microkernels' panel layout.

use half::{bf16, f16};

use super::{GemmError, NR};

/// How packed weights are stored (and therefore which microkernel multiplies them).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum WeightDtype {
    /// f32 weights, f32 compute.
    F32,
    /// bf16 weights, K interleaved in pairs for `vdpbf16ps`; activations are rounded to bf16.
    Bf16,
    /// f16 weights (storage only), converted to f32 in the microkernel (`vcvtph2ps`), f32 compute.
    F16,
}

impl WeightDtype {
    /// Bytes per stored weight.
    pub fn size(self) -> usize {
        match self {
            WeightDtype::F32 => 4,
            WeightDtype::Bf16 | WeightDtype::F16 => 2,
        }
    }

    /// The label benchmarks use (`"f32"`, `"bf16"`, `"f16w"`).
    pub fn label(self) -> &'static str {
        match self {
            WeightDtype::F32 => "f32",
            WeightDtype::Bf16 => "bf16",
            WeightDtype::F16 => "f16w",
        }
    }
}

/// A weight element the packers accept: f32, bf16 or f16 (as stored in a checkpoint).
pub trait WeightElem: Copy + Send + Sync + 'static {
    /// The value as f32 (exact for bf16 and f16).
    fn to_f32(self) -> f32;
}

impl WeightElem for f32 {
    fn to_f32(self) -> f32 {
        self
    }
}

impl WeightElem for bf16 {
    fn to_f32(self) -> f32 {
        bf16::to_f32(self)
    }
}

impl WeightElem for f16 {
    fn to_f32(self) -> f32 {
        f16::to_f32(self)
    }
}

/// One 64-byte aligned cache line, the unit packed buffers are allocated in.
#[repr(C, align(64))]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct Line([u8; 64]);

/// A zeroed, 64-byte aligned buffer of at least `bytes` bytes.
pub(crate) fn zeroed_lines(bytes: usize) -> Vec<Line> {
    vec![Line([0; 64]); bytes.div_ceil(64)]
}

/// The weight matrix W of `C = A x W` (K rows, N columns), packed into column panels.
///
/// Layout: `ceil(N / 32)` panels of [`NR`] = 32 columns each (the last one zero-padded), one after
/// the other. A panel holds `Kp = K rounded up to even` rows (the padding row is zero):
/// - f32 / f16: row-major inside the panel, element `(k, j)` at `k * 32 + j`;
/// - bf16: K interleaved in pairs, element `(k, j)` at `(k / 2) * 64 + j * 2 + k % 2`, so one
///   512-bit load holds the `(k, k + 1)` pairs of 16 columns, as `vdpbf16ps` wants them.
///
/// The layout does not depend on the [`crate::Isa`]: every path reads the same panels.
#[derive(Clone)]
pub struct PackedWeights {
    k: usize,
    n: usize,
    dtype: WeightDtype,
    data: Vec<Line>,
}

impl std::fmt::Debug for PackedWeights {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PackedWeights")
            .field("k", &self.k)
            .field("n", &self.n)
            .field("dtype", &self.dtype)
            .finish_non_exhaustive()
    }
}

impl PackedWeights {
    /// Packs a PyTorch `nn.Linear` weight: `w` is `[N = out, K = in]` row-major (`w[n * k + kk]`).
    pub fn from_out_in<T: WeightElem>(
        w: &[T],
        n: usize,
        k: usize,
        dtype: WeightDtype,
    ) -> Result<Self, GemmError> {
        check_len("weight [out, in]", w.len(), n, k)?;
        Ok(Self::pack(n, k, dtype, |kk, nn| w[nn * k + kk].to_f32()))
    }

    /// Packs a `[K, N]` row-major matrix (`w[kk * n + nn]`).
    pub fn from_in_out<T: WeightElem>(
        w: &[T],
        k: usize,
        n: usize,
        dtype: WeightDtype,
    ) -> Result<Self, GemmError> {
        check_len("weight [in, out]", w.len(), k, n)?;
        Ok(Self::pack(n, k, dtype, |kk, nn| w[kk * n + nn].to_f32()))
    }

    fn pack(n: usize, k: usize, dtype: WeightDtype, at: impl Fn(usize, usize) -> f32) -> Self {
        let kp = k.next_multiple_of(2);
        let panels = n.div_ceil(NR);
        let mut data = zeroed_lines(panels * kp * NR * dtype.size());
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut data);
        for p in 0..panels {
            for j in 0..NR.min(n - p * NR) {
                for kk in 0..k {
                    let v = at(kk, p * NR + j);
                    let base = p * kp * NR;
                    match dtype {
                        WeightDtype::F32 => {
                            let i = (base + kk * NR + j) * 4;
                            bytes[i..i + 4].copy_from_slice(&v.to_le_bytes());
                        }
                        WeightDtype::F16 => {
                            let i = (base + kk * NR + j) * 2;
                            bytes[i..i + 2].copy_from_slice(&f16::from_f32(v).to_le_bytes());
                        }
                        WeightDtype::Bf16 => {
                            let i = (base + (kk / 2) * 2 * NR + j * 2 + kk % 2) * 2;
                            bytes[i..i + 2].copy_from_slice(&bf16::from_f32(v).to_le_bytes());
                        }
                    }
                }
            }
        }
        PackedWeights { k, n, dtype, data }
    }

    /// K: rows of W (input features).
    pub fn k(&self) -> usize {
        self.k
    }

    /// N: columns of W (output features).
    pub fn n(&self) -> usize {
        self.n
    }

    /// The storage type.
    pub fn dtype(&self) -> WeightDtype {
        self.dtype
    }

    /// Rows per panel: K rounded up to even.
    pub(crate) fn kp(&self) -> usize {
        self.k.next_multiple_of(2)
    }

    /// Pointer to row `k0` (even) of panel `p`.
    pub(crate) fn panel_ptr(&self, p: usize, k0: usize) -> *const u8 {
        debug_assert!(k0.is_multiple_of(2) && k0 <= self.kp() && p < self.n.div_ceil(NR));
        let offset = (p * self.kp() + k0) * NR * self.dtype.size();
        let bytes: &[u8] = bytemuck::cast_slice(&self.data);
        bytes[offset..].as_ptr()
    }

    /// The stored weight `(k, n)` as f32 (exactly what the kernels multiply by); for tests and
    /// diagnostics, not for hot loops.
    ///
    /// # Panics
    /// If `k >= self.k()` or `n >= self.n()`.
    pub fn get(&self, k: usize, n: usize) -> f32 {
        assert!(
            k < self.k && n < self.n,
            "({k}, {n}) outside {}x{}",
            self.k,
            self.n
        );
        let bytes: &[u8] = bytemuck::cast_slice(&self.data);
        let (p, j) = (n / NR, n % NR);
        let base = p * self.kp() * NR;
        let two = |i: usize| [bytes[i * 2], bytes[i * 2 + 1]];
        match self.dtype {
            WeightDtype::F32 => {
                let i = (base + k * NR + j) * 4;
                f32::from_le_bytes(bytes[i..i + 4].try_into().expect("4 bytes"))
            }
            WeightDtype::F16 => f16::from_le_bytes(two(base + k * NR + j)).to_f32(),
            WeightDtype::Bf16 => {
                bf16::from_le_bytes(two(base + (k / 2) * 2 * NR + j * 2 + k % 2)).to_f32()
            }
        }
    }
}

fn check_len(what: &'static str, found: usize, rows: usize, cols: usize) -> Result<(), GemmError> {
    match rows.checked_mul(cols) {
        Some(expected) if expected == found => Ok(()),
        _ => Err(GemmError::WeightLength {
            what,
            rows,
            cols,
            found,
        }),
    }
}
