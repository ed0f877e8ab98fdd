//! The refine stage for `compute = "model"`: model-grid coarse labels -> VAE encoder -> Shortcut
//! DiT (`model.steps` steps from the noise of `(model.seed, frame_id)`) -> refined latent
//! `[num_queries, channels]`, written straight into the loaned sample.

use flowssc_model::{FlowSsc, Parts};
use flowssc_stage::{ComputeError, PipelineConfig, SetupError, StageCompute};
use flowssc_wire::{CoarseHop, DropReason, FrameHeader, LatentHop, MODEL_ID_LEN, Stage};

/// The refine stage compute: the refine step of [`FlowSsc`].
pub struct ModelRefine {
    chain: Box<FlowSsc>,
    steps: u32,
    seed: u64,
}

impl ModelRefine {
    /// Builds the stage from the pipeline config (loads the weights).
    pub fn new(config: &PipelineConfig) -> Result<Self, SetupError> {
        let m = &config.model;
        let chain = FlowSsc::load(
            &m.config,
            m.dtype.as_deref(),
            m.weights.as_deref(),
            Parts::REFINE,
        )
        .map_err(|e| SetupError::new(Stage::Refine, e))?;
        let steps = match m.steps {
            0 => chain.config().sampler.default_steps,
            n => n,
        };
        Ok(Self {
            chain: Box::new(chain),
            steps,
            seed: m.seed,
        })
    }
}

impl StageCompute for ModelRefine {
    type In = CoarseHop;
    type Out = LatentHop;

    fn input_model_id(&self) -> Option<[u8; MODEL_ID_LEN]> {
        Some(self.chain.id())
    }

    fn output_len(&self, _input: &FrameHeader) -> Result<usize, ComputeError> {
        Ok(self.chain.latent_len())
    }

    fn compute(
        &mut self,
        in_header: &FrameHeader,
        input: &[u8],
        out_header: &mut FrameHeader,
        output: &mut [f32],
    ) -> Result<(), ComputeError> {
        self.chain
            .refine(input, self.steps, self.seed, in_header.frame_id, output)
            .map_err(|e| ComputeError::of_frame(in_header, DropReason::Compute, e))?;
        out_header.set_shape(&self.chain.latent_shape());
        out_header.model_id = self.chain.id();
        Ok(())
    }
}
