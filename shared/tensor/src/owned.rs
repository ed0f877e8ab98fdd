//! Owned tensors: a `Vec` plus a contiguous row-major [`Layout`].

use crate::{DType, Element, Layout, TensorError, TensorView, TensorViewMut};

/// A tensor that owns its elements, stored contiguously in row-major order.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor<T> {
    data: Vec<T>,
    layout: Layout,
}

impl<T: Element> Tensor<T> {
    /// A tensor of the given dims filled with `T::default()` (zero).
    pub fn zeros(dims: &[usize]) -> Result<Self, TensorError> {
        let layout = Layout::row_major(dims)?;
        Ok(Tensor {
            data: vec![T::default(); layout.len()],
            layout,
        })
    }

    /// Takes ownership of `data`, which must hold exactly the elements of `dims`.
    pub fn from_vec(data: Vec<T>, dims: &[usize]) -> Result<Self, TensorError> {
        let layout = Layout::row_major(dims)?;
        if data.len() != layout.len() {
            return Err(TensorError::LengthMismatch {
                dims: dims.to_vec(),
                dtype: T::DTYPE,
                expected: layout.len(),
                found: data.len(),
            });
        }
        Ok(Tensor { data, layout })
    }

    /// The extent of each axis.
    pub fn dims(&self) -> &[usize] {
        self.layout.dims()
    }

    /// The number of elements.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// Whether the tensor has no elements.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The element type.
    pub fn dtype(&self) -> DType {
        T::DTYPE
    }

    /// The elements in row-major order.
    pub fn data(&self) -> &[T] {
        &self.data
    }

    /// The elements in row-major order, mutably.
    pub fn data_mut(&mut self) -> &mut [T] {
        &mut self.data
    }

    /// A read-only view.
    pub fn view(&self) -> TensorView<'_, T> {
        TensorView::with_layout(&self.data, self.layout).expect("owned layout fits its data")
    }

    /// A mutable view.
    pub fn view_mut(&mut self) -> TensorViewMut<'_, T> {
        TensorViewMut::with_layout(&mut self.data, self.layout).expect("owned layout fits its data")
    }

    /// Changes the dims, keeping the elements (same element count).
    pub fn reshape(&mut self, dims: &[usize]) -> Result<(), TensorError> {
        let layout = Layout::row_major(dims)?;
        if layout.len() != self.data.len() {
            return Err(TensorError::ReshapeLength {
                from: self.dims().to_vec(),
                from_len: self.data.len(),
                to: dims.to_vec(),
                to_len: layout.len(),
            });
        }
        self.layout = layout;
        Ok(())
    }

    /// Gives back the elements.
    pub fn into_vec(self) -> Vec<T> {
        self.data
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zeros_views_and_reshape() {
        let mut t = Tensor::<u16>::zeros(&[2, 3]).unwrap();
        *t.view_mut().get_mut(&[1, 2]).unwrap() = 7;
        assert_eq!(t.data()[5], 7);
        t.reshape(&[3, 2]).unwrap();
        assert_eq!(t.view().get(&[2, 1]), Some(7));
        assert!(t.reshape(&[4]).is_err());
        assert!(Tensor::from_vec(vec![1u8; 5], &[2, 2]).is_err());
    }
}
