//! Shapes and strides: where element `[i0, i1, ...]` lives in a flat buffer.

use crate::TensorError;

/// The largest rank a [`Layout`] holds (fixed so layouts never allocate).
pub const MAX_RANK: usize = 6;

/// Dimensions and element strides of a tensor, up to [`MAX_RANK`] axes, stored inline.
///
/// Element `idx` lives at `sum(idx[a] * strides[a])` elements from the start of the view's
/// buffer. Strides are non-negative; a row-major (C order) layout has the last axis contiguous.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Layout {
    dims: [usize; MAX_RANK],
    strides: [usize; MAX_RANK],
    rank: usize,
}

impl std::fmt::Debug for Layout {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Layout")
            .field("dims", &self.dims())
            .field("strides", &self.strides())
            .finish()
    }
}

fn check_rank(rank: usize) -> Result<(), TensorError> {
    if rank > MAX_RANK {
        return Err(TensorError::RankTooHigh {
            rank,
            max: MAX_RANK,
        });
    }
    Ok(())
}

impl Layout {
    /// A contiguous row-major layout (last axis fastest).
    pub fn row_major(dims: &[usize]) -> Result<Layout, TensorError> {
        check_rank(dims.len())?;
        let mut layout = Layout {
            dims: [0; MAX_RANK],
            strides: [0; MAX_RANK],
            rank: dims.len(),
        };
        let mut stride = 1usize;
        for axis in (0..dims.len()).rev() {
            layout.dims[axis] = dims[axis];
            layout.strides[axis] = stride;
            stride = stride.saturating_mul(dims[axis].max(1));
        }
        Ok(layout)
    }

    /// An explicit layout; strides are in elements.
    pub fn with_strides(dims: &[usize], strides: &[usize]) -> Result<Layout, TensorError> {
        check_rank(dims.len())?;
        if dims.len() != strides.len() {
            return Err(TensorError::StrideCount {
                dims: dims.len(),
                strides: strides.len(),
            });
        }
        let mut layout = Layout {
            dims: [0; MAX_RANK],
            strides: [0; MAX_RANK],
            rank: dims.len(),
        };
        layout.dims[..dims.len()].copy_from_slice(dims);
        layout.strides[..strides.len()].copy_from_slice(strides);
        Ok(layout)
    }

    /// The channels-last storage of a logically channel-first tensor.
    ///
    /// `dims` are given in the logical order `[N, C, S0, S1, ...]` (NCHW, NCDHW); memory holds
    /// `[N, S0, S1, ..., C]` contiguously (NHWC, NDHWC), so the channel vector of one pixel or
    /// voxel is contiguous. Needs rank >= 3.
    pub fn channels_last(dims: &[usize]) -> Result<Layout, TensorError> {
        check_rank(dims.len())?;
        if dims.len() < 3 {
            return Err(TensorError::AxisOutOfRange {
                axis: 2,
                rank: dims.len(),
            });
        }
        let mut memory_order: Vec<usize> = vec![dims[0]];
        memory_order.extend_from_slice(&dims[2..]);
        memory_order.push(dims[1]);
        let stored = Layout::row_major(&memory_order)?;
        // Logical axis a maps to stored axis: 0 -> 0, 1 -> rank-1, a>=2 -> a-1.
        let rank = dims.len();
        let mut strides = vec![0usize; rank];
        strides[0] = stored.strides[0];
        strides[1] = stored.strides[rank - 1];
        for (axis, stride) in strides.iter_mut().enumerate().skip(2) {
            *stride = stored.strides[axis - 1];
        }
        Layout::with_strides(dims, &strides)
    }

    /// The number of axes.
    pub fn rank(&self) -> usize {
        self.rank
    }

    /// The extent of each axis.
    pub fn dims(&self) -> &[usize] {
        &self.dims[..self.rank]
    }

    /// The stride of each axis, in elements.
    pub fn strides(&self) -> &[usize] {
        &self.strides[..self.rank]
    }

    /// The number of elements (the product of the dimensions; 1 for rank 0).
    pub fn len(&self) -> usize {
        self.dims().iter().product()
    }

    /// Whether the tensor has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The buffer length, in elements, the layout reaches (max offset + 1; 0 when empty).
    pub fn required_len(&self) -> usize {
        if self.is_empty() {
            return 0;
        }
        1 + self
            .dims()
            .iter()
            .zip(self.strides())
            .map(|(&d, &s)| (d - 1) * s)
            .sum::<usize>()
    }

    /// Whether the layout is contiguous row-major (axes of extent 1 may have any stride).
    pub fn is_row_major(&self) -> bool {
        let mut expected = 1usize;
        for axis in (0..self.rank).rev() {
            if self.dims[axis] != 1 && self.strides[axis] != expected {
                return false;
            }
            expected *= self.dims[axis];
        }
        true
    }

    /// Whether this is the channels-last storage of a `[N, C, S...]` tensor.
    pub fn is_channels_last(&self) -> bool {
        self.rank >= 3
            && Layout::channels_last(self.dims()).is_ok_and(|l| l.strides() == self.strides())
    }

