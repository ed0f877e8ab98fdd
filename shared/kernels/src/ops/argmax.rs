//! Argmax over classes: `rows x classes` logits to one label per row.
//!
//! Ties go to the lowest class index. Rows with NaN logits get an unspecified label, but always
//! one in `0..classes`. Each row first finds its maximum (vector max), then the first class equal
//! to it, so the result is exactly the scalar definition for finite inputs on every path.

use rayon::prelude::*;

use super::{OpsError, check_isa, check_len, checked_elems, rows_per_task};
use crate::Isa;

#[cfg(target_arch = "x86_64")]
use super::vmath::{hmax_avx2, tail_mask16};
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// An integer label type argmax can write (`u8` for up to 256 classes, `u16` for up to 65536).
pub trait ClassLabel: Copy + Send + Sync + 'static {
    /// The largest number of classes the type can label.
    const MAX_CLASSES: usize;
    /// The label of class `index` (`index < MAX_CLASSES`).
    fn from_index(index: usize) -> Self;
}

impl ClassLabel for u8 {
    const MAX_CLASSES: usize = 1 << 8;
    fn from_index(index: usize) -> Self {
        index as u8
    }
}

impl ClassLabel for u16 {
    const MAX_CLASSES: usize = 1 << 16;
    fn from_index(index: usize) -> Self {
        index as u16
    }
}

/// Writes into `labels[r]` the index of the largest of `logits[r * classes .. (r + 1) * classes]`
/// (ties: the lowest index).
pub fn argmax_rows<L: ClassLabel>(
    isa: Isa,
    logits: &[f32],
    rows: usize,
    classes: usize,
    labels: &mut [L],
) -> Result<(), OpsError> {
    const OP: &str = "argmax_rows";
    check_isa(OP, isa)?;
    if rows > 0 && (classes == 0 || classes > L::MAX_CLASSES) {
        return Err(OpsError::Dimension {
            op: OP,
            dim: "classes",
            expected: "between 1 and the label type's class count",
            found: classes,
        });
    }
    check_len(
        OP,
        "logits",
        checked_elems(OP, rows, classes)?,
        logits.len(),
    )?;
    check_len(OP, "labels", rows, labels.len())?;
    if rows == 0 {
        return Ok(());
    }
    let block = rows_per_task(classes, 1 << 15);
    labels
        .par_chunks_mut(block)
        .zip(logits.par_chunks(block * classes))
        .for_each(|(out, rows_block)| {
            for (label, row) in out.iter_mut().zip(rows_block.chunks_exact(classes)) {
                *label = L::from_index(row_argmax(isa, row));
            }
        });
    Ok(())
}

fn row_argmax(isa: Isa, row: &[f32]) -> usize {
    match isa {
        Isa::Scalar => argmax_scalar(row),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `argmax_rows` checked that this CPU supports the path's features.
        Isa::Avx2 => unsafe { argmax_avx2(row) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Isa::Avx512 | Isa::Avx512Bf16 => unsafe { argmax_avx512(row) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => argmax_scalar(row),
    }
}

fn argmax_scalar(row: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in row.iter().enumerate().skip(1) {
        if v > row[best] {
            best = i;
        }
    }
    best
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn argmax_avx512(row: &[f32]) -> usize {
    let n = row.len();
    let p = row.as_ptr();
    // Full chunks with plain loads, the last partial one masked (the same lanes compared, so
    // the same result as masking every chunk, which measured 2.5x slower than AVX2 on Zen 5).
    let full = n - n % 16;
    let tail = tail_mask16(n - full);
    let mut maxv = _mm512_set1_ps(f32::NEG_INFINITY);
    for i in (0..full).step_by(16) {
        // SAFETY: `i + 16 <= full <= n`.
        let v = unsafe { _mm512_loadu_ps(p.add(i)) };
        maxv = _mm512_max_ps(maxv, v);
    }
    if full < n {
        // SAFETY: lanes at or beyond `n` are masked off and not read.
        let v = unsafe { _mm512_maskz_loadu_ps(tail, p.add(full)) };
        maxv = _mm512_mask_max_ps(maxv, tail, maxv, v);
    }
    let target = _mm512_set1_ps(_mm512_reduce_max_ps(maxv));
    for i in (0..full).step_by(16) {
        // SAFETY: as above.
        let v = unsafe { _mm512_loadu_ps(p.add(i)) };
        let hit = _mm512_cmpeq_ps_mask(v, target);
        if hit != 0 {
            return i + hit.trailing_zeros() as usize;
        }
    }
    if full < n {
        // SAFETY: as above.
        let v = unsafe { _mm512_maskz_loadu_ps(tail, p.add(full)) };
        let hit = _mm512_mask_cmpeq_ps_mask(tail, v, target);
        if hit != 0 {
            return full + hit.trailing_zeros() as usize;
        }
    }
    0
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn argmax_avx2(row: &[f32]) -> usize {
    let n = row.len();
    let full = n - n % 8;
    let p = row.as_ptr();
    let mut maxv = _mm256_set1_ps(f32::NEG_INFINITY);
    for i in (0..full).step_by(8) {
        // SAFETY: `i + 8 <= full <= n`.
        maxv = _mm256_max_ps(maxv, unsafe { _mm256_loadu_ps(p.add(i)) });
    }
    let max = row[full..].iter().copied().fold(hmax_avx2(maxv), f32::max);
    let target = _mm256_set1_ps(max);
    for i in (0..full).step_by(8) {
        // SAFETY: `i + 8 <= full <= n`.
        let v = unsafe { _mm256_loadu_ps(p.add(i)) };
        let hit = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_EQ_OQ>(v, target));
        if hit != 0 {
            return i + hit.trailing_zeros() as usize;
        }
    }
    row[full..]
        .iter()
        .position(|&v| v == max)
        .map_or(0, |j| full + j)
}
