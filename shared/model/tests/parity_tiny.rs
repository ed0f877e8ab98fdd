//! Rust forward passes against the PyTorch reference's fixtures for the tiny config
//! (`shared/model/tests/data/tiny_fixtures.safetensors`, written by `reference/make_fixtures.py`
//! from the weights `tiny_seed0.safetensors`).
//!
//! Tolerances: f32 runtime, max abs error <= 1e-4 x the reference's max |value| (the issue's
//! tier); bf16 runtime, <= 1e-2 x max |value| (measured 3.6e-3: weights and activations in bf16, 8-bit
//! mantissa, through a dozen layers); labels agree on >= 99.9% (f32) / >= 99% (bf16) of voxels.

use std::collections::HashMap;
use std::path::PathBuf;

use flowssc_kernels::Isa;
use flowssc_model::coarse::{CoarsePredictor, adapt_projection, normalise_image};
use flowssc_model::config::{AttentionMode, RuntimeDtype};
use flowssc_model::dit::Dit;
use flowssc_model::nn::Loader;
use flowssc_model::refiner::Refiner;
use flowssc_model::vae::{Decoder, Encoder};
use flowssc_model::{ModelConfig, WeightFile, canvas};
use safetensors::{Dtype, SafeTensors};

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

/// The fixture arrays, decoded.
struct Fixtures {
    f32s: HashMap<String, Vec<f32>>,
    f64s: HashMap<String, Vec<f64>>,
    u8s: HashMap<String, Vec<u8>>,
}

impl Fixtures {
    fn load() -> Self {
        let bytes = std::fs::read(data("tiny_fixtures.safetensors")).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let mut fx = Fixtures {
            f32s: HashMap::new(),
            f64s: HashMap::new(),
            u8s: HashMap::new(),
        };
        for (name, view) in st.tensors() {
            let raw = view.data();
            match view.dtype() {
                Dtype::F32 => {
                    let v = raw
                        .chunks_exact(4)
                        .map(|b| f32::from_le_bytes(b.try_into().unwrap()));
                    fx.f32s.insert(name, v.collect());
                }
                Dtype::F64 => {
                    let v = raw
                        .chunks_exact(8)
                        .map(|b| f64::from_le_bytes(b.try_into().unwrap()));
                    fx.f64s.insert(name, v.collect());
                }
                Dtype::U8 => {
                    fx.u8s.insert(name, raw.to_vec());
                }
                other => panic!("unexpected fixture dtype {other:?}"),
            }
        }
        fx
    }

    fn f32(&self, name: &str) -> &[f32] {
        self.f32s
            .get(name)
            .unwrap_or_else(|| panic!("fixture {name} missing"))
    }

    fn u8(&self, name: &str) -> &[u8] {
        self.u8s
            .get(name)
            .unwrap_or_else(|| panic!("fixture {name} missing"))
    }

    fn mat34(&self, name: &str) -> [[f64; 4]; 3] {
        let v = self
            .f64s
            .get(name)
            .unwrap_or_else(|| panic!("fixture {name} missing"));
        std::array::from_fn(|r| std::array::from_fn(|c| v[r * 4 + c]))
    }
}

fn config(dtype: RuntimeDtype) -> ModelConfig {
    let mut cfg = ModelConfig::preset("tiny").unwrap();
    cfg.runtime.dtype = dtype.into();
    cfg
}

fn weights(cfg: &ModelConfig) -> WeightFile {
    WeightFile::open_validated(&data("tiny_seed0.safetensors"), cfg).unwrap()
}

/// Asserts `max |ours - ref| <= tol * max |ref|`, naming the tensor.
fn assert_close(what: &str, ours: &[f32], reference: &[f32], tol: f32) {
    assert_eq!(ours.len(), reference.len(), "{what}: length");
    let scale = reference
        .iter()
        .fold(0.0f32, |m, v| m.max(v.abs()))
        .max(1e-12);
    let (mut worst, mut at) = (0.0f32, 0);
    for (i, (a, b)) in ours.iter().zip(reference).enumerate() {
        let e = (a - b).abs();
        if e > worst || e.is_nan() {
            worst = e;
            at = i;
        }
    }
    assert!(
        worst <= tol * scale,
        "{what}: max abs error {worst:e} at {at} (ours {}, ref {}) exceeds {tol:e} x scale {scale:e}",
        ours[at],
        reference[at]
    );
}

