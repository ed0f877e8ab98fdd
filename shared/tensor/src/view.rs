//! Borrowed tensors: a slice plus a [`Layout`].

use crate::{DType, Element, Layout, Tensor, TensorError};

/// A read-only view of borrowed elements with shape and strides.
///
/// The slice starts at element `[0, 0, ...]`; the layout never reaches past its end.
#[derive(Clone, Copy, Debug)]
pub struct TensorView<'a, T> {
    data: &'a [T],
    layout: Layout,
}

/// A mutable view of borrowed elements with shape and strides.
#[derive(Debug)]
pub struct TensorViewMut<'a, T> {
    data: &'a mut [T],
    layout: Layout,
}

fn check_exact<T: Element>(len: usize, layout: &Layout) -> Result<(), TensorError> {
    if len != layout.len() {
        return Err(TensorError::LengthMismatch {
            dims: layout.dims().to_vec(),
            dtype: T::DTYPE,
            expected: layout.len(),
            found: len,
        });
    }
    Ok(())
}

fn check_reach<T: Element>(len: usize, layout: &Layout) -> Result<(), TensorError> {
    if len < layout.required_len() {
        return Err(TensorError::LengthMismatch {
            dims: layout.dims().to_vec(),
            dtype: T::DTYPE,
            expected: layout.required_len(),
            found: len,
        });
    }
    Ok(())
}

fn check_bytes<T: Element>(bytes: &[u8]) -> Result<(), TensorError> {
    let size = size_of::<T>();
    let align = align_of::<T>();
    if !bytes.len().is_multiple_of(size) {
        return Err(TensorError::PartialElement {
            bytes: bytes.len(),
            dtype: T::DTYPE,
            size,
        });
    }
    let address = bytes.as_ptr() as usize;
    if !address.is_multiple_of(align) {
        return Err(TensorError::Misaligned {
            address,
            required: align,
            dtype: T::DTYPE,
        });
    }
    Ok(())
}

/// Calls `f` with the buffer offset of every element, in row-major logical order.
pub(crate) fn for_each_offset(layout: &Layout, mut f: impl FnMut(usize)) {
    if layout.is_empty() {
        return;
    }
    let rank = layout.rank();
    if rank == 0 {
        f(0);
        return;
    }
    let (dims, strides) = (layout.dims(), layout.strides());
    let mut index = [0usize; crate::MAX_RANK];
    let mut offset = 0usize;
    loop {
        f(offset);
        let mut axis = rank;
        loop {
            if axis == 0 {
                return;
            }
            axis -= 1;
            index[axis] += 1;
            offset += strides[axis];
            if index[axis] < dims[axis] {
                break;
            }
            offset -= index[axis] * strides[axis];
            index[axis] = 0;
        }
    }
}

impl<'a, T: Element> TensorView<'a, T> {
    /// A contiguous row-major view; `data.len()` must equal the number of elements.
    pub fn new(data: &'a [T], dims: &[usize]) -> Result<Self, TensorError> {
        let layout = Layout::row_major(dims)?;
        check_exact::<T>(data.len(), &layout)?;
        Ok(TensorView { data, layout })
    }

    /// A view with an explicit layout; the layout must stay inside `data`.
    pub fn with_layout(data: &'a [T], layout: Layout) -> Result<Self, TensorError> {
        check_reach::<T>(data.len(), &layout)?;
        Ok(TensorView { data, layout })
    }

    /// Views a byte buffer (e.g. a shared-memory sample or a memory-mapped file) as a contiguous
    /// row-major tensor without copying. The buffer must be aligned for `T` and hold exactly
    /// the shape's elements.
    pub fn from_bytes(bytes: &'a [u8], dims: &[usize]) -> Result<Self, TensorError> {
        check_bytes::<T>(bytes)?;
        let data: &[T] = bytemuck::cast_slice(bytes);
        TensorView::new(data, dims)
    }

    /// The layout.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The extent of each axis.
    pub fn dims(&self) -> &[usize] {
        self.layout.dims()
    }

    /// The stride of each axis, in elements.
    pub fn strides(&self) -> &[usize] {
        self.layout.strides()
    }

    /// The number of elements.
    pub fn len(&self) -> usize {
        self.layout.len()
    }

    /// Whether the view has no elements.
    pub fn is_empty(&self) -> bool {
        self.layout.is_empty()
    }

    /// The element type.
    pub fn dtype(&self) -> DType {
        T::DTYPE
    }

