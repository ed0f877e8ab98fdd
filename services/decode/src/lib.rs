//! The decode stage for `compute = "model"`: refined latent -> VAE decoder -> model-grid labels
//! written straight into the loaned output sample; with `model.out` it also writes
//! `OUT/sequences/SS/predictions/NNNNNN.label` (mapped to the 256 x 256 x 32 dataset grid,
//! exactly as `flowssc infer` does) and prints each frame's stage latencies (the run's
//! summary is the supervisor's `RunReport`).

use std::path::PathBuf;
use std::time::Instant;

use flowssc_kernels::Isa;
use flowssc_model::grid_map;
use flowssc_model::nn::Loader;
use flowssc_model::vae::Decoder;
use flowssc_scene::LabelGrid;
use flowssc_scene::grid::GridDims;
use flowssc_scene::kitti::{KittiRoot, frame_name, sequence_name};
use flowssc_scene::voxel_io::write_label;
use flowssc_supervisor::{ComputeError, PipelineConfig, SetupError, StageCompute};
use flowssc_wire::{DropReason, FrameHeader, LabelsHop, LatentHop, Stage, now_ns};

/// The dataset grid every file format uses (SemanticKITTI 256 x 256 x 32).
pub const DATASET_GRID: [usize; 3] = [256, 256, 32];

/// Model-grid labels at the dataset grid (nearest upsampling when the model is coarser).
pub fn to_dataset_grid(labels: &[u8], grid: [usize; 3]) -> Result<LabelGrid, String> {
    let full = GridDims::FULL;
    let data = if grid == DATASET_GRID {
        labels.to_vec()
    } else {
        let mut out = vec![0u8; full.len()];
        grid_map::upsample_nearest(labels, grid, &mut out, DATASET_GRID)
            .map_err(|e| e.to_string())?;
        out
    };
    LabelGrid::from_vec(full, data).ok_or_else(|| format!("labels for grid {grid:?}: wrong size"))
}

/// The decode stage compute.
pub struct ModelDecode {
    decoder: Box<Decoder>,
    isa: Isa,
    grid: [usize; 3],
    latent_len: usize,
    out: Option<KittiRoot>,
}

impl ModelDecode {
    /// Builds the stage from the pipeline config (loads the weights).
    pub fn new(config: &PipelineConfig) -> Result<Self, SetupError> {
        let (cfg, file) = flowssc_coarse::load_model(&config.model, Stage::Decode)?;
        let loader = Loader::new(&file, cfg.runtime.dtype);
        let decoder = Decoder::new(&cfg, &loader).map_err(|e| SetupError {
            stage: Stage::Decode,
            message: e.to_string(),
        })?;
        Ok(Self {
            decoder: Box::new(decoder),
            isa: Isa::active(),
            grid: cfg.grid.size,
            latent_len: cfg.num_queries() * cfg.triplane.channels,
            out: config
                .model
                .out
                .as_ref()
                .map(|p: &PathBuf| KittiRoot::new(p)),
        })
    }

    fn report(&mut self, header: &FrameHeader, decode_ms: f64, path: &str) {
        let ms = |a: u64, b: u64| b.saturating_sub(a) as f64 / 1e6;
        let mut stage_ms = [0.0; 4];
        for stage in [Stage::Ingest, Stage::Coarse, Stage::Refine] {
            let i = stage.index();
            stage_ms[i] = ms(header.stage_start_ns[i], header.stage_end_ns[i]);
        }
        stage_ms[Stage::Decode.index()] = decode_ms;
        let end_to_end = ms(header.capture_ns, now_ns());
        println!(
            "{}/{}: ingest {:7.1} ms  coarse {:7.1} ms  refine {:7.1} ms  decode {:7.1} ms  end-to-end {:7.1} ms  -> {path}",
            sequence_name(header.scene),
            header.frame_id,
            stage_ms[0],
            stage_ms[1],
            stage_ms[2],
            stage_ms[3],
            end_to_end
        );
    }
}

impl StageCompute for ModelDecode {
    type In = LatentHop;
    type Out = LabelsHop;

    fn output_len(&self, _input: &FrameHeader) -> Result<usize, ComputeError> {
        Ok(self.grid.iter().product())
    }

    fn compute(
        &mut self,
        in_header: &FrameHeader,
        input: &[f32],
        out_header: &mut FrameHeader,
        output: &mut [u8],
    ) -> Result<(), ComputeError> {
        let fail = |message: String| {
            ComputeError::new(
                in_header.frame_id,
                DropReason::Compute,
                format!(
                    "scene {} frame {}: {message}",
                    in_header.scene, in_header.frame_id
                ),
            )
        };
        if input.len() != self.latent_len {
            return Err(fail(format!(
                "{} latent values, expected {}",
                input.len(),
                self.latent_len
            )));
        }
        let t0 = Instant::now();
        self.decoder
            .forward(self.isa, input, output)
            .map_err(|e| fail(e.to_string()))?;
        out_header.set_shape(&self.grid);
        let mut written = String::from("(not written)");
        if let Some(out) = &self.out {
            let frame = u32::try_from(in_header.frame_id)
                .map_err(|_| fail("frame id exceeds u32".into()))?;
            let path = out.prediction_path(&sequence_name(in_header.scene), &frame_name(frame));
            let grid = to_dataset_grid(output, self.grid).map_err(fail)?;
            write_label(&path, &grid).map_err(|e| fail(e.to_string()))?;
            written = path.display().to_string();
        }
        let decode_ms = t0.elapsed().as_secs_f64() * 1e3;
        self.report(in_header, decode_ms, &written);
        Ok(())
    }
}
