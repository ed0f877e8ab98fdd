//! Zero-copy conversion between our views and `ndarray` views.

use crate::{Element, Layout, TensorError, TensorView, TensorViewMut};
use ndarray::{ArrayViewD, ArrayViewMutD, IxDyn, ShapeBuilder};

fn ndarray_shape(layout: &Layout) -> ndarray::StrideShape<IxDyn> {
    if layout.is_empty() {
        // ndarray bounds-checks strides even when an axis is empty; no element is addressed,
        // so the row-major strides describe the same (empty) view.
        return IxDyn(layout.dims()).into();
    }
    IxDyn(layout.dims()).strides(IxDyn(layout.strides()))
}

impl<'a, T: Element> TensorView<'a, T> {
    /// The same elements as an `ndarray` view (no copy).
    pub fn to_ndarray(&self) -> ArrayViewD<'a, T> {
        ArrayViewD::from_shape(ndarray_shape(self.layout()), self.raw())
            .expect("a valid layout is a valid ndarray shape")
    }

    /// Views an `ndarray` view's elements (no copy). Negative strides are rejected.
    pub fn from_ndarray(array: ArrayViewD<'a, T>) -> Result<Self, TensorError> {
        let strides = non_negative(array.strides())?;
        let dims = array.shape().to_vec();
        let layout = Layout::with_strides(&dims, &strides)?;
        let len = layout.required_len();
        let ptr = array.as_ptr();
        // SAFETY: `array` borrows its elements for 'a; with non-negative strides every element
        // it can address lies within `len` elements from `ptr`, its first element (or the view
        // is empty and `len` is 0).
        let data = unsafe { std::slice::from_raw_parts(ptr, len) };
        TensorView::with_layout(data, layout)
    }
}

impl<'a, T: Element> TensorViewMut<'a, T> {
    /// The same elements as a mutable `ndarray` view (no copy).
    pub fn into_ndarray(self) -> ArrayViewMutD<'a, T> {
        let layout = *self.layout();
        ArrayViewMutD::from_shape(ndarray_shape(&layout), self.into_raw())
            .expect("a valid layout is a valid ndarray shape")
    }
}

fn non_negative(strides: &[isize]) -> Result<Vec<usize>, TensorError> {
    strides
        .iter()
        .map(|&s| usize::try_from(s))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| TensorError::NegativeStride {
            strides: strides.to_vec(),
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array2, s};

    #[test]
    fn round_trip_without_copy() {
        let data: Vec<f32> = (0..12).map(|x| x as f32).collect();
        let v = TensorView::new(&data, &[3, 4]).unwrap();
        let a = v.to_ndarray();
        assert_eq!(a.as_ptr(), data.as_ptr());
        assert_eq!(a[[2, 1]], 9.0);
        let back = TensorView::from_ndarray(a.t().into_dyn()).unwrap();
        assert_eq!(back.dims(), &[4, 3]);
        assert_eq!(back.get(&[1, 2]), Some(9.0));
    }

    #[test]
    fn sliced_ndarray_views_map_to_strided_views() {
        let a = Array2::from_shape_fn((4, 5), |(i, j)| (i * 10 + j) as u16);
        let sliced = a.slice(s![1..3, 1..5;2]);
        let v = TensorView::from_ndarray(sliced.into_dyn()).unwrap();
        assert_eq!(v.to_tensor().data(), &[11, 13, 21, 23]);
        let reversed = a.slice(s![..;-1, ..]);
        assert!(matches!(
            TensorView::from_ndarray(reversed.into_dyn()),
            Err(TensorError::NegativeStride { .. })
        ));
    }

    #[test]
    fn mutable_view_into_ndarray_writes_through() {
        let mut data = vec![0f32; 6];
        let v = TensorViewMut::new(&mut data, &[2, 3]).unwrap();
        let mut a = v.into_ndarray();
        a[[1, 1]] = 4.0;
        assert_eq!(data[4], 4.0);
    }
}
