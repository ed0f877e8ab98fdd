//! The contract between the blocking driver and the microkernels: one output tile per call.

use super::epilogue::Activation;

/// Weight storage selector of a microkernel (const generic): f32.
pub(crate) const W_F32: u8 = 0;
/// Weight storage selector of a microkernel (const generic): bf16 pairs, widened to f32 in the
/// kernel (paths without `vdpbf16ps`).
pub(crate) const W_BF16: u8 = 2;

/// The epilogue with every pointer already offset to the tile's first row and column.
pub(crate) struct TileEpilogue {
    /// `bias[n0..]`, or null.
    pub bias: *const f32,
    /// `scale[n0..]`, or null.
    pub scale: *const f32,
    /// `shift[n0..]`, or null.
    pub shift: *const f32,
    /// The activation.
    pub act: Activation,
    /// The residual at `(r0, n0)`, or null; may alias `c` (in-place accumulate).
    pub res: *const f32,
    /// Row stride of `res`.
    pub res_ld: usize,
    /// C at `(r0, n0)`.
    pub c: *mut f32,
    /// Row stride of C.
    pub ldc: usize,
}

/// One microkernel call: `acc (+)= A_panel x B_slice` over `kb` (even) steps of K, then either
/// park the raw accumulators in `acc` (more K blocks follow) or apply the epilogue into C.
pub(crate) struct Tile {
    /// K steps in this block (even).
    pub kb: usize,
    /// A's rows for this tile: 4-byte unit `u` (an f32, or a bf16 pair for the `vdpbf16ps`
    /// kernel) of row `r` at byte `u * a_unit + r * a_row`. Packed panels (K-major: `a_unit =
    /// 4 mr`, `a_row = 4`) have zero rows past `rows` and zero columns past K; the AVX-512
    /// and AVX2 kernels may also get A in place (`a_unit = 4`, `a_row` = A's row stride in bytes), then
    /// with all `mr` rows and `kb` columns valid. The other kernels always get packed panels.
    pub a: *const u8,
    /// Bytes from one K unit of a row of A to the next.
    pub a_unit: usize,
    /// Bytes from one row of A to the next.
    pub a_row: usize,
    /// The first weight panel at this block's first K row (see `PackedWeights`); f16 panels
    /// arrive here already widened to f32 (same layout).
    pub b: *const u8,
    /// Bytes from one weight panel to the next at the same K row (kernels that cover several
    /// panels per tile read `b + p * panel_stride`).
    pub panel_stride: usize,
    /// Valid rows of the tile (`1..=mr`).
    pub rows: usize,
    /// Valid columns of the tile (`1..=32 * panels`).
    pub cols: usize,
    /// For kernels that compute one column part of a panel per call (AVX2: two 16-column
    /// parts), which part; 0 for kernels that cover whole panels.
    pub part: usize,
    /// Scratch tile of `mr x 32 * panels` f32 (row-major) for accumulators between K blocks.
    pub acc: *mut f32,
    /// Start from the accumulators parked in `acc` (not from zero).
    pub load_acc: bool,
    /// This is the last K block: apply the epilogue and write C.
    pub last: bool,
    /// Where and how to write C.
    pub epi: TileEpilogue,
}

/// A microkernel.
///
/// # Safety
/// Every pointer of the [`Tile`] must be valid for the extent the tile describes, and the CPU
/// must support the kernel's instruction set.
pub(crate) type Microkernel = unsafe fn(&Tile);
