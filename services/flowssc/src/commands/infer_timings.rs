//! `flowssc infer --timings-json FILE`: every frame's stage timings as one JSON object, so that
//! benchmark scripts (`reference/flowssc_ref/bench_peers.py`) read numbers instead of parsing
//! the printed lines. Stage names are those of `flowssc model-info --json`.

use std::path::Path;

use anyhow::Context;
use flowssc_model::config::RuntimeDtype;
use serde::Serialize;

use crate::engine::{StageMs, StageTimes};

/// Milliseconds of each stage of one frame (or a mean over frames).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct StageJson {
    /// Coarse prediction (or mapping `--coarse-from` labels to the model grid).
    pub coarse: f64,
    /// VAE encoder of the coarse labels.
    pub vae_encoder: f64,
    /// One DiT step: the sampler's time divided by the step count.
    pub dit_step: f64,
    /// The whole sampler (every DiT step).
    pub dit_sample: f64,
    /// VAE decoder with the fused argmax (+ mapping to the dataset grid).
    pub vae_decoder: f64,
    /// The whole frame.
    pub total: f64,
}

impl StageJson {
    /// The stage times of `m`, with the sampler's time split over `steps` steps.
    pub fn new(m: &StageMs, steps: u32) -> StageJson {
        StageJson {
            coarse: m.coarse,
            vae_encoder: m.encode,
            dit_step: m.sample / f64::from(steps.max(1)),
            dit_sample: m.sample,
            vae_decoder: m.decode,
            total: m.total(),
        }
    }
}

/// One frame's timings.
#[derive(Debug, Clone, Serialize)]
pub struct FrameTimings {
    /// Sequence folder name (`08`).
    pub sequence: String,
    /// Frame name (`000000`).
    pub frame: String,
    /// Non-empty coarse voxels the encoder attended to.
    pub tokens: usize,
    /// Wall-clock milliseconds per stage.
    pub wall_ms: StageJson,
    /// On-CPU milliseconds per stage, summed over every thread of the process.
    pub cpu_ms: StageJson,
}

impl FrameTimings {
    /// A frame's record from the engine's [`StageTimes`].
    pub fn new(
        sequence: &str,
        frame: &str,
        tokens: usize,
        times: &StageTimes,
        steps: u32,
    ) -> FrameTimings {
        FrameTimings {
            sequence: sequence.to_owned(),
            frame: frame.to_owned(),
            tokens,
            wall_ms: StageJson::new(&times.wall, steps),
            cpu_ms: StageJson::new(&times.cpu, steps),
        }
    }
}

/// Mean stage times over a set of frames.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MeanTimings {
    /// How many frames the mean is over.
    pub frames: usize,
    /// Mean wall-clock milliseconds per stage.
    pub wall_ms: StageJson,
    /// Mean on-CPU milliseconds per stage (all threads).
    pub cpu_ms: StageJson,
}

/// What `--timings-json` writes: the run's settings, every frame, and the means.
#[derive(Debug, Clone, Serialize)]
pub struct TimingsReport {
    /// Model config name.
    pub model: String,
    /// Runtime dtype of the kernels (`f32` or `bf16`).
    pub dtype: RuntimeDtype,
    /// Worker threads of the pool the model ran on.
    pub threads: usize,
    /// Sampler steps per frame.
    pub steps: u32,
    /// Noise seed.
    pub seed: u64,
    /// Kernel dispatch path (`Avx512Bf16`, ...).
    pub isa: String,
    /// Weights file.
    pub weights: String,
    /// `image` (built-in coarse predictor) or `external` (`--coarse-from`).
    pub coarse_source: &'static str,
    /// Every frame in the order it ran.
    pub frames: Vec<FrameTimings>,
    /// Mean over every frame.
    pub mean: MeanTimings,
    /// Mean without the first frame (whose scratch buffers were cold); absent with one frame.
    pub warm_mean: Option<MeanTimings>,
}

/// The mean of `frames` (`None` when empty).
pub fn mean_of(frames: &[FrameTimings]) -> Option<MeanTimings> {
    if frames.is_empty() {
        return None;
    }
    let n = frames.len() as f64;
    let mean = |pick: fn(&FrameTimings) -> &StageJson| {
        let sum = |f: fn(&StageJson) -> f64| frames.iter().map(|t| f(pick(t))).sum::<f64>() / n;
        StageJson {
            coarse: sum(|s| s.coarse),
            vae_encoder: sum(|s| s.vae_encoder),
            dit_step: sum(|s| s.dit_step),
            dit_sample: sum(|s| s.dit_sample),
            vae_decoder: sum(|s| s.vae_decoder),
            total: sum(|s| s.total),
        }
    };
    Some(MeanTimings {
        frames: frames.len(),
        wall_ms: mean(|t| &t.wall_ms),
        cpu_ms: mean(|t| &t.cpu_ms),
    })
}

/// Writes `report` as pretty-printed JSON to `path` (its folder created if missing).
pub fn write_report(path: &Path, report: &TimingsReport) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let text = serde_json::to_string_pretty(report).context("serialising the timings")?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}
