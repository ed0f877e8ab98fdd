//! Goto/BLIS blocking and threading: output blocks of MC x NC in parallel, K in blocks of KC.
//!
//! Each rayon task owns one MC x NC block of C. For every KC block of K it packs the block's rows
//! of A (a thread-local buffer, grown once per thread and reused), then runs the microkernel over
//! the block's tiles, weight panel group by group. Accumulators between K blocks are parked in a
//! thread-local scratch block, so C is written exactly once, by the epilogue of the last K block
//! (which is what makes `C += ...` in place possible). Every element's K reduction runs in the same
//! order whatever the blocking and the number of threads, so results are bit-identical for any
//! pool size.
//!
//! Where the time went (1296 x 768 x 3072, Zen 4, see `examples/kernels.rs`): with NC = 384 each
//! row block of A was packed 8 times and C written by tiles of 256-long K slices, which cost more
//! than the microkernel's own losses (it reaches ~0.99 of the FMA peak on L1-resident operands).
//! So K blocks are as deep as the model's usual K (768), NC is as wide as the thread count allows
//! (A is packed once per task), and the last K block prefetches its C lines.

use std::cell::RefCell;

use rayon::prelude::*;

use super::pack::{ActivationElem, PackJob, PackedA, pack_a};
use super::packed::{Line, PackedWeights, WeightDtype, zeroed_lines};
use super::tile::{Microkernel, Tile, TileEpilogue, W_BF16, W_F32};
use super::{Epilogue, NR, Residual, scalar};
use crate::Isa;

/// K block of the AVX-512 and scalar paths: the depth of one microkernel call (even). Deeper
/// blocks measured faster up to the model's K = 768 (fewer tile calls and C passes); 3072-deep
/// layers run in 4 blocks. The AVX2 path uses its own, shallower block (`avx2::KC`).
pub(crate) const KC: usize = 768;
/// Rows of C per task (a multiple of every path's MR).
pub(crate) const MC: usize = 144;
/// The most columns of C per task (a multiple of two panels). Wider tasks pack A fewer times;
/// at K > KC the parked accumulators of a task take MC x NC x 4 bytes (864 KiB) of L2.
pub(crate) const NC_MAX: usize = 1536;

/// The microkernel of one (path, weight type): tile shape, A packing, the functions.
struct Choice {
    /// Rows per tile.
    mr: usize,
    /// Weight panels per tile of `kernel`.
    panels: usize,
    /// Calls per tile, one per column part (`Tile::part`): the driver runs each part over all
    /// row tiles before the next, so a part's weights stay in L1.
    parts: usize,
    /// K block (even).
    kc: usize,
    packed_a: PackedA,
    /// Whether the kernels read A in place when it needs no conversion (Tile's strides).
    in_place: bool,
    kernel: Microkernel,
    /// The one-panel kernel for a last panel that does not fill a tile of `panels`.
    edge: Microkernel,
}

fn choose(isa: Isa, dtype: WeightDtype) -> Choice {
    let f32a = |mr, panels, in_place, kernel, edge| Choice {
        mr,
        panels,
        parts: 1,
        kc: KC,
        in_place,
        packed_a: if dtype == WeightDtype::Bf16 {
            PackedA::F32RoundedBf16
        } else {
            PackedA::F32
        },
        kernel,
        edge,
    };
    #[cfg(target_arch = "x86_64")]
    {
        use super::{avx2, avx512};
        const R: usize = avx512::MR;
        const P: usize = avx512::PANELS;
        match (isa, dtype) {
            (Isa::Avx512Bf16, WeightDtype::Bf16) => {
                return Choice {
                    mr: R,
                    panels: P,
                    parts: 1,
                    kc: KC,
                    packed_a: PackedA::Bf16,
                    in_place: true,
                    kernel: avx512::kernel_dpbf16::<R, P>,
                    edge: avx512::kernel_dpbf16::<R, 1>,
                };
            }
            (Isa::Avx512, WeightDtype::Bf16) => {
                let (kernel, edge) = (
                    avx512::kernel::<W_BF16, R, P> as Microkernel,
                    avx512::kernel::<W_BF16, R, 1> as Microkernel,
                );
                return f32a(R, P, true, kernel, edge);
            }
            (Isa::Avx512 | Isa::Avx512Bf16, _) => {
                let (kernel, edge) = (
                    avx512::kernel::<W_F32, R, P> as Microkernel,
                    avx512::kernel::<W_F32, R, 1> as Microkernel,
                );
                return f32a(R, P, true, kernel, edge);
            }
            (Isa::Avx2, _) => {
                let kernel: Microkernel = match dtype {
                    WeightDtype::F32 | WeightDtype::F16 => avx2::kernel::<W_F32>,
                    WeightDtype::Bf16 => avx2::kernel::<W_BF16>,
                };
                return Choice {
                    parts: avx2::PARTS,
                    kc: avx2::KC,
                    ..f32a(avx2::MR, 1, true, kernel, kernel)
                };
            }
            _ => {}
        }
    }
    let kernel: Microkernel = match dtype {
        WeightDtype::F32 | WeightDtype::F16 => scalar::kernel::<W_F32>,
        WeightDtype::Bf16 => scalar::kernel::<W_BF16>,
    };
    f32a(scalar::MR, 1, false, kernel, kernel)
}

