//! A safetensors weights file, read as the loader maps it.

use std::sync::OnceLock;

use flowssc_model::{ModelConfig, WeightFile};

use crate::scratch;

/// Tensors larger than this are only sliced, not widened, so one input stays fast.
const WIDEN_LIMIT: usize = 1 << 16;

fn presets() -> &'static [ModelConfig] {
    static PRESETS: OnceLock<Vec<ModelConfig>> = OnceLock::new();
    PRESETS.get_or_init(|| {
        ["tiny", "edge"]
            .iter()
            .map(|name| ModelConfig::preset(name).expect("a shipped preset"))
            .collect()
    })
}

/// The header and offsets (`WeightFile::open`), every tensor's view (its bytes must be its
/// shape's size), its values, the metadata, and validation against the tiny and edge configs.
pub fn safetensors(data: &[u8]) -> bool {
    let path = scratch::file_with("weights.safetensors", data);
    let Ok(file) = WeightFile::open(&path) else {
        return false;
    };
    let _ = file.metadata().len();
    for name in file.names() {
        let Ok(view) = file.tensor(name) else {
            continue;
        };
        let elements = view.shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
        assert_eq!(
            elements,
            Some(view.numel()),
            "tensor `{name}`: shape {:?} but {} bytes",
            view.shape,
            view.bytes.len()
        );
        assert_eq!(
            view.bytes.len() % view.dtype.size(),
            0,
            "tensor `{name}`: ragged bytes"
        );
        if view.numel() <= WIDEN_LIMIT {
            let _ = view.to_f32_vec();
        }
    }
    for config in presets() {
        let _ = file.validate(config);
    }
    true
}