    /// The offset (in elements) of the element at `index`, or `None` when out of bounds.
    pub fn offset(&self, index: &[usize]) -> Option<usize> {
        if index.len() != self.rank {
            return None;
        }
        let mut offset = 0;
        for ((&i, &d), &s) in index.iter().zip(self.dims()).zip(self.strides()) {
            if i >= d {
                return None;
            }
            offset += i * s;
        }
        Some(offset)
    }

    /// The same elements with the axes reordered: new axis `a` is old axis `axes[a]`.
    pub fn permuted(&self, axes: &[usize]) -> Result<Layout, TensorError> {
        let mut seen = [false; MAX_RANK];
        let valid = axes.len() == self.rank
            && axes
                .iter()
                .all(|&a| a < self.rank && !std::mem::replace(&mut seen[a], true));
        if !valid {
            return Err(TensorError::BadPermutation {
                axes: axes.to_vec(),
                rank: self.rank,
            });
        }
        let dims: Vec<usize> = axes.iter().map(|&a| self.dims[a]).collect();
        let strides: Vec<usize> = axes.iter().map(|&a| self.strides[a]).collect();
        Layout::with_strides(&dims, &strides)
    }

    /// The sub-range `start..start + len` of `axis`: returns the element offset of the
    /// sub-view's first element and its layout.
    pub fn narrowed(
        &self,
        axis: usize,
        start: usize,
        len: usize,
    ) -> Result<(usize, Layout), TensorError> {
        self.check_axis(axis)?;
        let end = start.saturating_add(len);
        if end > self.dims[axis] {
            return Err(TensorError::RangeOutOfBounds {
                axis,
                start,
                end,
                extent: self.dims[axis],
            });
        }
        let mut layout = *self;
        layout.dims[axis] = len;
        // An empty sub-view reaches no element: keep its offset 0 so it fits any buffer.
        let offset = if layout.is_empty() {
            0
        } else {
            start * self.strides[axis]
        };
        Ok((offset, layout))
    }

    /// Fixes `axis` at `index`, dropping it: returns the element offset and the layout of the
    /// remaining axes.
    pub fn indexed(&self, axis: usize, index: usize) -> Result<(usize, Layout), TensorError> {
        self.check_axis(axis)?;
        if index >= self.dims[axis] {
            return Err(TensorError::RangeOutOfBounds {
                axis,
                start: index,
                end: index + 1,
                extent: self.dims[axis],
            });
        }
        let mut dims = self.dims().to_vec();
        let mut strides = self.strides().to_vec();
        dims.remove(axis);
        strides.remove(axis);
        let layout = Layout::with_strides(&dims, &strides)?;
        let offset = if layout.is_empty() {
            0
        } else {
            index * self.strides[axis]
        };
        Ok((offset, layout))
    }

    fn check_axis(&self, axis: usize) -> Result<(), TensorError> {
        if axis >= self.rank {
            return Err(TensorError::AxisOutOfRange {
                axis,
                rank: self.rank,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_major_strides_and_offsets() {
        let l = Layout::row_major(&[2, 3, 4]).unwrap();
        assert_eq!(l.strides(), &[12, 4, 1]);
        assert_eq!(l.offset(&[1, 2, 3]), Some(23));
        assert_eq!(l.offset(&[2, 0, 0]), None);
        assert_eq!(l.required_len(), 24);
        assert!(l.is_row_major());
    }

    #[test]
    fn channels_last_keeps_channels_contiguous() {
        // Logical [N=1, C=3, H=2, W=5] stored as NHWC.
        let l = Layout::channels_last(&[1, 3, 2, 5]).unwrap();
        assert_eq!(l.strides(), &[30, 1, 15, 3]);
        assert!(l.is_channels_last());
        assert!(!l.is_row_major());
        assert_eq!(l.required_len(), 30);
        assert_eq!(l.offset(&[0, 2, 1, 4]), Some(15 + 12 + 2));
    }

    #[test]
    fn empty_and_scalar_layouts() {
        let empty = Layout::row_major(&[3, 0, 2]).unwrap();
        assert_eq!(empty.len(), 0);
        assert_eq!(empty.required_len(), 0);
        let scalar = Layout::row_major(&[]).unwrap();
        assert_eq!(scalar.len(), 1);
        assert_eq!(scalar.required_len(), 1);
        assert_eq!(scalar.offset(&[]), Some(0));
    }

    #[test]
    fn rank_limit_is_an_error() {
        assert!(matches!(
            Layout::row_major(&[1; MAX_RANK + 1]),
            Err(TensorError::RankTooHigh { .. })
        ));
    }

    #[test]
    fn permute_narrow_index() {
        let l = Layout::row_major(&[2, 3, 4]).unwrap();
        let p = l.permuted(&[2, 0, 1]).unwrap();
        assert_eq!(p.dims(), &[4, 2, 3]);
        assert_eq!(p.strides(), &[1, 12, 4]);
        assert!(l.permuted(&[0, 0, 1]).is_err());
        let (off, n) = l.narrowed(1, 1, 2).unwrap();
        assert_eq!((off, n.dims()), (4, &[2, 2, 4][..]));
        assert!(l.narrowed(1, 2, 2).is_err());
        let (off, i) = l.indexed(0, 1).unwrap();
        assert_eq!((off, i.dims(), i.strides()), (12, &[3, 4][..], &[4, 1][..]));
    }
}