    /// The elements as one slice in row-major order, when the view is contiguous row-major.
    pub fn as_slice(&self) -> Option<&'a [T]> {
        self.layout
            .is_row_major()
            .then(|| &self.data[..self.layout.len()])
    }

    /// Like [`TensorView::as_slice`], with an error naming the layout otherwise.
    pub fn contiguous(&self) -> Result<&'a [T], TensorError> {
        self.as_slice().ok_or_else(|| TensorError::NotContiguous {
            dims: self.dims().to_vec(),
            strides: self.strides().to_vec(),
        })
    }

    /// The underlying buffer from the first element on (all the layout may reach).
    pub fn raw(&self) -> &'a [T] {
        self.data
    }

    /// The element at `index`, or `None` when out of bounds.
    pub fn get(&self, index: &[usize]) -> Option<T> {
        self.layout.offset(index).map(|o| self.data[o])
    }

    /// The same elements with the axes reordered: new axis `a` is old axis `axes[a]`.
    pub fn permuted(&self, axes: &[usize]) -> Result<Self, TensorError> {
        Ok(TensorView {
            data: self.data,
            layout: self.layout.permuted(axes)?,
        })
    }

    /// The sub-range `start..start + len` along `axis`.
    pub fn narrow(&self, axis: usize, start: usize, len: usize) -> Result<Self, TensorError> {
        let (offset, layout) = self.layout.narrowed(axis, start, len)?;
        Ok(TensorView {
            data: &self.data[offset..],
            layout,
        })
    }

    /// The view with `axis` fixed at `index` (one rank lower).
    pub fn index_axis(&self, axis: usize, index: usize) -> Result<Self, TensorError> {
        let (offset, layout) = self.layout.indexed(axis, index)?;
        Ok(TensorView {
            data: &self.data[offset..],
            layout,
        })
    }

    /// The same contiguous elements with other dimensions of the same element count.
    pub fn reshape(&self, dims: &[usize]) -> Result<Self, TensorError> {
        let data = self.contiguous()?;
        let layout = Layout::row_major(dims)?;
        if layout.len() != data.len() {
            return Err(TensorError::ReshapeLength {
                from: self.dims().to_vec(),
                from_len: data.len(),
                to: dims.to_vec(),
                to_len: layout.len(),
            });
        }
        Ok(TensorView { data, layout })
    }

    /// Copies the elements, in row-major logical order, into a new contiguous tensor.
    pub fn to_tensor(&self) -> Tensor<T> {
        let mut out = Vec::with_capacity(self.len());
        for_each_offset(&self.layout, |o| out.push(self.data[o]));
        Tensor::from_vec(out, self.dims()).expect("the copied elements match the dims")
    }
}

impl<'a, T: Element> TensorViewMut<'a, T> {
    /// A contiguous row-major mutable view; `data.len()` must equal the number of elements.
    pub fn new(data: &'a mut [T], dims: &[usize]) -> Result<Self, TensorError> {
        let layout = Layout::row_major(dims)?;
        check_exact::<T>(data.len(), &layout)?;
        Ok(TensorViewMut { data, layout })
    }

    /// A mutable view with an explicit layout; the layout must stay inside `data`.
    ///
    /// Layouts whose elements overlap (e.g. a zero stride) are allowed; writes through them
    /// alias, as with any strided view.
    pub fn with_layout(data: &'a mut [T], layout: Layout) -> Result<Self, TensorError> {
        check_reach::<T>(data.len(), &layout)?;
        Ok(TensorViewMut { data, layout })
    }

    /// Views a mutable byte buffer (e.g. a loaned shared-memory sample) as a contiguous
    /// row-major tensor without copying, checking alignment and length.
    pub fn from_bytes(bytes: &'a mut [u8], dims: &[usize]) -> Result<Self, TensorError> {
        check_bytes::<T>(bytes)?;
        let data: &mut [T] = bytemuck::cast_slice_mut(bytes);
        TensorViewMut::new(data, dims)
    }

    /// The layout.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The extent of each axis.
    pub fn dims(&self) -> &[usize] {
        self.layout.dims()
    }

    /// The number of elements.
    pub fn len(&self) -> usize {
        self.layout.len()
    }

    /// Whether the view has no elements.
    pub fn is_empty(&self) -> bool {
        self.layout.is_empty()
    }

