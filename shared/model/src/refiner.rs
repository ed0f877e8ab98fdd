//! The refinement stage: coarse labels -> VAE encoder -> coarse canvas -> Shortcut DiT from seeded
//! noise -> refined latent (spec sections 2, 5, 6).

use flowssc_kernels::Isa;

use crate::ModelConfig;
use crate::canvas;
use crate::dit::Dit;
use crate::nn::{ForwardError, Loader};
use crate::noise::NoiseStream;
use crate::sampler;
use crate::vae::Encoder;

/// What one refinement produced besides the latent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RefineStats {
    /// Non-empty voxels of the coarse grid (encoder tokens).
    pub tokens: usize,
    /// Sampler steps run.
    pub steps: u32,
}

/// Encoder + DiT + sampler with their scratch canvases.
pub struct Refiner {
    triplane: [usize; 3],
    channels: usize,
    max_log2_steps: u32,
    encoder: Encoder,
    dit: Dit,
    coarse_latent: Vec<f32>,
    cond: Vec<f32>,
    x: Vec<f32>,
    velocity: Vec<f32>,
}

impl Refiner {
    /// Builds the refiner from `vae.encoder.*`, `vae.latent_*` and `dit.*`.
    pub fn new(cfg: &ModelConfig, weights: &Loader<'_>) -> Result<Self, ForwardError> {
        let [sh, sw] = cfg.canvas();
        let cells = sh * sw * cfg.triplane.channels;
        Ok(Refiner {
            triplane: cfg.triplane.size,
            channels: cfg.triplane.channels,
            max_log2_steps: cfg.sampler.max_log2_steps,
            encoder: Encoder::new(cfg, weights)?,
            dit: Dit::new(cfg, weights)?,
            coarse_latent: vec![0.0; cfg.num_queries() * cfg.triplane.channels],
            cond: vec![0.0; cells],
            x: vec![0.0; cells],
            velocity: vec![0.0; cells],
        })
    }

    /// The coarse latent of the last [`Refiner::refine`] call (`[Nq, C]`, normalised).
    pub fn coarse_latent(&self) -> &[f32] {
        &self.coarse_latent
    }

    /// Refines the coarse labels (`[Gx][Gy][Gz]`) into the normalised latent `z` (`[Nq, C]`),
    /// starting from the noise of `(seed, frame_id)` and running `steps` sampler steps:
    /// [`Refiner::encode`] then [`Refiner::sample`].
    #[allow(clippy::too_many_arguments)]
    pub fn refine(
        &mut self,
        isa: Isa,
        coarse_labels: &[u8],
        steps: u32,
        seed: u64,
        frame_id: u64,
        z: &mut [f32],
    ) -> Result<RefineStats, ForwardError> {
        sampler::check_steps(steps, self.max_log2_steps)?;
        self.check_latent(z)?;
        let tokens = self.encode(isa, coarse_labels)?;
        self.sample(isa, steps, seed, frame_id, z)?;
        Ok(RefineStats { tokens, steps })
    }

    /// The VAE encoder alone: the coarse latent (and canvas) of `coarse_labels`, kept for the
    /// next [`Refiner::sample`]. Returns the number of encoder tokens.
    pub fn encode(&mut self, isa: Isa, coarse_labels: &[u8]) -> Result<usize, ForwardError> {
        let tokens = self
            .encoder
            .forward(isa, coarse_labels, &mut self.coarse_latent)?;
        canvas::compose(
            self.triplane,
            self.channels,
            &self.coarse_latent,
            &mut self.cond,
        );
        Ok(tokens)
    }

    /// The sampler alone, conditioned on the last [`Refiner::encode`]: `steps` DiT steps from
    /// the noise of `(seed, frame_id)`, the refined latent written to `z` (`[Nq, C]`).
    pub fn sample(
        &mut self,
        isa: Isa,
        steps: u32,
        seed: u64,
        frame_id: u64,
        z: &mut [f32],
    ) -> Result<(), ForwardError> {
        sampler::check_steps(steps, self.max_log2_steps)?;
        self.check_latent(z)?;
        NoiseStream::new(seed, frame_id).fill_normal(&mut self.x);
        sampler::sample(
            &mut self.dit,
            isa,
            self.triplane,
            self.channels,
            &self.cond,
            steps,
            self.max_log2_steps,
            &mut self.x,
            &mut self.velocity,
        )?;
        canvas::decompose(self.triplane, self.channels, &self.x, z);
        Ok(())
    }

    fn check_latent(&self, z: &[f32]) -> Result<(), ForwardError> {
        if z.len() != self.coarse_latent.len() {
            return Err(ForwardError::Input {
                what: "refined latent",
                expected: format!("{} values", self.coarse_latent.len()),
                found: z.len().to_string(),
            });
        }
        Ok(())
    }

    /// The refined canvas of the last call (`[H + D, W + D, C]`).
    pub fn refined_canvas(&self) -> &[f32] {
        &self.x
    }

    /// The coarse canvas of the last call.
    pub fn coarse_canvas(&self) -> &[f32] {
        &self.cond
    }

    /// The DiT alone (for parity tests and benchmarks).
    pub fn dit_mut(&mut self) -> &mut Dit {
        &mut self.dit
    }
}