/// The per-thread buffers: the packed A block, the parked accumulators, the widened f16 slices
/// and the staging rows of A conversions.
#[derive(Default)]
struct Workspace {
    a: Vec<Line>,
    acc: Vec<Line>,
    /// The f16 weight slices of one panel group widened to f32, shared by the group's tiles.
    wide: Vec<Line>,
    stage: Vec<Line>,
}

thread_local! {
    static WORKSPACE: RefCell<Workspace> = RefCell::new(Workspace::default());
}

/// Grows `buf` to at least `bytes` (never shrinks: allocation happens once per thread and size).
fn grow(buf: &mut Vec<Line>, bytes: usize) -> &mut [u8] {
    if buf.len() * 64 < bytes {
        *buf = zeroed_lines(bytes);
    }
    &mut bytemuck::cast_slice_mut(buf.as_mut_slice())[..bytes]
}

/// A raw pointer that may cross threads (each task writes a disjoint block of C).
#[derive(Clone, Copy)]
struct SendPtr(*mut f32);
// SAFETY: tasks write disjoint blocks of C through it; the borrow of C outlives the parallel loop.
unsafe impl Send for SendPtr {}
// SAFETY: as above.
unsafe impl Sync for SendPtr {}

/// A checked problem: `C[M, N] = epilogue(A[M, K] x W)`.
pub(crate) struct Problem<'a, T> {
    pub m: usize,
    pub a: &'a [T],
    pub lda: usize,
    pub w: &'a PackedWeights,
    pub ldc: usize,
    pub epi: &'a Epilogue<'a>,
}

/// The columns per task for `n` columns, `row_blocks` row blocks and `threads` threads: as wide
/// as [`NC_MAX`] allows, then narrower while the last round of tasks would leave more than a
/// tenth of the threads' time idle (the split never changes results, only who computes what).
fn columns_per_task(n: usize, row_blocks: usize, threads: usize, unit: usize) -> usize {
    let units = n.div_ceil(unit);
    let mut col_blocks = n.div_ceil(NC_MAX);
    let idle = |tasks: usize| tasks.div_ceil(threads) * threads * 10 > tasks * 11;
    while threads > 1 && col_blocks < units && idle(row_blocks * col_blocks) {
        col_blocks += 1;
    }
    units.div_ceil(col_blocks) * unit
}

/// Runs a validated problem on `isa` in the current rayon pool.
pub(crate) fn run<T: ActivationElem>(isa: Isa, p: &Problem<'_, T>, c: &mut [f32]) {
    let (m, n) = (p.m, p.w.n());
    if m == 0 || n == 0 {
        return;
    }
    let choice = choose(isa, p.w.dtype());
    let row_blocks = m.div_ceil(MC);
    let threads = rayon::current_num_threads();
    let nc = columns_per_task(n, row_blocks, threads, choice.panels * NR);
    let c_ptr = SendPtr(c.as_mut_ptr());
    let col_blocks = n.div_ceil(nc);
    let tasks = row_blocks * col_blocks;
    let task = |t: usize| {
        let block = Block {
            i0: (t / col_blocks) * MC,
            j0: (t % col_blocks) * nc,
            nc,
        };
        WORKSPACE.with_borrow_mut(|ws| {
            // SAFETY: the block lies inside C (validated dims) and no other task touches it.
            unsafe { run_block(isa, &choice, p, c_ptr, &block, ws) }
        });
    };
    if tasks == 1 {
        task(0);
    } else {
        (0..tasks).into_par_iter().for_each(task);
    }
}