    /// A read-only view of the same elements.
    pub fn as_view(&self) -> TensorView<'_, T> {
        TensorView {
            data: self.data,
            layout: self.layout,
        }
    }

    /// A shorter-lived mutable view of the same elements.
    pub fn reborrow(&mut self) -> TensorViewMut<'_, T> {
        TensorViewMut {
            data: self.data,
            layout: self.layout,
        }
    }

    /// The elements as one mutable slice in row-major order, when contiguous row-major.
    pub fn as_slice_mut(&mut self) -> Option<&mut [T]> {
        let len = self.layout.len();
        self.layout.is_row_major().then(|| &mut self.data[..len])
    }

    /// Like [`TensorViewMut::as_slice_mut`], with an error naming the layout otherwise.
    pub fn contiguous_mut(&mut self) -> Result<&mut [T], TensorError> {
        if !self.layout.is_row_major() {
            return Err(TensorError::NotContiguous {
                dims: self.layout.dims().to_vec(),
                strides: self.layout.strides().to_vec(),
            });
        }
        let len = self.layout.len();
        Ok(&mut self.data[..len])
    }

    /// A mutable reference to the element at `index`, or `None` when out of bounds.
    pub fn get_mut(&mut self, index: &[usize]) -> Option<&mut T> {
        self.layout.offset(index).map(|o| &mut self.data[o])
    }

    /// Sets every element of the view to `value`.
    pub fn fill(&mut self, value: T) {
        let data = &mut *self.data;
        for_each_offset(&self.layout, |o| data[o] = value);
    }

    /// Copies `src` (same dims, any layout) into this view element by element.
    pub fn copy_from(&mut self, src: &TensorView<'_, T>) -> Result<(), TensorError> {
        if src.dims() != self.dims() {
            return Err(TensorError::ReshapeLength {
                from: src.dims().to_vec(),
                from_len: src.len(),
                to: self.dims().to_vec(),
                to_len: self.len(),
            });
        }
        let mut offsets = Vec::with_capacity(self.len());
        for_each_offset(&self.layout, |o| offsets.push(o));
        let mut i = 0;
        let data = &mut *self.data;
        for_each_offset(src.layout(), |o| {
            data[offsets[i]] = src.raw()[o];
            i += 1;
        });
        Ok(())
    }

    /// The mutable view with `axis` fixed at `index` (one rank lower).
    pub fn index_axis_mut(
        &mut self,
        axis: usize,
        index: usize,
    ) -> Result<TensorViewMut<'_, T>, TensorError> {
        let (offset, layout) = self.layout.indexed(axis, index)?;
        Ok(TensorViewMut {
            data: &mut self.data[offset..],
            layout,
        })
    }

    /// Consumes the view, returning the buffer from the first element on.
    pub fn into_raw(self) -> &'a mut [T] {
        self.data
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use half::bf16;

    #[test]
    fn view_checks_length() {
        let data = [0f32; 6];
        assert!(TensorView::new(&data, &[2, 3]).is_ok());
        let err = TensorView::new(&data, &[2, 4]).unwrap_err();
        assert!(err.to_string().contains("needs 8"), "{err}");
    }

    #[test]
    fn from_bytes_checks_alignment_and_length() {
        #[repr(align(8))]
        struct Aligned([u8; 24]);
        let buf = Aligned([0u8; 24]);
        let v = TensorView::<f32>::from_bytes(&buf.0, &[2, 3]).unwrap();
        assert_eq!(v.len(), 6);
        assert!(matches!(
            TensorView::<f32>::from_bytes(&buf.0[1..21], &[5]),
            Err(TensorError::Misaligned { .. })
        ));
        assert!(matches!(
            TensorView::<f32>::from_bytes(&buf.0[..23], &[5]),
            Err(TensorError::PartialElement { .. })
        ));
        assert!(matches!(
            TensorView::<bf16>::from_bytes(&buf.0, &[11]),
            Err(TensorError::LengthMismatch { .. })
        ));
    }

    #[test]
    fn from_bytes_mut_writes_through() {
        let mut buf = vec![0u32; 4];
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut buf);
        let mut v = TensorViewMut::<f32>::from_bytes(bytes, &[2, 2]).unwrap();
        *v.get_mut(&[1, 0]).unwrap() = 1.5;
        assert_eq!(buf[2], 1.5f32.to_bits());
    }

    #[test]
    fn strided_views_iterate_in_logical_order() {
        let data: Vec<f32> = (0..24).map(|x| x as f32).collect();
        let v = TensorView::new(&data, &[2, 3, 4]).unwrap();
        let t = v.permuted(&[2, 0, 1]).unwrap();
        assert!(t.as_slice().is_none());
        let owned = t.to_tensor();
        assert_eq!(owned.dims(), &[4, 2, 3]);
        assert_eq!(owned.view().get(&[1, 1, 2]), Some(21.0));
        let n = v.narrow(2, 1, 2).unwrap();
        assert_eq!(
            n.to_tensor().data(),
            &[1., 2., 5., 6., 9., 10., 13., 14., 17., 18., 21., 22.]
        );
        let row = v.index_axis(0, 1).unwrap().index_axis(0, 2).unwrap();
        assert_eq!(row.as_slice(), Some(&data[20..24]));
    }

    #[test]
    fn fill_and_copy_between_layouts() {
        let mut a = vec![0f32; 6];
        let mut va = TensorViewMut::new(&mut a, &[2, 3]).unwrap();
        va.fill(2.0);
        let src: Vec<f32> = (0..6).map(|x| x as f32).collect();
        let transposed = TensorView::new(&src, &[3, 2])
            .unwrap()
            .permuted(&[1, 0])
            .unwrap();
        va.copy_from(&transposed).unwrap();
        assert_eq!(a, vec![0., 2., 4., 1., 3., 5.]);
    }

    #[test]
    fn reshape_needs_contiguity_and_equal_length() {
        let data = [0u8; 12];
        let v = TensorView::new(&data, &[3, 4]).unwrap();
        assert_eq!(v.reshape(&[2, 6]).unwrap().dims(), &[2, 6]);
        assert!(v.reshape(&[5]).is_err());
        assert!(v.permuted(&[1, 0]).unwrap().reshape(&[12]).is_err());
    }
}
