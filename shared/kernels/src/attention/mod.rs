//! Tiled flash-style multi-head attention (online softmax, no full score matrix).
//!
//! `out = softmax(scale * Q K^T + mask) V`, per head, computed one tile at a time: a block of query
//! rows meets one block of [`KEY_BLOCK`] keys, the score tile (a few query rows by 512 keys, in L1)
//! goes through an online softmax (running maximum and sum of exponentials per query row, the
//! running output rescaled when the maximum grows), then straight into the `P V` product. Scores
//! are kept in the base-2 domain with `scale * log2(e)` folded into the score, so the exponential is
//! a cheap `2^x`.
//!
//! The maximum a row's probabilities are taken against is a *reference* maximum: the largest score
//! of the first key block with a valid key, moved only when a later block's probabilities against
//! it add up to more than `2^16` (its scores jumped well above it). So after the first block a
//! row group's scores go straight from the dot-product registers through `2^(s - m)` into the tile
//! in one fused pass (no second pass for the block maximum, no rescaling of the running output); a
//! block that jumps higher is redone in two passes (block maximum first), moving the reference.
//! The result is the same softmax (the probabilities and their sum share the factor `2^m`), never
//! overflows (no probability exceeds `2^16`), and stays deterministic (the reference depends on the
//! data only).
//!
//! # Layouts
//! Every matrix is a row-major token matrix ([`Tokens`]): row `i` starts at `i * row_stride` and
//! holds `heads * head_dim` elements, head `h` at columns `h * head_dim .. (h + 1) * head_dim`.
//! Strides let a fused QKV projection `[N, 3 * H * Dh]` be read in place: `Q = Tokens::new(&qkv,
//! 3 * H * Dh)`, `K = Tokens::new(&qkv[H * Dh..], 3 * H * Dh)`, `V = Tokens::new(&qkv[2 * H *
//! Dh..], 3 * H * Dh)`. The output (always f32) is a token matrix with its own stride; each call
//! overwrites its `heads * head_dim` columns of every query row and nothing else.
//!
//! # Precision
//! Inputs are f32 or [`bf16`]. [`Precision::F32`] computes in f32 (bf16 inputs are widened
//! exactly). [`Precision::Bf16`] rounds Q, K and V to bf16 when they are packed; on
//! [`Isa::Avx512Bf16`] both products run on `vdpbf16ps` (the probabilities are rounded to bf16
//! too), on every other path the rounded values are multiplied in f32. Accumulation and the softmax
//! are f32 everywhere.
//!
//! # Workspace
//! Each call packs Q, K and V once into a caller-provided workspace of
//! [`Attention::workspace_len`] f32 words (K transposed into 16-key panels, V into rows padded to
//! 16 columns, bf16 pairs interleaved for `vdpbf16ps`, plus one additive mask bias per key).
//! Nothing is allocated on the hot path. The size grows linearly in `heads * (queries + keys) *
//! head_dim`.
//!
//! # Masking
//! [`KeyMask::Valid`] marks each key valid (`true`) or masked (`false`); [`KeyMask::Length`] keeps
//! only the first `n` keys (padded batches; the padding is never read). Masked keys contribute
//! nothing: their K and V are never read, so garbage (even NaN) in masked rows does not leak. A
//! query whose every key is masked, and every query when there are no keys, outputs zeros.
//! Key blocks whose every key is masked are skipped, so long masked runs cost (almost) nothing.
//!
//! # Threading and determinism
//! Work is split into (head, block of [`QUERY_BLOCK`] queries) tasks on the current rayon pool.
//! Each output row is reduced over keys in a fixed order by one task, so the result is
//! bit-identical whatever the thread count (for a given [`Isa`]).
//!
//! # Example
//! ```
//! use flowssc_kernels::Isa;
//! use flowssc_kernels::attention::{Attention, KeyMask, Tokens, TokensMut};
//!
//! let (heads, head_dim, tokens) = (2, 8, 5);
//! let width = heads * head_dim;
//! let qkv: Vec<f32> = (0..tokens * 3 * width).map(|i| (i as f32 * 0.37).sin()).collect();
//! let mut out = vec![0.0f32; tokens * width];
//! let attn = Attention::new(heads, head_dim, tokens, tokens);
//! let mut workspace = vec![0.0f32; attn.workspace_len(Isa::active())];
//! let stride = 3 * width;
//! attn.run(
//!     Isa::active(),
//!     Tokens::new(&qkv, stride),
//!     Tokens::new(&qkv[width..], stride),
//!     Tokens::new(&qkv[2 * width..], stride),
//!     KeyMask::All,
//!     TokensMut::new(&mut out, width),
//!     &mut workspace,
//! )
//! .unwrap();
//! ```

