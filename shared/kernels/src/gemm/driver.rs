//! Goto/BLIS blocking and threading: output blocks of MC x NC in parallel, K in blocks of KC.
//!
//! Each rayon task owns one MC x NC block of C. For every KC block of K it packs the block's rows
//! of A (a thread-local buffer, grown once per thread and reused), then runs the microkernel over
//! the block's tiles, weight panel by weight panel. Accumulators between K blocks are parked in a
//! thread-local scratch block, so C is written exactly once, by the epilogue of the last K block
//! (which is what makes `C += ...` in place possible). Every element's K reduction runs in the same
//! order whatever the number of threads, so results are bit-identical for any pool size.

use std::cell::RefCell;

use half::bf16;
use rayon::prelude::*;

use super::packed::{Line, PackedWeights, WeightDtype, zeroed_lines};
use super::tile::{Microkernel, Tile, TileEpilogue, W_BF16, W_F32};
use super::{Epilogue, NR, Residual, scalar};
use crate::Isa;

/// K block of the f32-compute kernels: the depth of one microkernel call (even). 128 (a weight
/// slice that fits L1 next to the A panel) measured no faster than 256 here, and costs more
/// accumulator parking at K = 3072.
pub(crate) const KC: usize = 256;
/// K block of the `vdpbf16ps` kernel.
pub(crate) const KC_BF16: usize = 256;
/// Rows of C per task (a multiple of every path's MR).
pub(crate) const MC: usize = 144;
/// Columns of C per task (a multiple of NR).
pub(crate) const NC: usize = 384;

/// How A is stored once packed.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum PackedA {
    /// f32, copied as is.
    F32,
    /// f32 holding values rounded to bf16 (bf16 weights on paths without `vdpbf16ps`).
    F32RoundedBf16,
    /// bf16, for `vdpbf16ps`.
    Bf16,
}

impl PackedA {
    fn size(self) -> usize {
        if self == PackedA::Bf16 { 2 } else { 4 }
    }
}

/// A source of activations: f32 or bf16 rows.
pub(crate) trait ActivationElem: Copy + Sync {
    /// Packs `src` (one row, K columns of this K block) into `dst` as `kind`.
    fn pack_row(src: &[Self], kind: PackedA, isa: Isa, dst: &mut [u8]);
}

impl ActivationElem for f32 {
    fn pack_row(src: &[f32], kind: PackedA, isa: Isa, dst: &mut [u8]) {
        match kind {
            PackedA::F32 => dst[..src.len() * 4].copy_from_slice(bytemuck::cast_slice(src)),
            PackedA::F32RoundedBf16 => {
                let out: &mut [f32] = bytemuck::cast_slice_mut(&mut dst[..src.len() * 4]);
                for (o, &v) in out.iter_mut().zip(src) {
                    *o = bf16::from_f32(v).to_f32();
                }
            }
            PackedA::Bf16 => {
                let out: &mut [u16] = bytemuck::cast_slice_mut(&mut dst[..src.len() * 2]);
                if isa == Isa::Avx512Bf16 {
                    // SAFETY: the caller selected this path only where the CPU supports it.
                    unsafe { super::avx512::f32_to_bf16_row(src, out) };
                } else {
                    for (o, &v) in out.iter_mut().zip(src) {
                        *o = bf16::from_f32(v).to_bits();
                    }
                }
            }
        }
    }
}

impl ActivationElem for bf16 {
    fn pack_row(src: &[bf16], kind: PackedA, _isa: Isa, dst: &mut [u8]) {
        if kind == PackedA::Bf16 {
            dst[..src.len() * 2].copy_from_slice(bytemuck::cast_slice(src));
        } else {
            let out: &mut [f32] = bytemuck::cast_slice_mut(&mut dst[..src.len() * 4]);
            for (o, &v) in out.iter_mut().zip(src) {
                *o = v.to_f32();
            }
        }
    }
}

/// The microkernel of one (path, weight type): rows per tile, A packing, the function.
struct Choice {
    mr: usize,
    kc: usize,
    packed_a: PackedA,
    kernel: Microkernel,
}

