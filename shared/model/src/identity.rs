//! The model identity every stage writes into `FrameHeader::model_id`: 32 bytes that change
//! whenever the model config or a single stored weight changes, and only then, so a consumer can
//! tell exactly which model produced a grid.
//!
//! `model_id = SHA-256("flowssc.model-id.v2\n" || SHA-256(config TOML) || SHA-256(tensors))`,
//! where the config TOML is the canonical serialisation of the loaded [`ModelConfig`] (so a
//! preset name and a TOML file with the same content agree) with `runtime.dtype` set to `auto`
//! (the dtype the kernels run is a property of the CPU, not of the model: an f32 and a bf16 run of
//! the same file carry the same id), and the tensors are, in name order,
//! each tensor's name, dtype, shape and stored bytes. The file's free-form `__metadata__` (data,
//! steps, commit) and the order of its header are not part of it: the same weights written twice
//! have the same identity. Computed once at start-up.

use std::path::Path;

use sha2::{Digest, Sha256};

use crate::config::DtypeChoice;
use crate::error::WeightsError;
use crate::{ModelConfig, StoredDtype, WeightFile};

/// Bytes of a model identity (a SHA-256 digest; the wire headers' `model_id` has this size).
pub const MODEL_ID_LEN: usize = 32;

/// A model identity: see the module documentation.
pub type ModelId = [u8; MODEL_ID_LEN];

/// Computing a model identity failed.
#[derive(Debug, thiserror::Error)]
pub enum IdentityError {
    /// The loaded config could not be written back as TOML (a bug, not a user error).
    #[error("model config `{config}`: cannot serialise: {message}")]
    Serialise {
        /// The config's name.
        config: String,
        /// The serialiser's message.
        message: String,
    },
    /// The weights file could not be read.
    #[error(transparent)]
    Weights(#[from] WeightsError),
}

/// Domain tag of the identity's version.
const TAG: &[u8] = b"flowssc.model-id.v2\n";

/// The identity of `cfg` with the weights file `weights`.
pub fn model_identity(cfg: &ModelConfig, weights: &Path) -> Result<ModelId, IdentityError> {
    let mut canonical = cfg.clone();
    canonical.runtime.dtype = DtypeChoice::Auto;
    let config = toml::to_string(&canonical).map_err(|e| IdentityError::Serialise {
        config: cfg.name.clone(),
        message: e.to_string(),
    })?;
    let file = WeightFile::open(weights)?;
    let mut tensors = Sha256::new();
    for name in file.names() {
        let t = file.tensor(name)?;
        let dtype: &[u8] = match t.dtype {
            StoredDtype::F32 => b"f32",
            StoredDtype::Bf16 => b"bf16",
            StoredDtype::F16 => b"f16",
        };
        // Length-prefixed fields, so no two different headers hash the same byte stream.
        for field in [name.as_bytes(), dtype] {
            tensors.update((field.len() as u64).to_le_bytes());
            tensors.update(field);
        }
        tensors.update((t.shape.len() as u64).to_le_bytes());
        for &d in t.shape {
            tensors.update((d as u64).to_le_bytes());
        }
        tensors.update((t.bytes.len() as u64).to_le_bytes());
        tensors.update(t.bytes);
    }
    let mut outer = Sha256::new();
    outer.update(TAG);
    outer.update(Sha256::digest(config.as_bytes()));
    outer.update(tensors.finalize());
    let mut id = [0u8; MODEL_ID_LEN];
    id.copy_from_slice(&outer.finalize());
    Ok(id)
}

/// Lower-case hex of an identity (64 characters).
pub fn model_id_hex(id: &ModelId) -> String {
    id.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::init::write_init_weights;
    use crate::weights::{OwnedTensor, write_safetensors};
    use std::collections::HashMap;

    fn tensors_of(path: &Path) -> Vec<OwnedTensor> {
        let file = WeightFile::open(path).unwrap();
        file.names()
            .into_iter()
            .map(|name| {
                let t = file.tensor(name).unwrap();
                OwnedTensor {
                    name: name.to_owned(),
                    shape: t.shape.to_vec(),
                    data: t.to_f32_vec(),
                }
            })
            .collect()
    }

    #[test]
    fn the_identity_follows_every_weight_and_the_config_but_not_the_metadata() {
        let dir = std::env::temp_dir().join(format!("flowssc-id-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let tiny = ModelConfig::load("tiny").unwrap();
        let path = dir.join("w.safetensors");
        write_init_weights(&tiny, 3, StoredDtype::F32, &path).unwrap();
        let a = model_identity(&tiny, &path).unwrap();
        assert_eq!(a, model_identity(&tiny, &path).unwrap());
        assert_ne!(a, [0; MODEL_ID_LEN]);

        // Other metadata, same tensors: the same identity.
        let mut tensors = tensors_of(&path);
        let relabelled = dir.join("relabelled.safetensors");
        let meta = HashMap::from([("steps".to_owned(), "123".to_owned())]);
        write_safetensors(&relabelled, &tensors, StoredDtype::F32, meta.clone()).unwrap();
        assert_eq!(model_identity(&tiny, &relabelled).unwrap(), a);

        // One weight changed by one ulp: another identity.
        let bits = tensors[0].data[0].to_bits() ^ 1;
        tensors[0].data[0] = f32::from_bits(bits);
        write_safetensors(&relabelled, &tensors, StoredDtype::F32, meta).unwrap();
        assert_ne!(model_identity(&tiny, &relabelled).unwrap(), a);

        let mut other = tiny.clone();
        other.sampler.default_steps *= 2;
        assert_ne!(model_identity(&other, &path).unwrap(), a);

        // The runtime dtype is the CPU's business, not the model's.
        for choice in [DtypeChoice::Auto, DtypeChoice::F32, DtypeChoice::Bf16] {
            let mut run_as = tiny.clone();
            run_as.runtime.dtype = choice;
            assert_eq!(model_identity(&run_as, &path).unwrap(), a, "{choice:?}");
        }

        let err = model_identity(&tiny, &dir.join("absent"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("absent"), "{err}");
        assert_eq!(model_id_hex(&a).len(), 64);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
