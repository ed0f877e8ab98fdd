//! The microkernel interface every dispatch path implements, and the shared `2^x` polynomials.

use super::KEY_BLOCK;

/// Query rows one microkernel call handles (the score tile is `MR x KEY_BLOCK`).
pub(super) const MR: usize = 6;

/// `2^f` on `[-0.5, 0.5]`, degree 5, relative error ~1.1e-7 (least squares on Chebyshev nodes,
/// constant term fixed to 1): the f32 paths.
pub(super) const EXP2_F32: [f32; 6] = [
    1.0,
    0.693_146_9,
    0.240_222_38,
    0.055_508_93,
    0.009_671_698,
    0.001_321_867_2,
];

/// `2^f` on `[-0.5, 0.5]`, degree 3, relative error ~1.2e-4 (far below bf16's 3.9e-3 step): the
/// bf16 path, whose probabilities are rounded to bf16 anyway.
pub(super) const EXP2_BF16: [f32; 4] = [1.0, 0.693_368_6, 0.242_217_84, 0.054_592_825];

/// Exponents below this give exactly zero (masked keys have score `-inf`).
pub(super) const EXP2_FLOOR: f32 = -200.0;

/// The most one row's probabilities of one key block may add up to in the fused pass
/// ([`Kernel::scores_exp`]), `2^16`: so no probability exceeds it either (they are all positive),
/// sums over millions of keys and the running output stay far from f32 overflow, and a row's
/// reference maximum only has to move when a block's scores jump well above it (almost never
/// after the first block; a false alarm only costs the two-pass redo).
pub(super) const MAX_BLOCK_SUM: f32 = 65536.0;

/// One dispatch path's microkernels over the packed workspace (see `pack.rs` for the layouts).
///
/// All pointers are into the packed workspace or the task's score tile; `n` (keys in the block)
/// is a positive multiple of 64 and at most `KEY_BLOCK`; `rows` is in `1..=MR`; score rows are
/// `KEY_BLOCK` words apart.
pub(super) trait Kernel {
    /// Keys per packed V row (1 for f32, 2 for bf16 pairs).
    const V_KEYS_PER_ROW: usize;

    /// Writes `s[r][j] = c * (q_r . k_j) + bias[j]` for `rows` query rows (`q_row` words apart)
    /// and the `n` keys of the K panels at `k`.
    ///
    /// # Safety
    /// The pointers must cover the stated extents and the CPU must support the path.
    #[allow(clippy::too_many_arguments)]
    unsafe fn scores(
        q: *const f32,
        q_row: usize,
        rows: usize,
        k: *const f32,
        n: usize,
        c: f32,
        bias: *const f32,
        s: *mut f32,
    );

    /// The fused pass for rows whose reference maximum is already known: writes the
    /// probabilities `p[r][j] = 2^(c * (q_r . k_j) + bias[j] - base[r])` (in the format `pv`
    /// reads) and adds each row's sum of them to `sums[r]`. Returns `false`, leaving `sums`
    /// unchanged, when some row's sum exceeds [`MAX_BLOCK_SUM`] or is NaN (the caller then redoes
    /// the block with [`Kernel::scores`]). Every `base[r]` (`r < rows`) must be finite; when
    /// `masked` is false every bias word is 0 (no masked key in the block) and may be skipped.
    ///
    /// The default runs [`Kernel::scores`] and [`Kernel::exp_row`] in turn.
    ///
    /// # Safety
    /// As for [`Kernel::scores`].
    #[allow(clippy::too_many_arguments)]
    unsafe fn scores_exp(
        q: *const f32,
        q_row: usize,
        rows: usize,
        k: *const f32,
        n: usize,
        c: f32,
        bias: *const f32,
        masked: bool,
        base: &[f32; MR],
        sums: &mut [f32; MR],
        s: *mut f32,
    ) -> bool {
        let _ = masked;
        let mut block = [0.0f32; MR];
        // SAFETY: the caller's contract is that of `scores`; row `r < rows` of the tile holds
        // `n` scores.
        unsafe {
            Self::scores(q, q_row, rows, k, n, c, bias, s);
            for (r, (&b, total)) in base.iter().zip(&mut block).enumerate().take(rows) {
                *total = Self::exp_row(s.add(r * KEY_BLOCK), n, b);
            }
        }
        commit_block_sums(rows, &block, sums)
    }

    /// The maximum of `n` scores.
    ///
    /// # Safety
    /// `s` must hold `n` values and the CPU must support the path.
    unsafe fn row_max(s: *const f32, n: usize) -> f32;

    /// Replaces `n` scores by `p = 2^(s - base)` (in the format `pv` reads) and returns their sum.
    ///
    /// # Safety
    /// `s` must hold `n` values and the CPU must support the path.
    unsafe fn exp_row(s: *mut f32, n: usize, base: f32) -> f32;

    /// `o_r = alpha_r * o_r + sum_j p[r][j] v_j` for `rows` output rows of `head_dim` values
    /// (`o_stride` apart) and the `n` keys of the packed V rows at `v` (`dh16` words apart).
    ///
    /// # Safety
    /// The pointers must cover the stated extents and the CPU must support the path.
    #[allow(clippy::too_many_arguments)]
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
    );
}

/// Adds the first `rows` block sums to `sums` when none exceeds [`MAX_BLOCK_SUM`] or is NaN;
/// otherwise leaves `sums` unchanged and returns `false`.
#[inline]
pub(super) fn commit_block_sums(rows: usize, block: &[f32; MR], sums: &mut [f32; MR]) -> bool {
    if block[..rows]
        .iter()
        .any(|x| x.is_nan() || *x > MAX_BLOCK_SUM)
    {
        return false;
    }
    for (total, x) in sums.iter_mut().zip(block).take(rows) {
        *total += x;
    }
    true
}
