//! The single-process FlowSSC engine: one frame in (camera image + calibration, or another
//! method's coarse prediction), refined labels out at the dataset grid, with per-stage timings.
//! The chain itself is [`FlowSsc`] (`shared/model/src/pipeline.rs`), the same one the pipeline
//! stages call, so `flowssc infer` and `flowssc run` produce the same bits; this file adds the
//! timings, the dataset-grid outputs and the weights resolution.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use flowssc_model::init::write_init_weights;
use flowssc_model::{FlowSsc, LoadedModel, ModelConfig, Parts, StoredDtype, WeightFile};
use flowssc_scene::grid_map::{DATASET_GRID, to_dataset_grid_into};
use flowssc_scene::image_io::RgbImage;
use flowssc_scene::{Calib, LabelGrid};
use flowssc_stage::user_cache_dir;

/// Where the coarse labels of a frame come from.
pub enum CoarseInput<'a> {
    /// The camera image and its calibration, through the built-in coarse predictor.
    Image {
        /// The RGB frame.
        image: &'a RgbImage,
        /// Its calibration.
        calib: &'a Calib,
    },
    /// Another SSC method's prediction at the dataset grid (class values, 255 = ignore).
    External(&'a LabelGrid),
}

/// Milliseconds of each stage of one frame.
#[derive(Debug, Clone, Copy, Default)]
pub struct StageMs {
    /// Coarse prediction (or mapping an external prediction to the model grid), plus mapping
    /// the coarse labels to the dataset grid.
    pub coarse: f64,
    /// VAE encoder of the coarse labels (the coarse latent and canvas).
    pub encode: f64,
    /// Shortcut sampler: every DiT step (divide by the step count for one step).
    pub sample: f64,
    /// VAE decoder (+ mapping to the dataset grid).
    pub decode: f64,
}

impl StageMs {
    /// The whole frame.
    pub fn total(&self) -> f64 {
        self.coarse + self.encode + self.sample + self.decode
    }

    /// Adds another frame's times.
    pub fn add(&mut self, other: &StageMs) {
        self.coarse += other.coarse;
        self.encode += other.encode;
        self.sample += other.sample;
        self.decode += other.decode;
    }

    /// Every stage divided by `n` (a mean over `n` frames).
    pub fn scaled(&self, n: f64) -> StageMs {
        StageMs {
            coarse: self.coarse / n,
            encode: self.encode / n,
            sample: self.sample / n,
            decode: self.decode / n,
        }
    }
}

/// Wall-clock and on-CPU milliseconds of each stage of one frame. The on-CPU time is summed over
/// every thread of the process (`CLOCK_PROCESS_CPUTIME_ID`; 0 where unavailable), so
/// on a loaded machine `cpu / threads` estimates the wall time the stage would take if it had
/// its cores to itself.
#[derive(Debug, Clone, Copy, Default)]
pub struct StageTimes {
    /// Wall clock.
    pub wall: StageMs,
    /// On-CPU time of all threads.
    pub cpu: StageMs,
}

impl StageTimes {
    /// Adds another frame's times.
    pub fn add(&mut self, other: &StageTimes) {
        self.wall.add(&other.wall);
        self.cpu.add(&other.cpu);
    }

    /// A mean over `n` frames.
    pub fn scaled(&self, n: f64) -> StageTimes {
        StageTimes {
            wall: self.wall.scaled(n),
            cpu: self.cpu.scaled(n),
        }
    }
}

/// A point in time on both clocks.
#[derive(Clone, Copy)]
struct Stamp {
    wall: Instant,
    cpu_ns: u64,
}

impl Stamp {
    fn now() -> Stamp {
        Stamp {
            wall: Instant::now(),
            cpu_ns: process_cpu_ns(),
        }
    }

    /// (wall ms, cpu ms) from `self` to `later`.
    fn until(&self, later: &Stamp) -> (f64, f64) {
        (
            (later.wall - self.wall).as_secs_f64() * 1e3,
            later.cpu_ns.saturating_sub(self.cpu_ns) as f64 / 1e6,
        )
    }
}

