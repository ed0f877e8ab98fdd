//! The configuration files: the pipeline TOML and the model TOML.

use std::path::Path;

use flowssc_model::ModelConfig;
use flowssc_stage::PipelineConfig;

/// The pipeline TOML; an accepted config must read back from its own TOML unchanged.
pub fn pipeline_toml(data: &[u8]) -> bool {
    let origin = Path::new("fuzz-pipeline.toml");
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let Ok(config) = PipelineConfig::from_toml(text, origin) else {
        return false;
    };
    let again = PipelineConfig::from_toml(&config.to_toml(), origin)
        .expect("a pipeline config's own TOML parses");
    assert_eq!(config, again, "pipeline TOML round trip");
    true
}

/// A model TOML (parsed and validated as `--model PATH` reads it); an accepted config must
/// read back from its own TOML unchanged.
pub fn model_toml(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let Ok(config) = ModelConfig::from_toml_str(text, "fuzz-model.toml") else {
        return false;
    };
    let _ = config.num_voxels();
    let _ = config.canvas();
    let _ = config.token_grid();
    if let Ok(own) = toml::to_string(&config) {
        let again = ModelConfig::from_toml_str(&own, "fuzz-model.toml")
            .expect("a model config's own TOML parses");
        assert_eq!(config, again, "model TOML round trip");
    }
    true
}
