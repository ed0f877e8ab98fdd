//! Fault injection, scenario 5: a bad config or bad weights are refused at start-up, before any
//! stage process starts serving: `flowssc run` exits non-zero with a message naming the file,
//! the field and the expected versus found value, spawns no stage, and leaves no shared memory.

mod cli_support;

use std::path::Path;

use cli_support::{ROOT, flowssc_exits, scratch, shm_files};
use flowssc_model::init::{file_metadata, init_weights};
use flowssc_model::weights::store::write_safetensors;
use flowssc_model::{ModelConfig, StoredDtype};

/// Runs `flowssc run ARGS` on the demo; asserts it fails before any stage starts and that its
/// error names every one of `needles`.
fn refused(tag: &str, args: &[&str], needles: &[&str]) {
    let prefix = format!("ffs{}{tag}_", std::process::id());
    let data = format!("{ROOT}/data/demo");
    let mut all = vec![
        "run", "--data", &data, "--model", "tiny", "--prefix", &prefix,
    ];
    all.extend_from_slice(args);
    // Exit 1: refused (not a success, not a crash).
    let text = flowssc_exits(&all, 1);
    for needle in needles {
        assert!(text.contains(needle), "{tag}: no {needle:?} in:\n{text}");
    }
    assert!(
        !text.contains("stage spawned"),
        "{tag}: a stage started:\n{text}"
    );
    assert!(!text.contains("panicked"), "{tag}: {text}");
    let left = shm_files(&prefix);
    assert!(left.is_empty(), "{tag}: left in /dev/shm: {left:?}");
}

fn tiny() -> ModelConfig {
    ModelConfig::load("tiny").unwrap()
}

/// Good tiny weights, passed through `edit` before writing.
fn weights(path: &Path, edit: impl FnOnce(&mut Vec<flowssc_model::weights::store::OwnedTensor>)) {
    let cfg = tiny();
    let mut tensors = init_weights(&cfg, 0);
    edit(&mut tensors);
    write_safetensors(
        path,
        &tensors,
        StoredDtype::F32,
        file_metadata(&cfg, Some(0)),
    )
    .unwrap();
}

#[test]
fn an_unknown_config_key_is_refused() {
    let dir = scratch("fs", "key");
    let config = dir.join("bad.toml");
    let text = std::fs::read_to_string(format!("{ROOT}/config/pipeline.toml")).unwrap();
    let text = text.replace("[flow]\n", "[flow]\nwindoww = 3\n");
    std::fs::write(&config, text).unwrap();
    refused(
        "key",
        &["--config", config.to_str().unwrap()],
        &[config.to_str().unwrap(), "windoww"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_missing_weights_file_is_refused() {
    let dir = scratch("fs", "missing");
    let path = dir.join("nowhere.safetensors");
    let p = path.to_str().unwrap();
    refused("missing", &["--weights", p], &["model.weights", p]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn weights_with_a_wrong_shape_or_nan_are_refused() {
    let dir = scratch("fs", "shape");
    let shape = dir.join("shape.safetensors");
    weights(&shape, |t| {
        let x = t.iter_mut().find(|t| t.name == "dit.x_embed.bias").unwrap();
        x.shape = vec![16];
        x.data.truncate(16);
    });
    let p = shape.to_str().unwrap();
    refused(
        "shape",
        &["--weights", p],
        &[p, "`dit.x_embed.bias`: expected shape [32], found [16]"],
    );
    let nan = dir.join("nan.safetensors");
    weights(&nan, |t| {
        let x = t
            .iter_mut()
            .find(|t| t.name == "coarse.head.weight")
            .unwrap();
        x.data[7] = f32::NAN;
    });
    let p = nan.to_str().unwrap();
    refused(
        "nan",
        &["--weights", p],
        &[
            p,
            "`coarse.head.weight`: 1 non-finite value(s), first at flat index 7",
        ],
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn weights_with_a_wrong_dtype_or_truncated_are_refused() {
    let dir = scratch("fs", "dtype");
    let good = dir.join("good.safetensors");
    weights(&good, |_| {});
    let bytes = std::fs::read(&good).unwrap();

    // Same element size, other dtype: edit the first tensor's dtype in the JSON header.
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + header_len]).unwrap();
    let at = header.find("\"F32\"").expect("an F32 tensor") + 8;
    let mut edited = bytes.clone();
    edited[at..at + 5].copy_from_slice(b"\"I32\"");
    let dtype = dir.join("dtype.safetensors");
    std::fs::write(&dtype, &edited).unwrap();
    let p = dtype.to_str().unwrap();
    refused(
        "dtype",
        &["--weights", p],
        &[p, "expected dtype F32, BF16 or F16, found I32"],
    );

    let truncated = dir.join("truncated.safetensors");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let p = truncated.to_str().unwrap();
    refused(
        "truncated",
        &["--weights", p],
        &[p, "is not a valid safetensors file"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}