/// Nanoseconds on CPU of every thread of this process (`CLOCK_PROCESS_CPUTIME_ID`: exact, not
/// rounded to scheduler ticks like `/proc/*/schedstat` of a running thread), 0 if unavailable.
fn process_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec for the duration of the call.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return 0;
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// One frame's outputs, borrowed from the engine's reusable grids (valid until the next
/// [`Engine::run`]).
pub struct FrameOutput<'a> {
    /// Coarse labels at the dataset grid.
    pub coarse: &'a LabelGrid,
    /// Refined labels at the dataset grid.
    pub refined: &'a LabelGrid,
    /// The refined labels' class logits at the model grid, `[Gx][Gy][Gz][classes]`
    /// ([`Engine::keep_logits`]; `None` otherwise).
    pub logits: Option<&'a [f32]>,
    /// Non-empty coarse voxels the encoder attended to.
    pub tokens: usize,
    /// Stage timings.
    pub times: StageTimes,
}

/// The chain of one model, loaded once and run frame after frame.
pub struct Engine {
    chain: FlowSsc,
    /// Model-grid labels; empty when the model grid is the dataset grid (the networks then
    /// write straight into `coarse` / `refined`).
    model_coarse: Vec<u8>,
    model_refined: Vec<u8>,
    /// Dataset-grid outputs, reused frame after frame.
    coarse_labels: LabelGrid,
    refined_labels: LabelGrid,
    latent: Vec<f32>,
    /// The decoder's logits, `[Gx][Gy][Gz][classes]`; empty unless [`Engine::keep_logits`].
    logits: Vec<f32>,
}

/// Where the trained weights shipped with the repository live for a preset: `weights/NAME/flowssc-NAME.safetensors`.
pub fn shipped_weights_path(name: &str) -> PathBuf {
    Path::new("weights")
        .join(name)
        .join(format!("flowssc-{name}.safetensors"))
}

/// Where an installed binary's shipped weights live, relative to the binary's folder: the
/// package's layout (`/usr/bin/flowssc`, `/usr/share/flowssc/weights/...`; `deploy/package.sh`).
const INSTALLED_SHARE: &str = "../share/flowssc";

/// The shipped trained weights of `cfg`, if a file exists (under the working directory, beside
/// an installed binary in `../share/flowssc/`, or in the source tree this binary was built
/// from) and fits the config.
pub fn shipped_weights(cfg: &ModelConfig) -> Option<PathBuf> {
    let rel = shipped_weights_path(&cfg.name);
    let installed = std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(|dir| dir.join(INSTALLED_SHARE).join(&rel)));
    let candidates = [rel.clone()]
        .into_iter()
        .chain(installed)
        .chain([Path::new(env!("CARGO_MANIFEST_DIR")).join(&rel)]);
    let path = candidates.into_iter().find(|p| p.is_file())?;
    match WeightFile::open_validated(&path, cfg) {
        Ok(_) => Some(path),
        Err(e) => {
            tracing::warn!(config = %cfg.name, path = %path.display(), "shipped weights do not fit this config, not used: {e}");
            None
        }
    }
}

/// The weights file to use: the given one; else the trained weights shipped for the config
/// (`weights/NAME/`); else deterministic random weights (seed 0) written once to a cache file
/// in this user's private cache directory, so a fresh clone runs with no set-up.
pub fn resolve_weights(cfg: &ModelConfig, weights: Option<&Path>) -> anyhow::Result<PathBuf> {
    if let Some(path) = weights {
        return Ok(path.to_path_buf());
    }
    if let Some(path) = shipped_weights(cfg) {
        tracing::info!(config = %cfg.name, path = %path.display(), "no --weights given: using the shipped trained weights");
        return Ok(path);
    }
    let dir = user_cache_dir().context("the random-weights cache")?;
    let path = dir.join(format!("random-{}-seed0.safetensors", cfg.name));
    if WeightFile::open_validated(&path, cfg).is_err() {
        tracing::warn!(
            config = %cfg.name,
            path = %path.display(),
            "no --weights given and no trained weights shipped for this config: using deterministic random weights (seed 0); outputs are not meaningful"
        );
        let tmp = path.with_extension(format!("tmp{}", std::process::id()));
        write_init_weights(cfg, 0, StoredDtype::F32, &tmp)?;
        std::fs::rename(&tmp, &path)
            .with_context(|| format!("moving weights to {}", path.display()))?;
    }
    Ok(path)
}

