//! Packing the activations A into the microkernels' K-major row panels.
//!
//! A panel of MR rows holds, for each 4-byte unit `u` of the K block (an f32, or a bf16 pair),
//! the units of its rows side by side: unit `u` of row `r` at `(u * mr + r) * 4` bytes. Padding
//! rows and columns are zero. Packing is a plain interleaving copy when A is already stored as
//! the kernel wants it (f32 A for f32 compute, bf16 A for `vdpbf16ps`); otherwise the panel's
//! rows are first converted into a small per-thread staging buffer and interleaved from there.

use half::bf16;

use super::driver::Problem;
use crate::Isa;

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
    /// Bytes per packed element.
    pub(crate) fn size(self) -> usize {
        if self == PackedA::Bf16 { 2 } else { 4 }
    }
}

/// A source of activations: f32 or bf16 rows.
pub(crate) trait ActivationElem: bytemuck::Pod + Sync {
    /// Packs `src` (one row, K columns of this K block) into `dst` as `kind`.
    fn pack_row(src: &[Self], kind: PackedA, isa: Isa, dst: &mut [u8]);

    /// Whether packing as `kind` keeps the bytes unchanged.
    fn is_copy(kind: PackedA) -> bool;

    /// Packs the leading columns of a full 6-row panel (rows `src[r * lda..]`, `valid` columns)
    /// straight into `panel` where a vector path exists; returns the columns done (0: none).
    fn pack6_fast(
        _src: &[Self],
        _lda: usize,
        _valid: usize,
        _kind: PackedA,
        _isa: Isa,
        _panel: &mut [u32],
    ) -> usize {
        0
    }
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
                #[cfg(target_arch = "x86_64")]
                if isa == Isa::Avx512Bf16 {
                    // SAFETY: the caller selected this path only where the CPU supports it.
                    unsafe { super::avx512::f32_to_bf16_row(src, out) };
                    return;
                }
                let _ = isa;
                for (o, &v) in out.iter_mut().zip(src) {
                    *o = bf16::from_f32(v).to_bits();
                }
            }
        }
    }

    fn is_copy(kind: PackedA) -> bool {
        kind == PackedA::F32
    }

    fn pack6_fast(
        src: &[f32],
        lda: usize,
        valid: usize,
        kind: PackedA,
        isa: Isa,
        panel: &mut [u32],
    ) -> usize {
        #[cfg(target_arch = "x86_64")]
        if kind == PackedA::Bf16 && isa == Isa::Avx512Bf16 {
            // SAFETY: the caller selected this path only where the CPU supports it.
            return unsafe { super::avx512_pack::pack6_bf16(src, lda, valid, panel) };
        }
        let _ = (src, lda, valid, kind, isa, panel);
        0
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

    fn is_copy(kind: PackedA) -> bool {
        kind == PackedA::Bf16
    }
}

/// Where one K block of A is packed from and into.
pub(crate) struct PackJob<'a> {
    /// The dispatch path (picks the bf16 conversion).
    pub isa: Isa,
    /// How A is packed.
    pub kind: PackedA,
    /// Rows per panel.
    pub mr: usize,
    /// First row of the block.
    pub i0: usize,
    /// Rows of the block.
    pub rows: usize,
    /// First K column of the block.
    pub k0: usize,
    /// K columns of A inside the block (`kb` or less at the end of K).
    pub valid: usize,
    /// K columns of the block as packed (even).
    pub kb: usize,
    /// The staging buffer for converted rows (at least `mr * kb * kind.size()` bytes).
    pub stage: &'a mut [u8],
}

