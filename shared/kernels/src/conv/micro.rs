//! Register-tiled microkernels: `MR` rows x one or two 16-column panels, accumulated over a list
//! of kernel taps times `k` steps (brgemm style), written out as f32 to an accumulator tile.

use super::pack::PANEL;
use crate::Isa;

/// The most rows any microkernel handles (the AVX-512 ones).
pub(crate) const MAX_MR: usize = 12;
/// Row stride of the standard accumulator tile (two panels).
pub(crate) const ACC_COLS: usize = 2 * PANEL;

/// What one microkernel call reads and writes. `E` is the element of both operands: `f32`, or
/// `u32` holding a pair of bf16 values (low half = even channel).
pub(crate) struct MicroArgs<E> {
    /// Base pointers of the `mr` rows: row `m` of tap entry `i` is
    /// `(*rows.add(m)).add(*offsets.add(i))`, valid for `k` elements.
    pub rows: *const *const E,
    /// Element offset of each tap entry from the row bases.
    pub offsets: *const usize,
    /// Tap index of each entry (selects the weights `b + tap * k * PANEL`).
    pub taps: *const u32,
    /// Number of tap entries.
    pub ntaps: usize,
    /// Steps along the reduction per tap (input channels, or channel pairs for bf16).
    pub k: usize,
    /// First panel's weights `[tap][k][PANEL]`.
    pub b: *const E,
    /// Elements from one panel to the next.
    pub panel_len: usize,
    /// Panels to compute (1 ..= the kernel's `max_panels`).
    pub panels: usize,
    /// Accumulator tile `[mr][acc_stride]`; the kernel overwrites `panels * PANEL` columns of
    /// every row.
    pub acc: *mut f32,
    /// Start from the values in `acc` (`true`) or from zero (`false`).
    pub accumulate: bool,
    /// Row stride of `acc` in floats.
    pub acc_stride: usize,
}

/// A microkernel and its tile shape.
pub(crate) struct Micro<E> {
    /// Rows per tile.
    pub mr: usize,
    /// Panels per call.
    pub max_panels: usize,
    run: unsafe fn(&MicroArgs<E>),
}

impl<E> Clone for Micro<E> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<E> Copy for Micro<E> {}

impl<E> Micro<E> {
    /// Runs the kernel.
    ///
    /// # Safety
    /// Every pointer in `args` must be valid as documented on [`MicroArgs`], with `args.rows`
    /// holding `self.mr` base pointers, `args.offsets` and `args.taps` `ntaps` entries, and
    /// `1 <= args.panels <= self.max_panels`.
    pub unsafe fn run(&self, args: &MicroArgs<E>) {
        // SAFETY: forwarded contract; the function was chosen for an ISA the CPU supports.
        unsafe { (self.run)(args) }
    }
}

/// The f32 microkernel for `isa`.
pub(crate) fn f32_kernel(isa: Isa) -> Micro<f32> {
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 | Isa::Avx512Bf16 => Micro {
            mr: 12,
            max_panels: 2,
            run: x86::f32_avx512_any,
        },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => Micro {
            mr: 6,
            max_panels: 1,
            run: x86::f32_avx2,
        },
        _ => Micro {
            mr: 4,
            max_panels: 1,
            run: f32_scalar,
        },
    }
}

/// The bf16-pair microkernel for `isa` (scalar emulation below AVX-512 BF16).
pub(crate) fn bf16_kernel(isa: Isa) -> Micro<u32> {
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512Bf16 => Micro {
            mr: 12,
            max_panels: 2,
            run: x86::bf16_avx512_any,
        },
        _ => Micro {
            mr: 4,
            max_panels: 1,
            run: bf16_scalar,
        },
    }
}

/// Portable f32 kernel, 4 x 16.
///
/// # Safety
/// See [`Micro::run`].
unsafe fn f32_scalar(a: &MicroArgs<f32>) {
    const MR: usize = 4;
    let mut acc = [[0.0_f32; PANEL]; MR];
    // SAFETY: the caller guarantees the pointers cover `ntaps` entries of `MR` rows of `k`
    // elements and the panel of every listed tap.
    unsafe {
        if a.accumulate {
            for (m, acc_row) in acc.iter_mut().enumerate() {
                let row = a.acc.add(m * a.acc_stride);
                std::ptr::copy_nonoverlapping(row, acc_row.as_mut_ptr(), PANEL);
            }
        }
        for i in 0..a.ntaps {
            let tap = *a.taps.add(i) as usize;
            let b = a.b.add(tap * a.k * PANEL);
            for (m, acc_row) in acc.iter_mut().enumerate() {
                let row = (*a.rows.add(m)).add(*a.offsets.add(i));
                for kk in 0..a.k {
                    let x = *row.add(kk);
                    let w = std::slice::from_raw_parts(b.add(kk * PANEL), PANEL);
                    for (acc_value, &w) in acc_row.iter_mut().zip(w) {
                        *acc_value += x * w;
                    }
                }
            }
        }
        for (m, acc_row) in acc.iter().enumerate() {
            std::ptr::copy_nonoverlapping(acc_row.as_ptr(), a.acc.add(m * a.acc_stride), PANEL);
        }
    }
}

