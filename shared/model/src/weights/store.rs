//! Writing f32 tensors to a safetensors file in f32, bf16 or f16.

use std::collections::HashMap;
use std::path::Path;

use half::{bf16, f16};
use safetensors::{Dtype, tensor::TensorView};

use crate::error::WeightsError;
use crate::weights::load::StoredDtype;

/// A named f32 tensor to be written.
#[derive(Debug, Clone, PartialEq)]
pub struct OwnedTensor {
    /// State-dict key.
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f32>,
}

/// Encodes `data` as little-endian bytes of `dtype` (round to nearest even).
pub fn encode(data: &[f32], dtype: StoredDtype) -> Vec<u8> {
    match dtype {
        StoredDtype::F32 => data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        StoredDtype::Bf16 => data
            .iter()
            .flat_map(|&v| bf16::from_f32(v).to_le_bytes())
            .collect(),
        StoredDtype::F16 => data
            .iter()
            .flat_map(|&v| f16::from_f32(v).to_le_bytes())
            .collect(),
    }
}

/// Writes `tensors` to `path` with `metadata` in the header.
pub fn write_safetensors(
    path: &Path,
    tensors: &[OwnedTensor],
    dtype: StoredDtype,
    metadata: HashMap<String, String>,
) -> Result<(), WeightsError> {
    let write_err = |reason: String| WeightsError::Write {
        path: path.to_owned(),
        reason,
    };
    let st_dtype = match dtype {
        StoredDtype::F32 => Dtype::F32,
        StoredDtype::Bf16 => Dtype::BF16,
        StoredDtype::F16 => Dtype::F16,
    };
    let bytes: Vec<Vec<u8>> = tensors.iter().map(|t| encode(&t.data, dtype)).collect();
    let mut views = Vec::with_capacity(tensors.len());
    for (t, b) in tensors.iter().zip(&bytes) {
        let view = TensorView::new(st_dtype, t.shape.clone(), b)
            .map_err(|e| write_err(format!("tensor `{}`: {e:?}", t.name)))?;
        views.push((t.name.clone(), view));
    }
    safetensors::serialize_to_file(views, Some(metadata), path)
        .map_err(|e| write_err(format!("{e:?}")))
}
