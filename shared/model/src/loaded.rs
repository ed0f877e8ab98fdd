//! A model ready for a stage: its config (with the runtime dtype chosen), its validated
//! memory-mapped weights and their identity. Every stage and the single-process `infer` load
//! their model through [`LoadedModel::load`], so they agree on what they run.

use std::path::Path;

use crate::config::{DtypeChoice, UnknownDtype};
use crate::error::{ConfigError, WeightsError};
use crate::identity::{IdentityError, ModelId, model_identity};
use crate::{ModelConfig, WeightFile};

/// A model config, its validated weights and their identity.
pub struct LoadedModel {
    /// The model config.
    pub cfg: ModelConfig,
    /// The validated weights.
    pub file: WeightFile,
    /// [`model_identity`] of the config and weights (the headers' `model_id`).
    pub id: ModelId,
}

/// Loading a model failed; each variant names the setting or file at fault.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The model config (`model.config`: a preset name or a TOML file) is unusable.
    #[error("model config `{config}`: {source}")]
    Config {
        /// The name or path given.
        config: String,
        /// Why.
        source: ConfigError,
    },
    /// `model.dtype` is not one of auto, f32, bf16.
    #[error("model.dtype: {0}")]
    Dtype(#[from] UnknownDtype),
    /// No weights file was named.
    #[error("model.weights is not set (the supervisor resolves it before spawning the stages)")]
    NoWeights,
    /// The weights file is unusable (its error names the file and tensor).
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The identity could not be computed.
    #[error(transparent)]
    Identity(#[from] IdentityError),
}

impl LoadedModel {
    /// Loads the config `config` (preset or file), applies `dtype` (`auto`, `f32`, `bf16`) when
    /// given, opens and validates `weights` against the config and computes the identity.
    pub fn load(
        config: &str,
        dtype: Option<&str>,
        weights: Option<&Path>,
    ) -> Result<Self, LoadError> {
        let mut cfg = ModelConfig::load(config).map_err(|source| LoadError::Config {
            config: config.to_owned(),
            source,
        })?;
        if let Some(dtype) = dtype {
            cfg.runtime.dtype = DtypeChoice::parse(dtype)?;
        }
        Self::with_config(cfg, weights.ok_or(LoadError::NoWeights)?)
    }

    /// Opens and validates `weights` against an already loaded `cfg` and computes the identity.
    pub fn with_config(cfg: ModelConfig, weights: &Path) -> Result<Self, LoadError> {
        let file = WeightFile::open_validated(weights, &cfg)?;
        let id = model_identity(&cfg, weights)?;
        Ok(Self { cfg, file, id })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::StoredDtype;
    use crate::init::write_init_weights;

    #[test]
    fn load_names_the_setting_at_fault_and_agrees_with_the_identity() {
        let dir = std::env::temp_dir().join(format!("flowssc-loaded-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let tiny = ModelConfig::load("tiny").unwrap();
        let path = dir.join("w.safetensors");
        write_init_weights(&tiny, 5, StoredDtype::F32, &path).unwrap();

        let m = LoadedModel::load("tiny", Some("f32"), Some(&path)).unwrap();
        assert_eq!(m.id, model_identity(&tiny, &path).unwrap());
        assert_eq!(m.cfg.runtime.dtype, DtypeChoice::F32);

        let text = |r: Result<LoadedModel, LoadError>| r.err().expect("an error").to_string();
        assert!(text(LoadedModel::load("nope", None, Some(&path))).contains("`nope`"));
        assert!(text(LoadedModel::load("tiny", Some("f64"), Some(&path))).contains("model.dtype"));
        assert!(text(LoadedModel::load("tiny", None, None)).contains("model.weights"));
        let absent = dir.join("absent.safetensors");
        assert!(text(LoadedModel::load("tiny", None, Some(&absent))).contains("absent"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
