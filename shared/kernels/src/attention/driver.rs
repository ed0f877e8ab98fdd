//! The tiled online-softmax loop: tasks over (head, query block), key blocks inside.

use rayon::prelude::*;

use super::kernel::{Kernel, MR};
use super::pack::{Format, Layout};
use super::{Attention, TokensMut};
use crate::Isa;

/// Query rows per task (a multiple of the microkernel's rows). Each key block is reused from L2
/// by all of them.
pub const QUERY_BLOCK: usize = 192;

/// Keys per block: the score tile of one microkernel call is `6 x KEY_BLOCK` f32 (12 KiB, in L1).
pub const KEY_BLOCK: usize = 512;

/// The output base pointer, shared by tasks that write disjoint elements.
#[derive(Clone, Copy)]
struct OutPtr(*mut f32);

// SAFETY: tasks write disjoint (row, head) blocks of the output only (see `run`).
unsafe impl Send for OutPtr {}
// SAFETY: as above; the pointer is never read through concurrently with a write to the same place.
unsafe impl Sync for OutPtr {}

impl OutPtr {
    /// The pointer (a method, so closures capture the whole `Sync` wrapper).
    fn get(self) -> *mut f32 {
        self.0
    }
}

/// Runs the packed problem on the current rayon pool, writing `out`.
pub(super) fn run(
    attn: &Attention,
    isa: Isa,
    layout: &Layout,
    workspace: &[f32],
    out: TokensMut<'_>,
) {
    match (isa, layout.format) {
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512Bf16, Format::Bf16Pairs) => {
            run_with::<super::x86_bf16::Bf16>(attn, layout, workspace, out)
        }
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512 | Isa::Avx512Bf16, _) => {
            run_with::<super::x86_avx512::Avx512>(attn, layout, workspace, out)
        }
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx2, _) => run_with::<super::x86_avx2::Avx2>(attn, layout, workspace, out),
        _ => run_with::<super::scalar::Scalar>(attn, layout, workspace, out),
    }
}

fn run_with<K: Kernel>(attn: &Attention, layout: &Layout, workspace: &[f32], out: TokensMut<'_>) {
    let blocks = attn.queries.div_ceil(QUERY_BLOCK);
    let o = OutPtr(out.data.as_mut_ptr());
    let o_stride = out.row_stride;
    (0..attn.heads * blocks).into_par_iter().for_each(|t| {
        let (head, block) = (t / blocks, t % blocks);
        let q0 = block * QUERY_BLOCK;
        let rows = QUERY_BLOCK.min(attn.queries - q0);
        // SAFETY: `validate` checked that `out` holds `(queries - 1) * o_stride + heads * head_dim`
        // elements, so rows `q0..q0 + rows`, columns `head * head_dim..` are in bounds; each task
        // owns a distinct (head, block) pair, so no two tasks write the same element, and `out` is
        // mutably borrowed for the whole parallel loop.
        unsafe {
            let o = o.get().add(q0 * o_stride + head * attn.head_dim);
            task::<K>(attn, layout, workspace, head, q0, rows, o, o_stride);
        }
    });
}