/// One task's block of C: rows from `i0` (at most MC), columns from `j0` (at most `nc`).
struct Block {
    i0: usize,
    j0: usize,
    nc: usize,
}

/// One block of C.
///
/// # Safety
/// `c` must be the validated C of `p`, and the block must be written by no one else meanwhile.
unsafe fn run_block<T: ActivationElem>(
    isa: Isa,
    choice: &Choice,
    p: &Problem<'_, T>,
    c: SendPtr,
    block: &Block,
    ws: &mut Workspace,
) {
    let (k, n) = (p.w.k(), p.w.n());
    let (i0, j0) = (block.i0, block.j0);
    let kp = p.w.kp();
    let rows = MC.min(p.m - i0);
    let row_panels = rows.div_ceil(choice.mr);
    let col_panels = block.nc.min(n - j0).div_ceil(NR);
    let kc = choice.kc;
    let k_blocks = kp.div_ceil(kc).max(1);
    let esize = choice.packed_a.size();
    let tile_len = choice.mr * choice.panels * NR;
    let col_groups = col_panels.div_ceil(choice.panels);
    let acc_bytes = if k_blocks > 1 {
        row_panels * col_groups * tile_len * 4
    } else {
        0
    };
    let acc = grow(&mut ws.acc, acc_bytes).as_mut_ptr() as *mut f32;
    let panel_bytes = kp * NR * p.w.dtype().size();
    for kb_index in 0..k_blocks {
        let k0 = kb_index * kc;
        let kb = kc.min(kp - k0);
        let valid = kb.min(k - k0);
        // Full row panels of a K block without padding read A where it is, when it needs no
        // conversion; the rest is packed.
        let in_place = choice.in_place && T::is_copy(choice.packed_a) && valid == kb;
        let direct_panels = if in_place { rows / choice.mr } else { 0 };
        let packed_rows = rows - direct_panels * choice.mr;
        let abuf = grow(
            &mut ws.a,
            packed_rows.div_ceil(choice.mr) * choice.mr * kb * esize,
        );
        if packed_rows > 0 {
            let job = PackJob {
                isa,
                kind: choice.packed_a,
                mr: choice.mr,
                i0: i0 + direct_panels * choice.mr,
                rows: packed_rows,
                k0,
                valid,
                kb,
                stage: grow(&mut ws.stage, choice.mr * kb * esize),
            };
            pack_a(job, p, abuf);
        }
        let a_of = |ip: usize| -> (*const u8, usize, usize) {
            if ip < direct_panels {
                let elem = std::mem::size_of::<T>();
                let row = &p.a[(i0 + ip * choice.mr) * p.lda + k0..];
                (row.as_ptr() as *const u8, 4, p.lda * elem)
            } else {
                let panel = (ip - direct_panels) * choice.mr * kb * esize;
                (abuf[panel..].as_ptr(), choice.mr * 4, 4)
            }
        };
        for group in 0..col_groups {
            let first_panel = group * choice.panels;
            let panels = choice.panels.min(col_panels - first_panel);
            let n0 = j0 + first_panel * NR;
            let mut b = p.w.panel_ptr(n0 / NR, k0);
            let mut panel_stride = panel_bytes;
            if p.w.dtype() == WeightDtype::F16 {
                b = widen_f16(b, kb, panels, panel_bytes, &mut ws.wide);
                panel_stride = kb * NR * 4;
            }
            let kernel = if panels == choice.panels {
                choice.kernel
            } else {
                choice.edge
            };
            for (part, ip) in
                (0..choice.parts).flat_map(|part| (0..row_panels).map(move |ip| (part, ip)))
            {
                let r0 = i0 + ip * choice.mr;
                let (a, a_unit, a_row) = a_of(ip);
                if group == 0 && part == 0 && ip + 1 < direct_panels {
                    // The first pass over in-place rows of A reads them from memory: fetch the
                    // next tile's rows into L2 while this one computes.
                    let (next, _, row) = a_of(ip + 1);
                    prefetch_rows(next, choice.mr, row, kb * std::mem::size_of::<T>());
                }
                let tile = Tile {
                    kb,
                    a,
                    a_unit,
                    a_row,
                    b,
                    panel_stride,
                    rows: choice.mr.min(p.m - r0),
                    cols: (panels * NR).min(n - n0),
                    part,
                    // Only dereferenced with more than one K block, where the scratch holds
                    // every tile of the block.
                    acc: acc.wrapping_add((group * row_panels + ip) * tile_len),
                    load_acc: kb_index > 0,
                    last: kb_index + 1 == k_blocks,
                    // SAFETY: (r0, n0) lies inside C and the epilogue's inputs (validated).
                    epi: unsafe { tile_epilogue(p, c, r0, n0) },
                };
                // SAFETY: the tile's pointers cover what it describes; `choice` matches `isa`,
                // which the caller checked is supported.
                unsafe { kernel(&tile) };
            }
        }
    }
}

