//! The single-process FlowSSC engine: one frame in (camera image + calibration, or another
//! method's coarse prediction), refined labels out, with per-stage timings. `flowssc infer` runs
//! it over a dataset; the multi-process pipeline must produce the same bits.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use flowssc_kernels::Isa;
use flowssc_model::coarse::CoarsePredictor;
use flowssc_model::grid_map;
use flowssc_model::init::write_init_weights;
use flowssc_model::nn::Loader;
use flowssc_model::refiner::Refiner;
use flowssc_model::vae::Decoder;
use flowssc_model::{ModelConfig, StoredDtype, WeightFile};
use flowssc_scene::grid::GridDims;
use flowssc_scene::image_io::RgbImage;
use flowssc_scene::{Calib, LabelGrid};

/// The dataset grid every file format uses (SemanticKITTI 256 x 256 x 32).
pub const DATASET_GRID: [usize; 3] = [256, 256, 32];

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

/// Wall-clock milliseconds of each stage of one frame.
#[derive(Debug, Clone, Copy, Default)]
pub struct StageTimes {
    /// Coarse prediction (or mapping an external prediction to the model grid).
    pub coarse_ms: f64,
    /// VAE encoder + DiT sampling.
    pub refine_ms: f64,
    /// VAE decoder (+ mapping to the dataset grid).
    pub decode_ms: f64,
}

/// One frame's outputs.
pub struct FrameOutput {
    /// Coarse labels at the dataset grid.
    pub coarse: LabelGrid,
    /// Refined labels at the dataset grid.
    pub refined: LabelGrid,
    /// Non-empty coarse voxels the encoder attended to.
    pub tokens: usize,
    /// Stage timings.
    pub times: StageTimes,
}

/// The three networks of one model, loaded once and run frame after frame.
pub struct Engine {
    cfg: ModelConfig,
    isa: Isa,
    coarse: CoarsePredictor,
    refiner: Refiner,
    decoder: Decoder,
    model_coarse: Vec<u8>,
    model_refined: Vec<u8>,
    latent: Vec<f32>,
}

/// The weights file to use: the given one, or deterministic random weights (seed 0) written
/// once to a cache file next to the binary's temp dir, so a fresh clone runs with no set-up.
pub fn resolve_weights(cfg: &ModelConfig, weights: Option<&Path>) -> anyhow::Result<PathBuf> {
    if let Some(path) = weights {
        return Ok(path.to_path_buf());
    }
    let path = std::env::temp_dir().join(format!("flowssc-random-{}-seed0.safetensors", cfg.name));
    if WeightFile::open_validated(&path, cfg).is_err() {
        tracing::warn!(
            config = %cfg.name,
            path = %path.display(),
            "no --weights given: using deterministic random weights (seed 0); outputs are not meaningful until trained weights exist"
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
        let file = WeightFile::open_validated(weights, cfg)?;
        let loader = Loader::new(&file, cfg.runtime.dtype);
        let voxels = cfg.num_voxels();
        Ok(Engine {
            cfg: cfg.clone(),
            isa: Isa::active(),
            coarse: CoarsePredictor::new(cfg, &loader)?,
            refiner: Refiner::new(cfg, &loader)?,
            decoder: Decoder::new(cfg, &loader)?,
            model_coarse: vec![0; voxels],
            model_refined: vec![0; voxels],
            latent: vec![0.0; cfg.num_queries() * cfg.triplane.channels],
        })
    }

    /// The model config.
    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    /// Runs one frame: coarse labels, refinement with `steps` sampler steps from the noise of
    /// `(seed, frame_id)`, decoding.
    pub fn run(
        &mut self,
        input: CoarseInput<'_>,
        steps: u32,
        seed: u64,
        frame_id: u64,
    ) -> anyhow::Result<FrameOutput> {
        let grid = self.cfg.grid.size;
        let t0 = Instant::now();
        match input {
            CoarseInput::Image { image, calib } => {
                self.coarse.forward(
                    self.isa,
                    &image.pixels,
                    image.width as usize,
                    image.height as usize,
                    &calib.p2,
                    &calib.tr,
                    &mut self.model_coarse,
                )?;
            }
            CoarseInput::External(labels) => {
                to_model_grid(labels, grid, &mut self.model_coarse)?;
            }
        }
        let coarse = to_dataset_grid(&self.model_coarse, grid)?;
        let t1 = Instant::now();
        let stats = self.refiner.refine(
            self.isa,
            &self.model_coarse,
            steps,
            seed,
            frame_id,
            &mut self.latent,
        )?;
        let t2 = Instant::now();
        self.decoder
            .forward(self.isa, &self.latent, &mut self.model_refined)?;
        let refined = to_dataset_grid(&self.model_refined, grid)?;
        let t3 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        Ok(FrameOutput {
            coarse,
            refined,
            tokens: stats.tokens,
            times: StageTimes {
                coarse_ms: ms(t0, t1),
                refine_ms: ms(t1, t2),
                decode_ms: ms(t2, t3),
            },
        })
    }
}

/// Maps a dataset-grid prediction onto the model grid (identity when they are equal).
pub fn to_model_grid(labels: &LabelGrid, grid: [usize; 3], out: &mut [u8]) -> anyhow::Result<()> {
    let d = labels.dims();
    let dims = [d.nx, d.ny, d.nz];
    if dims == grid {
        out.copy_from_slice(labels.as_slice());
        return Ok(());
    }
    grid_map::downsample(labels.as_slice(), dims, out, grid)?;
    Ok(())
}

/// Maps model-grid labels to the dataset grid (nearest upsampling when the model is coarser).
pub fn to_dataset_grid(labels: &[u8], grid: [usize; 3]) -> anyhow::Result<LabelGrid> {
    let full = GridDims::FULL;
    if grid == DATASET_GRID {
        return LabelGrid::from_vec(full, labels.to_vec()).context("label grid size");
    }
    let mut out = vec![0u8; full.len()];
    grid_map::upsample_nearest(labels, grid, &mut out, DATASET_GRID)?;
    match LabelGrid::from_vec(full, out) {
        Some(grid) => Ok(grid),
        None => bail!("label grid size"),
    }
}