impl Engine {
    /// Loads and validates the weights (every problem reported at once) and builds the networks.
    pub fn new(cfg: &ModelConfig, weights: &Path) -> anyhow::Result<Self> {
        let model = LoadedModel::with_config(cfg.clone(), weights)?;
        let chain = FlowSsc::build(&model, Parts::ALL)?;
        let voxels = if chain.grid() == DATASET_GRID {
            0
        } else {
            chain.voxels()
        };
        Ok(Engine {
            model_coarse: vec![0; voxels],
            model_refined: vec![0; voxels],
            coarse_labels: LabelGrid::empty_full(),
            refined_labels: LabelGrid::empty_full(),
            latent: vec![0.0; chain.latent_len()],
            logits: Vec::new(),
            chain,
        })
    }

    /// Whether [`Engine::run`] also returns the refined labels' class logits (the decoder then
    /// skips its fused last-layer kernel; the buffer, voxels x classes f32, is allocated here
    /// once).
    pub fn keep_logits(&mut self, keep: bool) {
        self.logits = if keep {
            vec![0.0; self.chain.voxels() * self.chain.classes()]
        } else {
            Vec::new()
        };
    }

    /// The model config.
    pub fn config(&self) -> &ModelConfig {
        self.chain.config()
    }

    /// Runs one frame: coarse labels, refinement with `steps` sampler steps from the noise of
    /// `(seed, frame_id)`, decoding. The networks allocate nothing once the first frame has
    /// sized their scratch buffers (`shared/model/tests/alloc_tests.rs` counts); the outputs
    /// live in grids reused frame after frame.
    pub fn run(
        &mut self,
        input: CoarseInput<'_>,
        steps: u32,
        seed: u64,
        frame_id: u64,
    ) -> anyhow::Result<FrameOutput<'_>> {
        let grid = self.chain.grid();
        let direct = self.model_coarse.is_empty();
        let t0 = Stamp::now();
        let model_coarse = if direct {
            self.coarse_labels.as_mut_slice()
        } else {
            &mut self.model_coarse[..]
        };
        match input {
            CoarseInput::Image { image, calib } => self.chain.coarse_from_image(
                &image.pixels,
                image.width as usize,
                image.height as usize,
                &calib.p2,
                &calib.tr,
                model_coarse,
            )?,
            CoarseInput::External(labels) => {
                self.chain.coarse_from_prediction(labels, model_coarse)?
            }
        }
        if !direct {
            to_dataset_grid_into(&self.model_coarse, grid, &mut self.coarse_labels)?;
        }
        let t1 = Stamp::now();
        let model_coarse = if direct {
            self.coarse_labels.as_slice()
        } else {
            &self.model_coarse[..]
        };
        let tokens = self.chain.encode(model_coarse)?;
        let t2 = Stamp::now();
        self.chain.sample(steps, seed, frame_id, &mut self.latent)?;
        let t3 = Stamp::now();
        let model_refined = if direct {
            self.refined_labels.as_mut_slice()
        } else {
            &mut self.model_refined[..]
        };
        if self.logits.is_empty() {
            self.chain.decode(&self.latent, model_refined)?;
        } else {
            self.chain
                .decode_logits(&self.latent, model_refined, &mut self.logits)?;
        }
        if !direct {
            to_dataset_grid_into(&self.model_refined, grid, &mut self.refined_labels)?;
        }
        let t4 = Stamp::now();
        let stages = [t0.until(&t1), t1.until(&t2), t2.until(&t3), t3.until(&t4)];
        let pick = |clock: fn(&(f64, f64)) -> f64| StageMs {
            coarse: clock(&stages[0]),
            encode: clock(&stages[1]),
            sample: clock(&stages[2]),
            decode: clock(&stages[3]),
        };
        Ok(FrameOutput {
            coarse: &self.coarse_labels,
            refined: &self.refined_labels,
            logits: (!self.logits.is_empty()).then_some(&self.logits[..]),
            tokens,
            times: StageTimes {
                wall: pick(|s| s.0),
                cpu: pick(|s| s.1),
            },
        })
    }
}
