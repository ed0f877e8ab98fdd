//! Deterministic random weights for a config and seed (`flowssc init-weights`).
//!
//! Every tensor is drawn (none left zero, not even those a trainer zero-initialises) so that
//! tests exercise every path; scales keep activations O(1). Rules: `docs/model-spec.md`, section 7.

use std::collections::HashMap;
use std::path::Path;

use crate::config::ModelConfig;
use crate::error::WeightsError;
use crate::noise::NoiseStream;
use crate::weights::load::StoredDtype;
use crate::weights::spec::{TensorRole, TensorSpec, expected_tensors};
use crate::weights::store::{OwnedTensor, write_safetensors};

/// Frame-id tag of the weight streams: tensor n uses `(seed, WEIGHT_TAG + n)`.
pub const WEIGHT_TAG: u64 = 0x5745_4947_4854_0000;

/// Draws one tensor (tensor number `index` in `expected_tensors` order).
pub fn draw_tensor(spec: &TensorSpec, seed: u64, index: usize) -> Vec<f32> {
    let mut stream = NoiseStream::new(seed, WEIGHT_TAG + index as u64);
    let mut data = vec![0.0f32; spec.numel()];
    stream.fill_normal(&mut data);
    match spec.role {
        TensorRole::Weight { gain } => {
            let fan_in: usize = spec.shape[1..].iter().product();
            scale(&mut data, gain / (fan_in.max(1) as f32).sqrt(), 0.0);
        }
        TensorRole::TransposedWeight => {
            scale(&mut data, 1.0 / (spec.shape[0].max(1) as f32).sqrt(), 0.0);
        }
        TensorRole::Embedding => scale(&mut data, 0.5, 0.0),
        TensorRole::Bias { class0_offset } => {
            scale(&mut data, 0.02, 0.0);
            data[0] += class0_offset;
        }
        TensorRole::NormWeight => scale(&mut data, 0.02, 1.0),
        TensorRole::NormBias => scale(&mut data, 0.02, 0.0),
        TensorRole::LatentMean => scale(&mut data, 0.1, 0.0),
        TensorRole::LatentStd => {
            for v in &mut data {
                *v = 1.0 + 0.1 * v.abs();
            }
        }
    }
    data
}

/// `v = v * factor + offset` for every element.
fn scale(data: &mut [f32], factor: f32, offset: f32) {
    for v in data {
        *v = *v * factor + offset;
    }
}

/// All tensors of `cfg` drawn with `seed`.
pub fn init_weights(cfg: &ModelConfig, seed: u64) -> Vec<OwnedTensor> {
    expected_tensors(cfg)
        .iter()
        .enumerate()
        .map(|(i, spec)| OwnedTensor {
            name: spec.name.clone(),
            shape: spec.shape.clone(),
            data: draw_tensor(spec, seed, i),
        })
        .collect()
}

/// Header metadata written with every weight file.
pub fn file_metadata(cfg: &ModelConfig, seed: Option<u64>) -> HashMap<String, String> {
    let mut meta = HashMap::new();
    meta.insert("format".to_owned(), "flowssc".to_owned());
    meta.insert("config".to_owned(), cfg.name.clone());
    if let Some(seed) = seed {
        meta.insert("init-seed".to_owned(), seed.to_string());
    }
    meta
}

/// Draws all tensors and writes them to `out` in `dtype`.
pub fn write_init_weights(
    cfg: &ModelConfig,
    seed: u64,
    dtype: StoredDtype,
    out: &Path,
) -> Result<(), WeightsError> {
    let tensors = init_weights(cfg, seed);
    write_safetensors(out, &tensors, dtype, file_metadata(cfg, Some(seed)))
}
