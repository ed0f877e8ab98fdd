//! Deterministic init and noise bit-exactness against values written by the Python reference.

use flowssc_model::init::init_weights;
use flowssc_model::noise::{NoiseStream, mix64};
use flowssc_model::{ModelConfig, WeightFile};

#[test]
fn init_is_deterministic_and_seed_dependent() {
    let cfg = ModelConfig::preset("tiny").unwrap();
    let a = init_weights(&cfg, 5);
    let b = init_weights(&cfg, 5);
    let c = init_weights(&cfg, 6);
    assert_eq!(a, b);
    for (x, y) in a.iter().zip(&c) {
        assert_ne!(x.data, y.data, "{} ignores the seed", x.name);
    }
}

#[test]
fn init_draws_every_tensor_with_sane_scale() {
    let cfg = ModelConfig::preset("tiny").unwrap();
    for t in init_weights(&cfg, 0) {
        assert!(t.data.iter().all(|v| v.is_finite()), "{}", t.name);
        assert!(t.data.iter().any(|&v| v != 0.0), "{} is all zero", t.name);
        let rms = (t.data.iter().map(|v| v * v).sum::<f32>() / t.data.len() as f32).sqrt();
        assert!(rms > 1e-3 && rms < 2.0, "{}: rms {rms}", t.name);
        if t.name.ends_with("std") {
            assert!(t.data.iter().all(|&v| v >= 1.0), "{}", t.name);
        }
    }
}

#[test]
fn committed_tiny_weights_are_the_rust_init() {
    let cfg = ModelConfig::preset("tiny").unwrap();
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/tiny_seed0.safetensors"
    );
    let file = WeightFile::open_validated(std::path::Path::new(path), &cfg).unwrap();
    for t in init_weights(&cfg, 0) {
        assert_eq!(
            file.tensor(&t.name).unwrap().to_f32_vec(),
            t.data,
            "{}",
            t.name
        );
    }
}

fn fixture() -> serde_json::Value {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/noise_values.json"
    ))
    .unwrap();
    serde_json::from_str(&text).unwrap()
}

fn parse_u64(v: &serde_json::Value) -> u64 {
    v.as_str().unwrap().parse().unwrap()
}

#[test]
fn mix64_matches_python() {
    for (input, output) in fixture()["mix64"].as_object().unwrap() {
        assert_eq!(
            mix64(input.parse().unwrap()),
            parse_u64(output),
            "mix64({input})"
        );
    }
}

#[test]
fn noise_streams_are_bit_exact_with_python() {
    let fx = fixture();
    let cases = fx["cases"].as_array().unwrap();
    assert!(cases.len() >= 4);
    for case in cases {
        let (seed, frame) = (parse_u64(&case["seed"]), parse_u64(&case["frame"]));
        let mut s = NoiseStream::new(seed, frame);
        for (i, want) in case["u64"].as_array().unwrap().iter().enumerate() {
            assert_eq!(
                s.next_u64(),
                parse_u64(want),
                "seed {seed} frame {frame} u64 #{i}"
            );
        }
        let mut s = NoiseStream::new(seed, frame);
        for (i, want) in case["normal_bits"].as_array().unwrap().iter().enumerate() {
            let got = s.next_normal().to_bits();
            assert_eq!(
                u64::from(got),
                want.as_u64().unwrap(),
                "seed {seed} frame {frame} normal #{i}"
            );
        }
    }
}

#[test]
fn canvas_noise_fixture_is_reproduced() {
    // The fixture's sampler noise ([10, 10, 8], corner zeroed) is the stream (0, 0) in order.
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/tiny_fixtures.safetensors"
    );
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let t = st.tensor("out.noise").unwrap();
    assert_eq!(t.shape(), &[10, 10, 8]);
    let want: Vec<f32> = t
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let mut s = NoiseStream::new(0, 0);
    for (idx, &w) in want.iter().enumerate() {
        let (row, col) = (idx / 80, (idx / 8) % 10);
        let v = s.next_normal();
        let expect = if row >= 8 && col >= 8 { 0.0 } else { v };
        assert_eq!(expect.to_bits(), w.to_bits(), "element {idx}");
    }
}
