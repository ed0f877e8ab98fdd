//! The refine stage for `compute = "model"`: model-grid coarse labels -> VAE encoder -> Shortcut
//! DiT (`model.steps` steps from the noise of `(model.seed, frame_id)`) -> refined latent
//! `[num_queries, channels]`, written straight into the loaned sample.

use flowssc_kernels::Isa;
use flowssc_model::LoadedModel;
use flowssc_model::nn::Loader;
use flowssc_model::refiner::Refiner;
use flowssc_stage::{ComputeError, PipelineConfig, SetupError, StageCompute};
use flowssc_wire::{CoarseHop, DropReason, FrameHeader, LatentHop, MODEL_ID_LEN, Stage};

/// The refine stage compute.
pub struct ModelRefine {
    refiner: Box<Refiner>,
    isa: Isa,
    voxels: usize,
    shape: [usize; 2],
    steps: u32,
    seed: u64,
    model_id: [u8; MODEL_ID_LEN],
}

impl ModelRefine {
    /// Builds the stage from the pipeline config (loads the weights).
    pub fn new(config: &PipelineConfig) -> Result<Self, SetupError> {
        let m = &config.model;
        let LoadedModel { cfg, file, id } =
            LoadedModel::load(&m.config, m.dtype.as_deref(), m.weights.as_deref())
                .map_err(|e| SetupError::new(Stage::Refine, e))?;
        let loader = Loader::new(&file, cfg.runtime_dtype());
        let refiner = Refiner::new(&cfg, &loader).map_err(|e| SetupError {
            stage: Stage::Refine,
            message: e.to_string(),
        })?;
        let steps = match config.model.steps {
            0 => cfg.sampler.default_steps,
            n => n,
        };
        Ok(Self {
            refiner: Box::new(refiner),
            isa: Isa::active(),
            voxels: cfg.num_voxels(),
            shape: [cfg.num_queries(), cfg.triplane.channels],
            steps,
            seed: config.model.seed,
            model_id: id,
        })
    }
}

impl StageCompute for ModelRefine {
    type In = CoarseHop;
    type Out = LatentHop;

    fn output_len(&self, _input: &FrameHeader) -> Result<usize, ComputeError> {
        Ok(self.shape[0] * self.shape[1])
    }

    fn compute(
        &mut self,
        in_header: &FrameHeader,
        input: &[u8],
        out_header: &mut FrameHeader,
        output: &mut [f32],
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
        if input.len() != self.voxels {
            return Err(fail(format!(
                "{} coarse labels, expected {}",
                input.len(),
                self.voxels
            )));
        }
        self.refiner
            .refine(
                self.isa,
                input,
                self.steps,
                self.seed,
                in_header.frame_id,
                output,
            )
            .map_err(|e| fail(e.to_string()))?;
        out_header.set_shape(&self.shape);
        out_header.model_id = self.model_id;
        Ok(())
    }
}