/// Asserts that at least `min_fraction` of the labels agree.
fn assert_labels(what: &str, ours: &[u8], reference: &[u8], min_fraction: f64) {
    assert_eq!(ours.len(), reference.len(), "{what}: length");
    let same = ours.iter().zip(reference).filter(|(a, b)| a == b).count();
    let fraction = same as f64 / ours.len() as f64;
    assert!(
        fraction >= min_fraction,
        "{what}: only {same} of {} labels agree ({:.4}%)",
        ours.len(),
        fraction * 100.0
    );
}

const F32_TOL: f32 = 1e-4;
const BF16_TOL: f32 = 1e-2;

fn tolerances(dtype: RuntimeDtype) -> (f32, f64) {
    match dtype {
        RuntimeDtype::F32 => (F32_TOL, 0.999),
        RuntimeDtype::Bf16 => (BF16_TOL, 0.99),
    }
}

#[test]
fn preprocessing_matches_the_reference() {
    let fx = Fixtures::load();
    let cfg = config(RuntimeDtype::F32);
    let raw = fx.u8("preprocess.raw_small");
    let [hi, wi] = cfg.coarse.image;
    let mut out = vec![0.0; hi * wi * 3];
    normalise_image(raw, 200, 60, hi, wi, cfg.coarse.downsample, &mut out);
    assert_close(
        "preprocess.image_small",
        &out,
        fx.f32("preprocess.image_small"),
        1e-6,
    );
    let p = adapt_projection(&fx.mat34("input.P2"), cfg.coarse.downsample);
    let expected = fx.mat34("preprocess.P_small");
    for r in 0..3 {
        for c in 0..4 {
            assert!((p[r][c] - expected[r][c]).abs() <= 1e-9 * expected[r][c].abs().max(1.0));
        }
    }
}

fn check_coarse(dtype: RuntimeDtype) {
    let fx = Fixtures::load();
    let cfg = config(dtype);
    let file = weights(&cfg);
    let loader = Loader::new(&file, dtype);
    let mut coarse = CoarsePredictor::new(&cfg, &loader).unwrap();
    let mut labels = vec![0u8; cfg.num_voxels()];
    let (p, tr) = (fx.mat34("input.P"), fx.mat34("input.Tr"));
    coarse
        .forward_normalised(Isa::active(), fx.f32("input.image"), &p, &tr, &mut labels)
        .unwrap();
    let (_, min_agree) = tolerances(dtype);
    assert_labels(
        "out.coarse_labels",
        &labels,
        fx.u8("out.coarse_labels"),
        min_agree,
    );
}

#[test]
fn coarse_predictor_matches_the_reference_f32() {
    check_coarse(RuntimeDtype::F32);
}

#[test]
fn coarse_predictor_matches_the_reference_bf16() {
    check_coarse(RuntimeDtype::Bf16);
}

fn check_encoder(dtype: RuntimeDtype, mode: AttentionMode, fixture: &str) {
    let fx = Fixtures::load();
    let mut cfg = config(dtype);
    cfg.vae.encoder.attention = mode;
    let file = weights(&cfg);
    let mut encoder = Encoder::new(&cfg, &Loader::new(&file, dtype)).unwrap();
    let mut z = vec![0.0; cfg.num_queries() * cfg.triplane.channels];
    let tokens = encoder
        .forward(Isa::active(), fx.u8("out.coarse_labels"), &mut z)
        .unwrap();
    assert_eq!(tokens * cfg.vae.encoder.dim, fx.f32("act.enc_tokens").len());
    assert_close(fixture, &z, fx.f32(fixture), tolerances(dtype).0);
}