/// The two bf16 values of a pair word, widened to f32 (exact).
fn bf16_pair(word: u32) -> (f32, f32) {
    (
        f32::from_bits(word << 16),
        f32::from_bits(word & 0xffff_0000),
    )
}

/// Portable bf16-pair kernel, 4 x 16: products of bf16 values accumulate in f32.
///
/// # Safety
/// See [`Micro::run`].
unsafe fn bf16_scalar(a: &MicroArgs<u32>) {
    const MR: usize = 4;
    let mut acc = [[0.0_f32; PANEL]; MR];
    // SAFETY: as for `f32_scalar`, with `k` pair words per row.
    unsafe {
        if a.accumulate {
            for (m, acc_row) in acc.iter_mut().enumerate() {
                let row = a.acc.add(m * a.acc_stride);
                std::ptr::copy_nonoverlapping(row, acc_row.as_mut_ptr(), PANEL);
            }
        }
        for i in 0..a.ntaps {
            let tap = *a.taps.add(i) as usize;
            let b = a.b.add(tap * a.k * PANEL);
            for (m, acc_row) in acc.iter_mut().enumerate() {
                let row = (*a.rows.add(m)).add(*a.offsets.add(i));
                for kk in 0..a.k {
                    let (x_lo, x_hi) = bf16_pair(*row.add(kk));
                    let w = std::slice::from_raw_parts(b.add(kk * PANEL), PANEL);
                    for (acc_value, &w) in acc_row.iter_mut().zip(w) {
                        let (w_lo, w_hi) = bf16_pair(w);
                        *acc_value += x_lo * w_lo + x_hi * w_hi;
                    }
                }
            }
        }
        for (m, acc_row) in acc.iter().enumerate() {
            std::ptr::copy_nonoverlapping(acc_row.as_ptr(), a.acc.add(m * a.acc_stride), PANEL);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{MicroArgs, PANEL};
    use std::arch::x86_64::*;

    /// Dispatches the AVX-512 f32 kernel on the panel count.
    ///
    /// # Safety
    /// See [`super::Micro::run`]; the CPU must support AVX-512F.
    pub unsafe fn f32_avx512_any(a: &MicroArgs<f32>) {
        // SAFETY: forwarded contract.
        unsafe {
            if a.panels == 2 {
                f32_avx512::<2>(a)
            } else {
                f32_avx512::<1>(a)
            }
        }
    }

    /// AVX-512 f32 kernel, 12 rows x `NP` panels (24 zmm accumulators for two panels).
    ///
    /// # Safety
    /// See [`super::Micro::run`]; the CPU must support AVX-512F.
    #[target_feature(enable = "avx512f")]
    unsafe fn f32_avx512<const NP: usize>(a: &MicroArgs<f32>) {
        const MR: usize = 12;
        let mut acc = [[_mm512_setzero_ps(); NP]; MR];
        // SAFETY: the caller guarantees every row pointer covers `k` floats and every listed
        // tap's panels exist; stores stay inside the `MR x acc_stride` accumulator tile.
        unsafe {
            if a.accumulate {
                for (m, acc_row) in acc.iter_mut().enumerate() {
                    for (p, v) in acc_row.iter_mut().enumerate() {
                        *v = _mm512_loadu_ps(a.acc.add(m * a.acc_stride + p * PANEL));
                    }
                }
            }
            for i in 0..a.ntaps {
                let mut rows = [std::ptr::null::<f32>(); MR];
                for (m, row) in rows.iter_mut().enumerate() {
                    *row = (*a.rows.add(m)).add(*a.offsets.add(i));
                }
                let b = a.b.add(*a.taps.add(i) as usize * a.k * PANEL);
                for kk in 0..a.k {
                    let mut w = [_mm512_setzero_ps(); NP];
                    for (p, w) in w.iter_mut().enumerate() {
                        *w = _mm512_loadu_ps(b.add(p * a.panel_len + kk * PANEL));
                    }
                    for m in 0..MR {
                        let x = _mm512_set1_ps(*rows[m].add(kk));
                        for p in 0..NP {
                            acc[m][p] = _mm512_fmadd_ps(x, w[p], acc[m][p]);
                        }
                    }
                }
            }
            for (m, acc_row) in acc.iter().enumerate() {
                for (p, &v) in acc_row.iter().enumerate() {
                    _mm512_storeu_ps(a.acc.add(m * a.acc_stride + p * PANEL), v);
                }
            }
        }
    }

    /// AVX2 + FMA f32 kernel, 6 rows x one panel (12 ymm accumulators).
    ///
    /// # Safety
    /// See [`super::Micro::run`]; the CPU must support AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn f32_avx2(a: &MicroArgs<f32>) {
        const MR: usize = 6;
        let mut acc = [[_mm256_setzero_ps(); 2]; MR];
        // SAFETY: as for `f32_avx512`, one panel.
        unsafe {
            if a.accumulate {
                for (m, acc_row) in acc.iter_mut().enumerate() {
                    acc_row[0] = _mm256_loadu_ps(a.acc.add(m * a.acc_stride));
                    acc_row[1] = _mm256_loadu_ps(a.acc.add(m * a.acc_stride + 8));
                }
            }
            for i in 0..a.ntaps {
                let mut rows = [std::ptr::null::<f32>(); MR];
                for (m, row) in rows.iter_mut().enumerate() {
                    *row = (*a.rows.add(m)).add(*a.offsets.add(i));
                }
                let b = a.b.add(*a.taps.add(i) as usize * a.k * PANEL);
                for kk in 0..a.k {
                    let w0 = _mm256_loadu_ps(b.add(kk * PANEL));
                    let w1 = _mm256_loadu_ps(b.add(kk * PANEL + 8));
                    for m in 0..MR {
                        let x = _mm256_set1_ps(*rows[m].add(kk));
                        acc[m][0] = _mm256_fmadd_ps(x, w0, acc[m][0]);
                        acc[m][1] = _mm256_fmadd_ps(x, w1, acc[m][1]);
                    }
                }
            }
            for (m, acc_row) in acc.iter().enumerate() {
                _mm256_storeu_ps(a.acc.add(m * a.acc_stride), acc_row[0]);
                _mm256_storeu_ps(a.acc.add(m * a.acc_stride + 8), acc_row[1]);
            }
        }
    }

    /// Dispatches the AVX-512 BF16 kernel on the panel count.
    ///
    /// # Safety
    /// See [`super::Micro::run`]; the CPU must support AVX-512F and AVX-512 BF16.
    pub unsafe fn bf16_avx512_any(a: &MicroArgs<u32>) {
        // SAFETY: forwarded contract.
        unsafe {
            if a.panels == 2 {
                bf16_avx512::<2>(a)
            } else {
                bf16_avx512::<1>(a)
            }
        }
    }

    /// AVX-512 BF16 kernel, 12 rows x `NP` panels, one `vdpbf16ps` per row, panel and channel
    /// pair.
    ///
    /// # Safety
    /// See [`super::Micro::run`]; the CPU must support AVX-512F and AVX-512 BF16.
    #[target_feature(enable = "avx512f,avx512bf16")]
    unsafe fn bf16_avx512<const NP: usize>(a: &MicroArgs<u32>) {
        const MR: usize = 12;
        let mut acc = [[_mm512_setzero_ps(); NP]; MR];
        // SAFETY: as for `f32_avx512`, with `k` pair words per row; the casts reinterpret
        // 16 x u32 as 32 x bf16, which is the documented pair layout.
        unsafe {
            if a.accumulate {
                for (m, acc_row) in acc.iter_mut().enumerate() {
                    for (p, v) in acc_row.iter_mut().enumerate() {
                        *v = _mm512_loadu_ps(a.acc.add(m * a.acc_stride + p * PANEL));
                    }
                }
            }
            for i in 0..a.ntaps {
                let mut rows = [std::ptr::null::<u32>(); MR];
                for (m, row) in rows.iter_mut().enumerate() {
                    *row = (*a.rows.add(m)).add(*a.offsets.add(i));
                }
                let b = a.b.add(*a.taps.add(i) as usize * a.k * PANEL);
                for kk in 0..a.k {
                    let mut w = [_mm512_setzero_si512(); NP];
                    for (p, w) in w.iter_mut().enumerate() {
                        *w = _mm512_loadu_si512(b.add(p * a.panel_len + kk * PANEL).cast());
                    }
                    for m in 0..MR {
                        let x: __m512bh =
                            std::mem::transmute(_mm512_set1_epi32(*rows[m].add(kk) as i32));
                        for p in 0..NP {
                            let wp: __m512bh = std::mem::transmute(w[p]);
                            acc[m][p] = _mm512_dpbf16_ps(acc[m][p], x, wp);
                        }
                    }
                }
            }
            for (m, acc_row) in acc.iter().enumerate() {
                for (p, &v) in acc_row.iter().enumerate() {
                    _mm512_storeu_ps(a.acc.add(m * a.acc_stride + p * PANEL), v);
                }
            }
        }
    }
}