fn choose(isa: Isa, dtype: WeightDtype) -> Choice {
    let f32a = |mr, kernel| Choice {
        mr,
        kc: KC,
        packed_a: if dtype == WeightDtype::Bf16 {
            PackedA::F32RoundedBf16
        } else {
            PackedA::F32
        },
        kernel,
    };
    #[cfg(target_arch = "x86_64")]
    {
        use super::{avx2, avx512};
        let avx512 = |dtype| -> Microkernel {
            match dtype {
                WeightDtype::F32 | WeightDtype::F16 => avx512::kernel::<W_F32>,
                WeightDtype::Bf16 => avx512::kernel::<W_BF16>,
            }
        };
        match (isa, dtype) {
            (Isa::Avx512Bf16, WeightDtype::Bf16) => {
                return Choice {
                    mr: avx512::MR,
                    kc: KC_BF16,
                    packed_a: PackedA::Bf16,
                    kernel: avx512::kernel_dpbf16,
                };
            }
            (Isa::Avx512 | Isa::Avx512Bf16, _) => return f32a(avx512::MR, avx512(dtype)),
            (Isa::Avx2, _) => {
                let kernel: Microkernel = match dtype {
                    WeightDtype::F32 | WeightDtype::F16 => avx2::kernel::<W_F32>,
                    WeightDtype::Bf16 => avx2::kernel::<W_BF16>,
                };
                return f32a(avx2::MR, kernel);
            }
            _ => {}
        }
    }
    let kernel: Microkernel = match dtype {
        WeightDtype::F32 | WeightDtype::F16 => scalar::kernel::<W_F32>,
        WeightDtype::Bf16 => scalar::kernel::<W_BF16>,
    };
    f32a(scalar::MR, kernel)
}