#[test]
fn encoder_matches_the_reference_f32_global_and_local() {
    check_encoder(
        RuntimeDtype::F32,
        AttentionMode::Global,
        "out.coarse_latent",
    );
    check_encoder(
        RuntimeDtype::F32,
        AttentionMode::Local,
        "local.coarse_latent",
    );
}

#[test]
fn encoder_matches_the_reference_bf16() {
    check_encoder(
        RuntimeDtype::Bf16,
        AttentionMode::Global,
        "out.coarse_latent",
    );
    check_encoder(
        RuntimeDtype::Bf16,
        AttentionMode::Local,
        "local.coarse_latent",
    );
}

#[test]
fn local_encoder_gives_identical_bits_on_one_and_two_threads() {
    let fx = Fixtures::load();
    for dtype in [RuntimeDtype::F32, RuntimeDtype::Bf16] {
        let mut cfg = config(dtype);
        cfg.vae.encoder.attention = AttentionMode::Local;
        let file = weights(&cfg);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut encoder = Encoder::new(&cfg, &Loader::new(&file, dtype)).unwrap();
                let mut z = vec![0.0f32; cfg.num_queries() * cfg.triplane.channels];
                encoder
                    .forward(Isa::active(), fx.u8("out.coarse_labels"), &mut z)
                    .unwrap();
                z.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            })
        };
        assert_eq!(run(1), run(2), "{dtype:?}");
    }
}

fn check_dit(dtype: RuntimeDtype) {
    let fx = Fixtures::load();
    let cfg = config(dtype);
    let file = weights(&cfg);
    let mut dit = Dit::new(&cfg, &Loader::new(&file, dtype)).unwrap();
    let cells = fx.f32("out.noise").len();
    let mut velocity = vec![0.0; cells];
    let mut x = fx.f32("out.noise").to_vec();
    canvas::zero_corner(cfg.triplane.size, cfg.triplane.channels, &mut x);
    for (steps, dt_base) in [(1, 0.0), (4, 2.0)] {
        dit.forward(
            Isa::active(),
            &x,
            fx.f32("out.coarse_canvas"),
            0.0,
            dt_base,
            &mut velocity,
        )
        .unwrap();
        let name = format!("steps{steps}.dit_velocity0");
        assert_close(&name, &velocity, fx.f32(&name), tolerances(dtype).0);
    }
}

#[test]
fn dit_matches_the_reference_f32() {
    check_dit(RuntimeDtype::F32);
}

#[test]
fn dit_matches_the_reference_bf16() {
    check_dit(RuntimeDtype::Bf16);
}

fn check_refine_and_decode(dtype: RuntimeDtype) {
    let fx = Fixtures::load();
    let cfg = config(dtype);
    let file = weights(&cfg);
    let loader = Loader::new(&file, dtype);
    let mut refiner = Refiner::new(&cfg, &loader).unwrap();
    let mut decoder = Decoder::new(&cfg, &loader).unwrap();
    let (tol, min_agree) = tolerances(dtype);
    let mut z = vec![0.0; cfg.num_queries() * cfg.triplane.channels];
    let mut labels = vec![0u8; cfg.num_voxels()];
    for steps in [1u32, 4] {
        refiner
            .refine(
                Isa::active(),
                fx.u8("out.coarse_labels"),
                steps,
                0,
                0,
                &mut z,
            )
            .unwrap();
        let name = format!("steps{steps}.refined_canvas");
        assert_close(&name, refiner.refined_canvas(), fx.f32(&name), tol);
        // Decode the reference's own refined latent, so label agreement measures the decoder.
        let mut z_ref = vec![0.0; z.len()];
        canvas::decompose(
            cfg.triplane.size,
            cfg.triplane.channels,
            fx.f32(&name),
            &mut z_ref,
        );
        decoder.forward(Isa::active(), &z_ref, &mut labels).unwrap();
        let name = format!("steps{steps}.labels");
        assert_labels(&name, &labels, fx.u8(&name), min_agree);
    }
}

#[test]
fn refiner_and_decoder_match_the_reference_f32() {
    check_refine_and_decode(RuntimeDtype::F32);
}