/// Packs the block `job` describes of `p`'s A into `dst` (`ceil(rows / mr)` panels of
/// `mr * kb` packed elements).
pub(crate) fn pack_a<T: ActivationElem>(job: PackJob<'_>, p: &Problem<'_, T>, dst: &mut [u8]) {
    let esize = job.kind.size();
    let units = job.kb * esize / 4;
    if units == 0 {
        return;
    }
    let elem = std::mem::size_of::<T>();
    let dst: &mut [u32] = bytemuck::cast_slice_mut(dst);
    let a: &[u8] = bytemuck::cast_slice(p.a);
    for (panel_index, panel) in dst.chunks_exact_mut(job.mr * units).enumerate() {
        let first = panel_index * job.mr;
        let rows = job.mr.min(job.rows - first);
        let mut start = (job.i0 + first) * p.lda + job.k0;
        let mut valid = job.valid;
        let mut panel = panel;
        if job.mr == 6 && rows == 6 && !T::is_copy(job.kind) {
            let done = T::pack6_fast(&p.a[start..], p.lda, valid, job.kind, job.isa, panel);
            start += done;
            valid -= done;
            panel = &mut panel[done * esize / 4 * 6..];
        }
        let (src, stride): (&[u8], usize) = if T::is_copy(job.kind) {
            (&a[start * elem..], p.lda * elem)
        } else {
            let stride = job.kb * esize;
            for r in 0..rows {
                let row = &p.a[start + r * p.lda..][..valid];
                T::pack_row(row, job.kind, job.isa, &mut job.stage[r * stride..]);
            }
            (&job.stage[..], stride)
        };
        let rows_of = RowsOf {
            src,
            stride,
            rows,
            valid,
            esize,
        };
        match job.mr {
            4 => interleave::<4>(&rows_of, panel),
            6 => interleave::<6>(&rows_of, panel),
            12 => interleave::<12>(&rows_of, panel),
            mr => unreachable!("no path has {mr} rows per tile"),
        }
    }
}

/// Rows of packed elements to interleave into one panel.
struct RowsOf<'a> {
    /// Row `r` starts at byte `r * stride`.
    src: &'a [u8],
    stride: usize,
    /// Rows present (the rest of the panel is zero).
    rows: usize,
    /// Elements per row.
    valid: usize,
    /// Bytes per element (4, or 2 for bf16).
    esize: usize,
}

/// Interleaves the rows K-major into `panel` (`MR` 4-byte units per K unit); units past the
/// valid elements are zero, a half-valid bf16 pair keeps its valid half.
fn interleave<const MR: usize>(rows: &RowsOf<'_>, panel: &mut [u32]) {
    let per_unit = 4 / rows.esize;
    let full = rows.valid / per_unit;
    let half = full * per_unit < rows.valid;
    let units = panel.len() / MR;
    let need = (rows.rows.max(1) - 1) * rows.stride + rows.valid * rows.esize;
    assert!(rows.rows <= MR && full + usize::from(half) <= units && rows.src.len() >= need);
    let base = rows.src.as_ptr();
    let unit_at = |r: usize, u: usize| base.wrapping_add(r * rows.stride + u * 4);
    let mut units_of = panel.chunks_exact_mut(MR);
    if rows.rows == MR {
        for (u, unit) in units_of.by_ref().take(full).enumerate() {
            for (r, v) in unit.iter_mut().enumerate() {
                // SAFETY: row r < rows and unit u < full lie inside `src` (asserted).
                *v = unsafe { (unit_at(r, u) as *const u32).read_unaligned() };
            }
        }
    } else {
        for (u, unit) in units_of.by_ref().take(full).enumerate() {
            for (r, v) in unit.iter_mut().enumerate() {
                *v = if r < rows.rows {
                    // SAFETY: as above.
                    unsafe { (unit_at(r, u) as *const u32).read_unaligned() }
                } else {
                    0
                };
            }
        }
    }
    for (u, unit) in units_of.enumerate() {
        for (r, v) in unit.iter_mut().enumerate() {
            *v = if u == 0 && half && r < rows.rows {
                // SAFETY: the one remaining valid element (a bf16, 2 bytes) of row r, inside
                // `src` as above.
                u32::from(unsafe { (unit_at(r, full) as *const u16).read_unaligned() })
            } else {
                0
            };
        }
    }
}