mod driver;
mod error;
mod kernel;
mod pack;
mod scalar;
#[cfg(target_arch = "x86_64")]
mod x86_avx2;
#[cfg(target_arch = "x86_64")]
mod x86_avx512;
#[cfg(target_arch = "x86_64")]
mod x86_bf16;

pub use driver::{KEY_BLOCK, QUERY_BLOCK};
pub use error::AttentionError;
pub use half::bf16;

use crate::Isa;
use pack::Layout;

/// An input element type: f32 or bf16.
pub trait Element: Copy + Send + Sync + 'static {
    /// The value as f32 (exact for both types).
    fn to_f32(self) -> f32;

    /// The bits of the value rounded to bf16 (round to nearest even; exact for bf16).
    fn to_bf16_bits(self) -> u16;
}

impl Element for f32 {
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self
    }

    #[inline(always)]
    fn to_bf16_bits(self) -> u16 {
        bf16::from_f32(self).to_bits()
    }
}

impl Element for bf16 {
    #[inline(always)]
    fn to_f32(self) -> f32 {
        bf16::to_f32(self)
    }

    #[inline(always)]
    fn to_bf16_bits(self) -> u16 {
        self.to_bits()
    }
}

/// The arithmetic the products run in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Precision {
    /// f32 products and accumulation.
    F32,
    /// Q, K, V (and, on `vdpbf16ps`, the probabilities) rounded to bf16; f32 accumulation.
    Bf16,
}

/// A read-only row-major token matrix: row `i` starts at `data[i * row_stride]`.
#[derive(Clone, Copy, Debug)]
pub struct Tokens<'a, T> {
    data: &'a [T],
    row_stride: usize,
}

impl<'a, T> Tokens<'a, T> {
    /// Views `data` as rows `row_stride` elements apart (the slice may end right after the last
    /// row's used columns).
    pub fn new(data: &'a [T], row_stride: usize) -> Self {
        Tokens { data, row_stride }
    }
}

/// A writable row-major f32 token matrix: row `i` starts at `data[i * row_stride]`.
#[derive(Debug)]
pub struct TokensMut<'a> {
    data: &'a mut [f32],
    row_stride: usize,
}

impl<'a> TokensMut<'a> {
    /// Views `data` as rows `row_stride` elements apart.
    pub fn new(data: &'a mut [f32], row_stride: usize) -> Self {
        TokensMut { data, row_stride }
    }
}

/// Which keys every query may attend to.
#[derive(Clone, Copy, Debug)]
pub enum KeyMask<'a> {
    /// Every key is valid.
    All,
    /// One flag per key: `true` = valid, `false` = masked.
    Valid(&'a [bool]),
    /// Only the first `n` keys are valid (a padded batch); the rest are never read.
    Length(usize),
}

/// One multi-head attention problem: shapes, scale and precision.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Attention {
    /// Number of heads `H`.
    pub heads: usize,
    /// Head dimension `Dh`.
    pub head_dim: usize,
    /// Query rows `Nq`.
    pub queries: usize,
    /// Key (and value) rows `Nk`.
    pub keys: usize,
    /// Softmax scale applied to `Q K^T` (default `1 / sqrt(head_dim)`).
    pub scale: f32,
    /// Arithmetic of the products (default [`Precision::F32`]).
    pub precision: Precision,
}

impl Attention {
    /// A problem with the default scale `1 / sqrt(head_dim)` and f32 precision.
    pub fn new(heads: usize, head_dim: usize, queries: usize, keys: usize) -> Self {
        Attention {
            heads,
            head_dim,
            queries,
            keys,
            scale: 1.0 / (head_dim.max(1) as f32).sqrt(),
            precision: Precision::F32,
        }
    }

    /// Sets the softmax scale.
    pub fn with_scale(mut self, scale: f32) -> Self {
        self.scale = scale;
        self
    }

    /// Sets the precision of the products.
    pub fn with_precision(mut self, precision: Precision) -> Self {
        self.precision = precision;
        self
    }

