//! Weight files: expected names, validation reporting all problems, corrupt and truncated files.

use std::collections::HashMap;
use std::path::PathBuf;

use flowssc_model::init::{init_weights, write_init_weights};
use flowssc_model::weights::{OwnedTensor, expected_tensors, write_safetensors};
use flowssc_model::{ModelConfig, StoredDtype, TensorProblem, WeightFile, WeightsError};
use proptest::prelude::*;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("flowssc-model-tests-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn tiny() -> ModelConfig {
    ModelConfig::preset("tiny").unwrap()
}

#[test]
fn names_and_shapes_match_the_reference_state_dict() {
    let listed = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/tiny_names.txt"
    ))
    .unwrap();
    let mut reference: Vec<String> = listed.lines().map(str::to_owned).collect();
    let mut ours: Vec<String> = expected_tensors(&tiny())
        .iter()
        .map(|t| format!("{} {:?}", t.name, t.shape))
        .collect();
    reference.sort();
    ours.sort();
    assert_eq!(ours, reference);
}

#[test]
fn every_preset_has_unique_names() {
    for name in flowssc_model::config::PRESETS {
        let specs = expected_tensors(&ModelConfig::preset(name).unwrap());
        let unique: std::collections::HashSet<_> = specs.iter().map(|s| &s.name).collect();
        assert_eq!(unique.len(), specs.len(), "{name}");
    }
}

#[test]
fn written_weights_validate_in_every_dtype() {
    let cfg = tiny();
    for (dtype, tag) in [
        (StoredDtype::F32, "f32"),
        (StoredDtype::Bf16, "bf16"),
        (StoredDtype::F16, "f16"),
    ] {
        let path = tmp(&format!("ok-{tag}.safetensors"));
        write_init_weights(&cfg, 3, dtype, &path).unwrap();
        let file = WeightFile::open_validated(&path, &cfg).unwrap();
        assert_eq!(file.metadata()["config"], "tiny");
        let t = file.tensor("dit.x_embed.weight").unwrap();
        assert_eq!(t.dtype, dtype);
        assert_eq!(t.shape, &[32, 16, 2, 2]);
    }
}

#[test]
fn f32_file_round_trips_exactly() {
    let cfg = tiny();
    let path = tmp("roundtrip.safetensors");
    let tensors = init_weights(&cfg, 11);
    write_safetensors(&path, &tensors, StoredDtype::F32, HashMap::new()).unwrap();
    let file = WeightFile::open(&path).unwrap();
    for t in &tensors {
        assert_eq!(
            file.tensor(&t.name).unwrap().to_f32_vec(),
            t.data,
            "{}",
            t.name
        );
    }
}

#[test]
fn validation_reports_all_problems_at_once() {
    let cfg = tiny();
    let mut tensors = init_weights(&cfg, 1);
    tensors.retain(|t| t.name != "vae.encoder.attn.to_k.weight");
    let shape = tensors
        .iter_mut()
        .find(|t| t.name == "dit.x_embed.bias")
        .unwrap();
    shape.shape = vec![16];
    shape.data.truncate(16);
    let nan = tensors
        .iter_mut()
        .find(|t| t.name == "coarse.head.weight")
        .unwrap();
    nan.data[5] = f32::NAN;
    nan.data[9] = f32::INFINITY;
    tensors.push(OwnedTensor {
        name: "extra.weight".into(),
        shape: vec![2],
        data: vec![1.0, 2.0],
    });
    let path = tmp("bad.safetensors");
    write_safetensors(&path, &tensors, StoredDtype::F32, HashMap::new()).unwrap();
    let err = WeightFile::open_validated(&path, &cfg).unwrap_err();
    let WeightsError::Mismatch { problems, .. } = &err else {
        panic!("{err}")
    };
    let expected = [
        TensorProblem::Missing {
            name: "vae.encoder.attn.to_k.weight".into(),
            expected: vec![32, 32],
        },
        TensorProblem::NonFinite {
            name: "coarse.head.weight".into(),
            count: 2,
            first: 5,
        },
        TensorProblem::Shape {
            name: "dit.x_embed.bias".into(),
            expected: vec![32],
            found: vec![16],
        },
        TensorProblem::Unexpected {
            name: "extra.weight".into(),
            found: vec![2],
        },
    ];
    for p in &expected {
        assert!(problems.contains(p), "{p} not reported in:\n{err}");
    }
    assert_eq!(problems.len(), expected.len(), "{err}");
    let text = err.to_string();
    assert!(
        text.contains("`dit.x_embed.bias`: expected shape [32], found [16]"),
        "{text}"
    );
}

#[test]
fn wrong_dtype_is_reported() {
    let cfg = tiny();
    let tensors = init_weights(&cfg, 1);
    let mut bytes: Vec<Vec<u8>> = Vec::new();
    let mut views = Vec::new();
    for t in &tensors {
        let (dtype, data) = if t.name == "vae.latent_std" {
            (
                safetensors::Dtype::I32,
                t.data
                    .iter()
                    .flat_map(|v| (*v as i32).to_le_bytes())
                    .collect(),
            )
        } else {
            (
                safetensors::Dtype::F32,
                t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            )
        };
        bytes.push(data);
        views.push((t.name.clone(), dtype, t.shape.clone()));
    }
    let views: Vec<_> = views
        .into_iter()
        .zip(&bytes)
        .map(|((n, d, s), b)| (n, safetensors::tensor::TensorView::new(d, s, b).unwrap()))
        .collect();
    let path = tmp("dtype.safetensors");
    safetensors::serialize_to_file(views, None, &path).unwrap();
    let err = WeightFile::open_validated(&path, &cfg)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("`vae.latent_std`: expected dtype F32, BF16 or F16, found I32"),
        "{err}"
    );
}

fn good_bytes() -> Vec<u8> {
    let path = tmp("good.safetensors");
    write_init_weights(&tiny(), 0, StoredDtype::F32, &path).unwrap();
    std::fs::read(path).unwrap()
}

#[test]
fn truncated_files_are_corrupt_not_panics() {
    let bytes = good_bytes();
    let path = tmp("truncated.safetensors");
    for cut in [0, 1, 7, 8, 9, 100, bytes.len() / 2, bytes.len() - 1] {
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let err = WeightFile::open(&path).unwrap_err();
        assert!(
            matches!(err, WeightsError::Corrupt { .. }),
            "cut {cut}: {err}"
        );
        assert!(err.to_string().contains("truncated.safetensors"), "{err}");
    }
}

#[test]
fn missing_file_names_the_path() {
    let err = WeightFile::open(std::path::Path::new("/nonexistent/w.safetensors")).unwrap_err();
    assert!(
        matches!(err, WeightsError::Open { .. })
            && err.to_string().contains("/nonexistent/w.safetensors")
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn garbage_never_panics(garbage in proptest::collection::vec(any::<u8>(), 0..512)) {
        let path = tmp("garbage.safetensors");
        std::fs::write(&path, &garbage).unwrap();
        prop_assert!(WeightFile::open(&path).is_err());
    }

    #[test]
    fn flipped_header_bytes_never_panic(pos in 0usize..400, byte in any::<u8>()) {
        let mut bytes = good_bytes();
        let pos = pos.min(bytes.len() - 1);
        bytes[pos] = byte;
        let path = tmp(&format!("flip-{pos}.safetensors"));
        std::fs::write(&path, &bytes).unwrap();
        if let Ok(file) = WeightFile::open(&path) {
            let _ = file.validate(&tiny());
        }
    }
}