#[test]
fn refiner_and_decoder_match_the_reference_bf16() {
    check_refine_and_decode(RuntimeDtype::Bf16);
}

#[test]
fn sampler_noise_is_the_reference_noise() {
    let fx = Fixtures::load();
    let cfg = config(RuntimeDtype::F32);
    let mut noise = vec![0.0; fx.f32("out.noise").len()];
    flowssc_model::NoiseStream::new(0, 0).fill_normal(&mut noise);
    canvas::zero_corner(cfg.triplane.size, cfg.triplane.channels, &mut noise);
    assert_eq!(noise, fx.f32("out.noise"));
}

#[test]
fn one_and_two_threads_give_identical_bits() {
    let fx = Fixtures::load();
    let cfg = config(RuntimeDtype::F32);
    let file = weights(&cfg);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let loader = Loader::new(&file, RuntimeDtype::F32);
            let mut coarse = CoarsePredictor::new(&cfg, &loader).unwrap();
            let mut refiner = Refiner::new(&cfg, &loader).unwrap();
            let mut decoder = Decoder::new(&cfg, &loader).unwrap();
            let mut coarse_labels = vec![0u8; cfg.num_voxels()];
            let (p, tr) = (fx.mat34("input.P"), fx.mat34("input.Tr"));
            coarse
                .forward_normalised(
                    Isa::active(),
                    fx.f32("input.image"),
                    &p,
                    &tr,
                    &mut coarse_labels,
                )
                .unwrap();
            let mut z = vec![0.0; cfg.num_queries() * cfg.triplane.channels];
            refiner
                .refine(Isa::active(), &coarse_labels, 4, 7, 3, &mut z)
                .unwrap();
            let mut labels = vec![0u8; cfg.num_voxels()];
            decoder.forward(Isa::active(), &z, &mut labels).unwrap();
            (
                coarse_labels,
                z.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                labels,
            )
        })
    };
    assert_eq!(run(1), run(2));
}

/// The decoder's logits on the reference's coarse latent (`decoder.coarse_logits`, voxel-major
/// `[Gx][Gy][Gz][classes]`), and its labels are their argmax.
fn check_decoder_logits(dtype: RuntimeDtype) {
    let fx = Fixtures::load();
    let cfg = config(dtype);
    let file = weights(&cfg);
    let mut decoder = Decoder::new(&cfg, &Loader::new(&file, dtype)).unwrap();
    let (tol, _) = tolerances(dtype);
    let mut labels = vec![0u8; cfg.num_voxels()];
    let mut logits = vec![0.0f32; cfg.num_voxels() * cfg.grid.classes];
    decoder
        .forward_logits(
            Isa::active(),
            fx.f32("out.coarse_latent"),
            &mut labels,
            &mut logits,
        )
        .unwrap();
    assert_close(
        "decoder.coarse_logits",
        &logits,
        fx.f32("decoder.coarse_logits"),
        tol,
    );
    for (voxel, (row, &label)) in logits
        .chunks_exact(cfg.grid.classes)
        .zip(&labels)
        .enumerate()
    {
        let best = row
            .iter()
            .enumerate()
            .fold(0, |best, (k, &v)| if v > row[best] { k } else { best });
        assert_eq!(usize::from(label), best, "voxel {voxel}: {row:?}");
    }
    let mut fused = vec![0u8; cfg.num_voxels()];
    decoder
        .forward(Isa::active(), fx.f32("out.coarse_latent"), &mut fused)
        .unwrap();
    assert_labels("forward vs forward_logits", &fused, &labels, 0.99);
    let mut short = vec![0.0f32; logits.len() - 1];
    let err = decoder
        .forward_logits(
            Isa::active(),
            fx.f32("out.coarse_latent"),
            &mut labels,
            &mut short,
        )
        .unwrap_err()
        .to_string();
    assert!(err.contains("logits"), "{err}");
}

#[test]
fn decoder_logits_match_the_reference_f32() {
    check_decoder_logits(RuntimeDtype::F32);
}

#[test]
fn decoder_logits_match_the_reference_bf16() {
    check_decoder_logits(RuntimeDtype::Bf16);
}