    /// Columns of one token row used by all heads, `heads * head_dim`.
    pub fn width(&self) -> usize {
        self.heads * self.head_dim
    }

    /// Floating-point operations of one call, `4 * Nq * Nk * Dh * H` (both products).
    pub fn flops(&self) -> f64 {
        4.0 * self.queries as f64 * self.keys as f64 * self.head_dim as f64 * self.heads as f64
    }

    /// f32 words of workspace [`Attention::run`] needs on `isa` (enough for any key mask).
    ///
    /// With `Nk64 = ceil(Nk / 64) * 64`, `Dh2 = ceil(Dh / 2)`, `Dh16 = ceil(Dh / 16) * 16`:
    /// `H * (Nq * Dh + Nk64 * Dh + Nk64 * Dh16) + Nk64` for the f32 format, and
    /// `H * (Nq * Dh2 + Nk64 * Dh2 + Nk64 / 2 * Dh16) + Nk64` on [`Isa::Avx512Bf16`] with
    /// [`Precision::Bf16`] (bf16 pairs). For the 20,480 x 100,000 x 64 cross-attention that is
    /// about 56 MB (f32) or 28 MB (bf16).
    pub fn workspace_len(&self, isa: Isa) -> usize {
        Layout::new(self, isa, self.keys).total
    }

    /// Computes the attention of `q` over `k`, `v` into `out` (see the module documentation for
    /// layouts and masking).
    #[allow(clippy::too_many_arguments)]
    pub fn run<T: Element>(
        &self,
        isa: Isa,
        q: Tokens<'_, T>,
        k: Tokens<'_, T>,
        v: Tokens<'_, T>,
        mask: KeyMask<'_>,
        out: TokensMut<'_>,
        workspace: &mut [f32],
    ) -> Result<(), AttentionError> {
        self.validate(isa, &q, &k, &v, &mask, &out, workspace.len())?;
        let valid_keys = match mask {
            KeyMask::Length(n) => n,
            _ => self.keys,
        };
        let flags = match mask {
            KeyMask::Valid(flags) => Some(flags),
            _ => None,
        };
        let layout = Layout::new(self, isa, valid_keys);
        pack::pack(self, &layout, q, k, v, flags, workspace);
        driver::run(self, isa, &layout, workspace, out);
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn validate<T>(
        &self,
        isa: Isa,
        q: &Tokens<'_, T>,
        k: &Tokens<'_, T>,
        v: &Tokens<'_, T>,
        mask: &KeyMask<'_>,
        out: &TokensMut<'_>,
        workspace: usize,
    ) -> Result<(), AttentionError> {
        if !isa.is_supported() {
            return Err(AttentionError::Unsupported(isa));
        }
        if self.heads == 0 || self.head_dim == 0 {
            return Err(AttentionError::EmptyHeads {
                heads: self.heads,
                head_dim: self.head_dim,
            });
        }
        if !self.scale.is_finite() {
            return Err(AttentionError::Scale(self.scale));
        }
        let width = self.width();
        let matrices = [
            ("q", q.row_stride, q.data.len(), self.queries),
            ("k", k.row_stride, k.data.len(), self.keys),
            ("v", v.row_stride, v.data.len(), self.keys),
            ("out", out.row_stride, out.data.len(), self.queries),
        ];
        for (matrix, stride, len, rows) in matrices {
            if stride < width {
                return Err(AttentionError::RowStride {
                    matrix,
                    expected: width,
                    found: stride,
                });
            }
            let expected = if rows == 0 {
                0
            } else {
                (rows - 1) * stride + width
            };
            if len < expected {
                return Err(AttentionError::TooShort {
                    matrix,
                    rows,
                    expected,
                    found: len,
                });
            }
        }
        match *mask {
            KeyMask::Valid(flags) if flags.len() != self.keys => {
                return Err(AttentionError::MaskLength {
                    expected: self.keys,
                    found: flags.len(),
                });
            }
            KeyMask::Length(n) if n > self.keys => {
                return Err(AttentionError::KeyLength {
                    keys: self.keys,
                    found: n,
                });
            }
            _ => {}
        }
        let expected = self.workspace_len(isa);
        if workspace < expected {
            return Err(AttentionError::Workspace {
                expected,
                found: workspace,
            });
        }
        Ok(())
    }
}
