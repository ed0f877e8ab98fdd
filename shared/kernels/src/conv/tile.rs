//! What every operator shares: the thread-local tile tables, and one output tile computed over
//! all panels of packed weights and stored through the epilogue.

use std::cell::RefCell;

use super::epilogue::{Activation, ResidualAt, TileOut, store_tile};
use super::micro::{ACC_COLS, MAX_MR, Micro, MicroArgs};
use super::pack::{PANEL, Panels};
use crate::Isa;

/// Per-thread tile tables: row pointers or tap offsets (as `usize`) and tap indices.
#[derive(Default)]
pub(crate) struct Tables {
    pub rows: Vec<usize>,
    pub taps: Vec<u32>,
}

/// The tap offset of a single tap entry whose row pointers are the rows themselves.
pub(crate) static NO_OFFSET: [usize; 1] = [0];

thread_local! {
    static TABLES: RefCell<Tables> = RefCell::new(Tables::default());
}

/// Runs `f` with this thread's tables, grown (once) to hold `taps` entries of `mr` rows.
pub(crate) fn with_tables<R>(taps: usize, mr: usize, f: impl FnOnce(&mut Tables) -> R) -> R {
    TABLES.with(|tables| {
        let mut tables = tables.borrow_mut();
        if tables.rows.len() < taps * mr {
            tables.rows.resize(taps * mr, 0);
        }
        if tables.taps.len() < taps {
            tables.taps.resize(taps, 0);
        }
        f(&mut tables)
    })
}

/// Packed weights bound to a microkernel and epilogue: everything needed to compute tiles.
pub(crate) struct TileGemm<'a, E> {
    pub isa: Isa,
    pub kernel: Micro<E>,
    /// Panel data (`[panel][tap][k][PANEL]`).
    pub b: &'a [E],
    /// Reduction steps per tap.
    pub k: usize,
    /// Elements per panel.
    pub panel_len: usize,
    pub panels: &'a Panels,
    pub bias: &'a [f32],
    pub act: Activation,
}

impl<'a> TileGemm<'a, f32> {
    /// The f32 microkernels of `isa` over `panels` in the f32 layout ([`Panels::widened_f32`]:
    /// bf16 weights widened), `Cin` steps per tap.
    pub fn widened(isa: Isa, panels: &'a Panels, bias: &'a [f32], act: Activation) -> Self {
        let b = panels.widened_f32();
        Self::new(
            isa,
            super::micro::f32_kernel(isa),
            b,
            panels.cin,
            panels,
            bias,
            act,
        )
    }
}

impl<'a, E> TileGemm<'a, E> {
    /// Binds `panels` whose data is `b`, with `k` steps per tap.
    pub fn new(
        isa: Isa,
        kernel: Micro<E>,
        b: &'a [E],
        k: usize,
        panels: &'a Panels,
        bias: &'a [f32],
        act: Activation,
    ) -> Self {
        TileGemm {
            isa,
            kernel,
            b,
            k,
            panel_len: panels.taps * k * PANEL,
            panels,
            bias,
            act,
        }
    }

    /// The panel groups one microkernel call covers: `(first panel, panels)`.
    pub fn panel_groups(&self) -> impl Iterator<Item = (usize, usize)> + use<E> {
        let (count, step) = (self.panels.count, self.kernel.max_panels);
        (0..count)
            .step_by(step)
            .map(move |first| (first, step.min(count - first)))
    }

    /// Accumulates `ntaps` tap entries (row `m` of entry `i` at `rows[m] + offsets[i]`
    /// elements, tap indices at `taps`) for the panel group `(first, panels)` into `acc`
    /// (`[mr][ACC_COLS]`), starting from zero or, when `accumulate`, from what `acc` holds.
    ///
    /// # Safety
    /// `rows` must hold `kernel.mr` base pointers and `offsets` `ntaps` offsets such that every
    /// row of every entry is valid for `k` elements, `taps` `ntaps` tap indices below
    /// `panels.taps`, and `acc` `kernel.mr` rows of `ACC_COLS`.
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn accumulate(
        &self,
        rows: *const usize,
        offsets: *const usize,
        taps: *const u32,
        ntaps: usize,
        (first, panels): (usize, usize),
        acc: *mut f32,
        accumulate: bool,
    ) {
        let args = MicroArgs {
            rows: rows.cast::<*const E>(),
            offsets,
            taps,
            ntaps,
            k: self.k,
            // SAFETY: `first < count`, so the offset is inside the panel data.
            b: unsafe { self.b.as_ptr().add(first * self.panel_len) },
            panel_len: self.panel_len,
            panels,
            acc,
            acc_stride: ACC_COLS,
            accumulate,
        };
        // SAFETY: the caller's contract.
        unsafe { self.kernel.run(&args) };
    }

    /// Stores rows `0 .. m_valid` of the accumulator tile of panel group `(first, panels)`
    /// through the epilogue into `out_rows` / `residual`.
    ///
    /// # Safety
    /// `acc` must hold `m_valid` rows of `ACC_COLS`; the output / residual row pointers must be
    /// valid for all `panels.cols` columns, and output rows must not overlap.
    pub unsafe fn store(
        &self,
        acc: *const f32,
        (first, panels): (usize, usize),
        out_rows: [*mut f32; MAX_MR],
        residual: Option<([*const f32; MAX_MR], ResidualAt)>,
        m_valid: usize,
    ) {
        let col0 = first * PANEL;
        let out = TileOut {
            rows: out_rows,
            residual,
            m_valid,
            col0,
            ncols: self.panels.cols.min(col0 + panels * PANEL) - col0,
            bias: self.bias,
            act: self.act,
        };
        // SAFETY: the caller's contract.
        unsafe { store_tile(self.isa, acc, ACC_COLS, &out) };
    }

    /// Computes one tile of the single tap entry in `tables` (`kernel.mr` row pointers, tap
    /// index `tables.taps[0]`) for every panel and stores rows `0 .. m_valid` through the
    /// epilogue into `out_rows` / `residual`.
    ///
    /// # Safety
    /// `tables` must hold `kernel.mr` row pointers, each valid for `k` elements; the output /
    /// residual row pointers must be valid for all `panels.cols` columns, and output rows must
    /// not overlap.
    pub unsafe fn tile(
        &self,
        tables: &Tables,
        out_rows: [*mut f32; MAX_MR],
        residual: Option<([*const f32; MAX_MR], ResidualAt)>,
        m_valid: usize,
    ) {
        let mut acc = [0.0_f32; MAX_MR * ACC_COLS];
        for group in self.panel_groups() {
            // SAFETY: the caller's contract covers the rows; `acc` holds MAX_MR x ACC_COLS.
            unsafe {
                let (rows, taps) = (tables.rows.as_ptr(), tables.taps.as_ptr());
                let offsets = NO_OFFSET.as_ptr();
                self.accumulate(rows, offsets, taps, 1, group, acc.as_mut_ptr(), false);
                self.store(acc.as_ptr(), group, out_rows, residual, m_valid);
            }
        }
    }
}