/// One (head, query block) task.
///
/// # Safety
/// `o` must point at the task's first output element, with `rows` rows `o_stride` apart, each of
/// `head_dim` writable elements no other thread touches; the CPU must support `K`.
#[allow(clippy::too_many_arguments)]
unsafe fn task<K: Kernel>(
    attn: &Attention,
    l: &Layout,
    workspace: &[f32],
    head: usize,
    q0: usize,
    rows: usize,
    o: *mut f32,
    o_stride: usize,
) {
    let dh = l.head_dim;
    let mut max = [f32::NEG_INFINITY; QUERY_BLOCK];
    let mut sum = [0.0f32; QUERY_BLOCK];
    let mut tile = [0.0f32; MR * KEY_BLOCK];
    let c = attn.scale * std::f32::consts::LOG2_E;
    let q = &workspace[head * l.q_head + q0 * l.q_row..][..rows * l.q_row];
    let k = &workspace[l.k_off + head * l.k_head..][..l.k_head];
    let v = &workspace[l.v_off + head * l.v_head..][..l.v_head];
    let bias = &workspace[l.bias_off..][..l.keys_pad];
    for r in 0..rows {
        // SAFETY: row `r < rows` of the task's output block (caller's contract).
        unsafe { std::slice::from_raw_parts_mut(o.add(r * o_stride), dh).fill(0.0) };
    }
    for kb in (0..l.keys_pad).step_by(KEY_BLOCK) {
        let n = KEY_BLOCK.min(l.keys_pad - kb);
        if bias[kb..kb + n].iter().all(|&b| b == f32::NEG_INFINITY) {
            // Every key of the block is masked: it would add exactly nothing.
            continue;
        }
        let masked = bias[kb..kb + n].iter().any(|&b| b != 0.0);
        let k_block = &k[kb * l.q_row..][..n * l.q_row];
        let v_block = &v[kb / K::V_KEYS_PER_ROW * l.dh16..][..n / K::V_KEYS_PER_ROW * l.dh16];
        for r0 in (0..rows).step_by(MR) {
            let mr = MR.min(rows - r0);
            let mut alpha = [1.0f32; MR];
            let mut base = [0.0f32; MR];
            base[..mr].copy_from_slice(&max[r0..r0 + mr]);
            let mut sums = [0.0f32; MR];
            let (q_rows, k_panels) = (q[r0 * l.q_row..].as_ptr(), k_block.as_ptr());
            let block_bias = bias[kb..].as_ptr();
            // The fused pass needs every row's reference maximum (finite once a valid key was
            // seen); it declines when a row's probabilities add up to more than `MAX_BLOCK_SUM`.
            // SAFETY: `q` holds `mr` rows of `q_row` words from `r0`, `k_block` the K panels of
            // `n` keys, `bias` `n` words, `tile` `MR * KEY_BLOCK` words; `n` is a multiple of 64
            // and at most KEY_BLOCK.
            let fused = base[..mr].iter().all(|b| b.is_finite())
                && unsafe {
                    K::scores_exp(
                        q_rows,
                        l.q_row,
                        mr,
                        k_panels,
                        n,
                        c,
                        block_bias,
                        masked,
                        &base,
                        &mut sums,
                        tile.as_mut_ptr(),
                    )
                };
            if fused {
                for (total, block_sum) in sum[r0..r0 + mr].iter_mut().zip(sums) {
                    *total += block_sum;
                }
            } else {
                // SAFETY: as above.
                unsafe {
                    K::scores(
                        q_rows,
                        l.q_row,
                        mr,
                        k_panels,
                        n,
                        c,
                        block_bias,
                        tile.as_mut_ptr(),
                    );
                }
                let rows = r0..r0 + mr;
                // SAFETY: the tile holds the scores of `mr` rows of `n` keys.
                unsafe {
                    two_pass::<K>(
                        &mut tile,
                        n,
                        &mut max[rows.clone()],
                        &mut sum[rows],
                        &mut alpha,
                    )
                };
            }
            // SAFETY: `tile` holds the probabilities of `mr` rows, `v_block` the packed V of `n`
            // keys; output rows `r0..r0 + mr` belong to this task (caller's contract).
            unsafe {
                K::pv(
                    tile.as_ptr(),
                    mr,
                    v_block.as_ptr(),
                    dh,
                    l.dh16,
                    n,
                    &alpha,
                    o.add(r0 * o_stride),
                    o_stride,
                );
            }
        }
    }
    for (r, &total) in sum.iter().enumerate().take(rows) {
        let inv = if total > 0.0 { 1.0 / total } else { 0.0 };
        // SAFETY: row `r < rows` of the task's output block (caller's contract).
        let row = unsafe { std::slice::from_raw_parts_mut(o.add(r * o_stride), dh) };
        row.iter_mut().for_each(|x| *x *= inv);
    }
}

/// The softmax step of one row group in two passes (block maximum, then probabilities): moves
/// each row's reference maximum to the block's when that is larger, rescaling the row's running
/// sum and setting its output weight `alpha`.
///
/// # Safety
/// Rows `0..max.len()` of `tile` (`KEY_BLOCK` words apart) must hold `n` scores each; the CPU
/// must support `K`.
unsafe fn two_pass<K: Kernel>(
    tile: &mut [f32; MR * KEY_BLOCK],
    n: usize,
    max: &mut [f32],
    sum: &mut [f32],
    alpha: &mut [f32; MR],
) {
    for (r, ((m, total), a)) in max.iter_mut().zip(sum).zip(alpha).enumerate() {
        let s = tile[r * KEY_BLOCK..][..n].as_mut_ptr();
        // SAFETY: `s` holds the `n` scores of row `r` (contract).
        let block_max = unsafe { K::row_max(s, n) };
        let old = *m;
        let new = old.max(block_max);
        // Until a valid key is seen the maximum stays -inf: subtract 0 instead, so every
        // probability (and the old output's weight) is exactly 0, never NaN.
        let base = if new == f32::NEG_INFINITY { 0.0 } else { new };
        *a = if old == base {
            1.0
        } else {
            (old - base).exp2()
        };
        // SAFETY: as above.
        let block_sum = unsafe { K::exp_row(s, n, base) };
        *total = *total * *a + block_sum;
        *m = new;
    }
}