/// Prefetches `rows` rows of `bytes` bytes, `stride` bytes apart from `start`, into L2.
fn prefetch_rows(start: *const u8, rows: usize, stride: usize, bytes: usize) {
    #[cfg(target_arch = "x86_64")]
    for r in 0..rows {
        let row = start.wrapping_add(r * stride) as *const i8;
        for line in (0..bytes).step_by(64) {
            // SAFETY: a prefetch never faults (and these bytes lie inside A anyway).
            unsafe {
                std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T1 }>(
                    row.wrapping_add(line),
                )
            };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (start, rows, stride, bytes);
}

/// Widens the f16 weight slices at `b` (`kb` rows of `panels` panels, `panel_bytes` apart) into
/// `buf` as f32, same layout with panels `kb * NR * 4` bytes apart, and returns the f32 slices:
/// the conversion is paid once per slice, not once per tile.
fn widen_f16(
    b: *const u8,
    kb: usize,
    panels: usize,
    panel_bytes: usize,
    buf: &mut Vec<Line>,
) -> *const u8 {
    use half::slice::HalfFloatSliceExt;
    let len = kb * NR;
    if len == 0 {
        return b;
    }
    let dst: &mut [f32] = bytemuck::cast_slice_mut(grow(buf, panels * len * 4));
    for (p, dst) in dst.chunks_exact_mut(len).enumerate() {
        // SAFETY: each of the `panels` panels holds at least `kb` rows of NR f16 from
        // `b + p * panel_bytes` on (PackedWeights' layout), and packed buffers are 64-byte
        // aligned with even panel sizes, so every start is 2-byte aligned.
        let src =
            unsafe { std::slice::from_raw_parts(b.add(p * panel_bytes) as *const half::f16, len) };
        src.convert_to_f32_slice(dst);
    }
    dst.as_ptr() as *const u8
}

/// The epilogue of the tile at `(r0, n0)`, as raw pointers.
///
/// # Safety
/// `(r0, n0)` must lie inside the validated C of `p`.
unsafe fn tile_epilogue<T>(p: &Problem<'_, T>, c: SendPtr, r0: usize, n0: usize) -> TileEpilogue {
    let e = p.epi;
    let at = |v: Option<&[f32]>| v.map_or(std::ptr::null(), |v| v[n0..].as_ptr());
    // SAFETY: the offset stays inside C (caller's contract).
    let c_tile = unsafe { c.0.add(r0 * p.ldc + n0) };
    let (res, res_ld) = match e.residual {
        Residual::None => (std::ptr::null(), 0),
        Residual::Matrix { data, ld } => (data[r0 * ld + n0..].as_ptr(), ld),
        Residual::InPlace => (c_tile as *const f32, p.ldc),
    };
    TileEpilogue {
        bias: at(e.bias),
        scale: at(e.scale),
        shift: at(e.shift),
        act: e.activation,
        res,
        res_ld,
        c: c_tile,
        ldc: p.ldc,
    }
}
