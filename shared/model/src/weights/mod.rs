//! Weight files: the expected tensors of a config, loading (memory-mapped, validated), writing.

pub mod load;
pub mod spec;
pub mod store;

pub use load::{StoredDtype, TensorRef, WeightFile};
pub use spec::{TensorRole, TensorSpec, expected_tensors};
pub use store::{OwnedTensor, write_safetensors};