/// The per-thread buffers: the packed A block and the parked accumulators.
#[derive(Default)]
struct Workspace {
    a: Vec<Line>,
    acc: Vec<Line>,
    /// One f16 weight slice widened to f32, shared by the tiles of a column panel.
    wide: Vec<Line>,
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

/// Runs a validated problem on `isa` in the current rayon pool.
pub(crate) fn run<T: ActivationElem>(isa: Isa, p: &Problem<'_, T>, c: &mut [f32]) {
    let (m, n) = (p.m, p.w.n());
    if m == 0 || n == 0 {
        return;
    }
    let choice = choose(isa, p.w.dtype());
    let c_ptr = SendPtr(c.as_mut_ptr());
    let col_blocks = n.div_ceil(NC);
    let tasks = m.div_ceil(MC) * col_blocks;
    let task = |t: usize| {
        let (i0, j0) = ((t / col_blocks) * MC, (t % col_blocks) * NC);
        WORKSPACE.with_borrow_mut(|ws| {
            // SAFETY: the block lies inside C (validated dims) and no other task touches it.
            unsafe { run_block(isa, &choice, p, c_ptr, i0, j0, ws) }
        });
    };
    if tasks == 1 {
        task(0);
    } else {
        (0..tasks).into_par_iter().for_each(task);
    }
}

/// One MC x NC block of C at `(i0, j0)`.
///
/// # Safety
/// `c` must be the validated C of `p`, and the block must be written by no one else meanwhile.
unsafe fn run_block<T: ActivationElem>(
    isa: Isa,
    choice: &Choice,
    p: &Problem<'_, T>,
    c: SendPtr,
    i0: usize,
    j0: usize,
    ws: &mut Workspace,
) {
    let (k, n) = (p.w.k(), p.w.n());
    let kp = p.w.kp();
    let rows = MC.min(p.m - i0);
    let row_panels = rows.div_ceil(choice.mr);
    let col_panels = NC.min(n - j0).div_ceil(NR);
    let k_blocks = kp.div_ceil(choice.kc).max(1);
    let esize = choice.packed_a.size();
    let acc = grow(&mut ws.acc, row_panels * col_panels * choice.mr * NR * 4).as_mut_ptr();
    for kb_index in 0..k_blocks {
        let k0 = kb_index * choice.kc;
        let kb = choice.kc.min(kp - k0);
        let abuf = grow(&mut ws.a, row_panels * choice.mr * kb * esize);
        pack_a(isa, choice, p, i0, rows, k0, kb.min(k - k0), kb, abuf);
        for jp in 0..col_panels {
            let n0 = j0 + jp * NR;
            let mut b = p.w.panel_ptr(n0 / NR, k0);
            if p.w.dtype() == WeightDtype::F16 {
                b = widen_f16(b, kb, &mut ws.wide);
            }
            for ip in 0..row_panels {
                let r0 = i0 + ip * choice.mr;
                let tile_index = jp * row_panels + ip;
                let tile = Tile {
                    kb,
                    a: abuf[ip * choice.mr * kb * esize..].as_ptr(),
                    b,
                    rows: choice.mr.min(p.m - r0),
                    cols: NR.min(n - n0),
                    // SAFETY: inside the scratch block grown above for all its tiles.
                    acc: unsafe { (acc as *mut f32).add(tile_index * choice.mr * NR) },
                    load_acc: kb_index > 0,
                    last: kb_index + 1 == k_blocks,
                    // SAFETY: (r0, n0) lies inside C and the epilogue's inputs (validated).
                    epi: unsafe { tile_epilogue(p, c, r0, n0) },
                };
                // SAFETY: the tile's pointers cover what it describes; `choice` matches `isa`,
                // which the caller checked is supported.
                unsafe { (choice.kernel)(&tile) };
            }
        }
    }
}

/// Widens the f16 weight slice at `b` (`kb` rows of a panel) into `buf` as f32, same layout,
/// and returns the f32 slice: the conversion is paid once per slice, not once per tile.
fn widen_f16(b: *const u8, kb: usize, buf: &mut Vec<Line>) -> *const u8 {
    use half::slice::HalfFloatSliceExt;
    let len = kb * NR;
    // SAFETY: a panel holds at least `kb` rows of NR f16 from `b` on (PackedWeights' layout),
    // and packed buffers are 64-byte aligned, so `b` is 2-byte aligned.
    let src = unsafe { std::slice::from_raw_parts(b as *const half::f16, len) };
    let dst: &mut [f32] = bytemuck::cast_slice_mut(grow(buf, len * 4));
    src.convert_to_f32_slice(dst);
    dst.as_ptr() as *const u8
}

/// Packs rows `i0..i0 + rows`, columns `k0..k0 + valid` of A into `dst` as panels of MR rows,
/// K-major: 4-byte unit `u` (an f32, or a bf16 pair) of row `r` at `(u * mr + r) * 4` within its
/// panel of `mr * kb` elements. Padding rows and columns are zero.
#[allow(clippy::too_many_arguments)]
fn pack_a<T: ActivationElem>(
    isa: Isa,
    choice: &Choice,
    p: &Problem<'_, T>,
    i0: usize,
    rows: usize,
    k0: usize,
    valid: usize,
    kb: usize,
    dst: &mut [u8],
) {
    let mr = choice.mr;
    let esize = choice.packed_a.size();
    let units = kb * esize / 4;
    if units == 0 {
        return;
    }
    let dst: &mut [u32] = bytemuck::cast_slice_mut(dst);
    // The panel's rows converted (or copied) side by side, then interleaved K-major with
    // contiguous writes.
    let mut rows_buf = [[0u32; if KC > KC_BF16 { KC } else { KC_BF16 }]; MAX_MR];
    for (panel_index, panel) in dst.chunks_exact_mut(mr * units).enumerate() {
        let first = panel_index * mr;
        for (r, row) in rows_buf.iter_mut().enumerate().take(mr) {
            let row = &mut row[..units];
            if first + r < rows {
                let start = (i0 + first + r) * p.lda + k0;
                let bytes: &mut [u8] = bytemuck::cast_slice_mut(row);
                T::pack_row(&p.a[start..start + valid], choice.packed_a, isa, bytes);
                bytes[valid * esize..].fill(0);
            } else {
                row.fill(0);
            }
        }
        for (u, unit) in panel.chunks_exact_mut(mr).enumerate() {
            for (r, v) in unit.iter_mut().enumerate() {
                *v = rows_buf[r][u];
            }
        }
    }
}

/// The largest rows per tile of any path.
const MAX_MR: usize = 12;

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
