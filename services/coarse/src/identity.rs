//! The model identity every stage writes into `FrameHeader::model_id`: 32 bytes that change
//! whenever the model config or a single byte of the weights file changes, so a consumer can
//! tell exactly which model produced a grid.
//!
//! `model_id = SHA-256("flowssc.model-id.v1\n" || SHA-256(config TOML) || SHA-256(weights file))`,
//! where the config TOML is the canonical serialisation of the loaded [`ModelConfig`] (so a
//! preset name and a TOML file with the same content agree). Computed once at start-up.

use std::io::Read;
use std::path::Path;

use flowssc_model::ModelConfig;
use flowssc_wire::MODEL_ID_LEN;
use sha2::{Digest, Sha256};

/// Domain tag of the identity's version.
const TAG: &[u8] = b"flowssc.model-id.v1\n";

/// The identity of `cfg` with the weights file `weights` (read once, streamed).
pub fn model_identity(cfg: &ModelConfig, weights: &Path) -> Result<[u8; MODEL_ID_LEN], String> {
    let config = toml::to_string(cfg)
        .map_err(|e| format!("model config `{}`: cannot serialise: {e}", cfg.name))?;
    let mut file = std::fs::File::open(weights)
        .map_err(|e| format!("{}: cannot read: {e}", weights.display()))?;
    let mut hasher = Sha256::new();
    let mut chunk = vec![0u8; 1 << 20];
    loop {
        let n = file
            .read(&mut chunk)
            .map_err(|e| format!("{}: cannot read: {e}", weights.display()))?;
        if n == 0 {
            break;
        }
        hasher.update(&chunk[..n]);
    }
    let weights_digest = hasher.finalize();
    let mut outer = Sha256::new();
    outer.update(TAG);
    outer.update(Sha256::digest(config.as_bytes()));
    outer.update(weights_digest);
    let mut id = [0u8; MODEL_ID_LEN];
    id.copy_from_slice(&outer.finalize());
    Ok(id)
}

/// Lower-case hex of an identity (64 characters).
pub fn model_id_hex(id: &[u8; MODEL_ID_LEN]) -> String {
    id.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_identity_follows_every_weight_byte_and_the_config() {
        let dir = std::env::temp_dir().join(format!("flowssc-id-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("w.bin");
        let bytes: Vec<u8> = (0..3_000_000u32).map(|i| (i % 253) as u8).collect();
        std::fs::write(&path, &bytes).unwrap();
        let tiny = ModelConfig::load("tiny").unwrap();
        let a = model_identity(&tiny, &path).unwrap();
        assert_eq!(a, model_identity(&tiny, &path).unwrap());
        assert_ne!(a, [0; MODEL_ID_LEN]);

        let mut changed = bytes.clone();
        changed[2_500_000] ^= 1;
        std::fs::write(&path, &changed).unwrap();
        assert_ne!(model_identity(&tiny, &path).unwrap(), a);

        std::fs::write(&path, &bytes).unwrap();
        let mut other = tiny.clone();
        other.sampler.default_steps *= 2;
        assert_ne!(model_identity(&other, &path).unwrap(), a);

        let err = model_identity(&tiny, &dir.join("absent")).unwrap_err();
        assert!(err.contains("absent"), "{err}");
        assert_eq!(model_id_hex(&a).len(), 64);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
