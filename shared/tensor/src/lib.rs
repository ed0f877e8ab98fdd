//! Tensors for the FlowSSC runtime: owned buffers and borrowed views with shape and strides.
//!
//! A [`TensorView`] / [`TensorViewMut`] borrows memory it does not own: a `Vec`, a memory-mapped
//! weights file, or a shared-memory sample received over iceoryx2. [`TensorView::from_bytes`]
//! views an arbitrary byte buffer without copying after checking its alignment and length.
//! Layouts are row-major by default; [`Layout::channels_last`] describes the NHWC / NDHWC storage
//! of logically channel-first tensors. Views convert to and from `ndarray` views without copying.

mod dtype;
mod error;
mod layout;
mod ndarray_interop;
mod owned;
mod view;

pub use dtype::{DType, Element};
pub use error::TensorError;
pub use layout::{Layout, MAX_RANK};
pub use owned::Tensor;
pub use view::{TensorView, TensorViewMut};

/// Half-precision types used by the runtime, re-exported so callers name one crate.
pub use half::{bf16, f16};
