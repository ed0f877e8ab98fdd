//! [`FlowSsc`]: the FlowSSC chain written once. A frame's coarse labels (from the camera image
//! through the built-in predictor, or another method's prediction mapped to the model grid),
//! the refiner (VAE encoder, then the Shortcut sampler from the noise of `(seed, frame_id)`)
//! and the VAE decoder. The single-process `flowssc infer` builds every part and runs them back
//! to back; each pipeline stage builds only its own part ([`Parts`]) and calls the same method,
//! so both produce the same bits.

use flowssc_kernels::Isa;
use flowssc_scene::LabelGrid;
use flowssc_scene::grid_map::{self, GridMapError};

use crate::coarse::CoarsePredictor;
use crate::loaded::{LoadError, LoadedModel};
use crate::nn::{ForwardError, Loader};
use crate::refiner::Refiner;
use crate::vae::Decoder;
use crate::{ModelConfig, ModelId};

/// Which networks a [`FlowSsc`] builds (a stage builds only its own).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Parts {
    /// The built-in coarse predictor (not needed for another method's prediction).
    pub coarse: bool,
    /// The VAE encoder, DiT and sampler.
    pub refine: bool,
    /// The VAE decoder.
    pub decode: bool,
}

impl Parts {
    /// Every network (the single-process chain).
    pub const ALL: Parts = Parts {
        coarse: true,
        refine: true,
        decode: true,
    };
    /// The coarse predictor alone (the coarse stage).
    pub const COARSE: Parts = Parts {
        coarse: true,
        refine: false,
        decode: false,
    };
    /// No network: another method's predictions mapped to the model grid (the coarse stage
    /// with `model.coarse-from`).
    pub const NONE: Parts = Parts {
        coarse: false,
        refine: false,
        decode: false,
    };
    /// The refiner alone (the refine stage).
    pub const REFINE: Parts = Parts {
        coarse: false,
        refine: true,
        decode: false,
    };
    /// The decoder alone (the decode stage).
    pub const DECODE: Parts = Parts {
        coarse: false,
        refine: false,
        decode: true,
    };
}

/// A step of the chain failed.
#[derive(Debug, thiserror::Error)]
pub enum ChainError {
    /// The network this step needs was not built ([`Parts`]): a programming error of the caller.
    #[error("the {0} network was not built for this chain")]
    NotBuilt(&'static str),
    /// A network rejected its input or failed (names the layer or input).
    #[error(transparent)]
    Forward(#[from] ForwardError),
    /// A prediction's grid does not map onto the model grid.
    #[error(transparent)]
    Grid(#[from] GridMapError),
}

impl ChainError {
    /// The camera image disagrees with its declared size (or the size overflows).
    pub fn is_image_size(&self) -> bool {
        matches!(
            self,
            ChainError::Forward(ForwardError::Input { what: "image", .. })
        )
    }
}

/// Building a [`FlowSsc`] failed.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// The config or weights could not be loaded.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// A network could not be built from the weights (names the tensor).
    #[error(transparent)]
    Network(#[from] ForwardError),
}

/// The FlowSSC chain of one model: config, identity, the networks of its [`Parts`] and the
/// kernel path they run on.
pub struct FlowSsc {
    cfg: ModelConfig,
    id: ModelId,
    isa: Isa,
    coarse: Option<Box<CoarsePredictor>>,
    refiner: Option<Box<Refiner>>,
    decoder: Option<Box<Decoder>>,
}

impl FlowSsc {
    /// Loads the config (`config`: a preset or TOML file, `dtype` applied when given) and the
    /// validated `weights`, and builds the networks of `parts`.
    pub fn load(
        config: &str,
        dtype: Option<&str>,
        weights: Option<&std::path::Path>,
        parts: Parts,
    ) -> Result<Self, BuildError> {
        let model = LoadedModel::load(config, dtype, weights)?;
        Ok(Self::build(&model, parts)?)
    }

    /// Builds the networks of `parts` from an already loaded model.
    pub fn build(model: &LoadedModel, parts: Parts) -> Result<Self, ForwardError> {
        let cfg = &model.cfg;
        let loader = Loader::new(&model.file, cfg.runtime_dtype());
        let coarse = match parts.coarse {
            true => Some(Box::new(CoarsePredictor::new(cfg, &loader)?)),
            false => None,
        };
        let refiner = match parts.refine {
            true => Some(Box::new(Refiner::new(cfg, &loader)?)),
            false => None,
        };
        let decoder = match parts.decode {
            true => Some(Box::new(Decoder::new(cfg, &loader)?)),
            false => None,
        };
        Ok(Self {
            cfg: cfg.clone(),
            id: model.id,
            isa: Isa::active(),
            coarse,
            refiner,
            decoder,
        })
    }

    /// The model config.
    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    /// The model identity (every header this chain writes carries it).
    pub fn id(&self) -> ModelId {
        self.id
    }

    /// The model grid `[Gx, Gy, Gz]`.
    pub fn grid(&self) -> [usize; 3] {
        self.cfg.grid.size
    }

    /// Voxels of the model grid (the coarse and refined label counts).
    pub fn voxels(&self) -> usize {
        self.cfg.num_voxels()
    }

    /// The latent's shape `[queries, channels]`.
    pub fn latent_shape(&self) -> [usize; 2] {
        [self.cfg.num_queries(), self.cfg.triplane.channels]
    }

    /// Values of one latent.
    pub fn latent_len(&self) -> usize {
        self.cfg.num_queries() * self.cfg.triplane.channels
    }

    /// Classes the decoder scores (0 when the decoder was not built).
    pub fn classes(&self) -> usize {
        self.decoder.as_ref().map_or(0, |d| d.classes())
    }

    /// Coarse labels (model grid, into `labels`) from a u8 RGB frame `[height][width][3]` with
    /// its calibration (`p2` of the original image, `tr` velodyne -> camera).
    #[allow(clippy::too_many_arguments)]
    pub fn coarse_from_image(
        &mut self,
        rgb: &[u8],
        width: usize,
        height: usize,
        p2: &[[f64; 4]; 3],
        tr: &[[f64; 4]; 3],
        labels: &mut [u8],
    ) -> Result<(), ChainError> {
        let net = self.coarse.as_mut().ok_or(ChainError::NotBuilt("coarse"))?;
        net.forward(self.isa, rgb, width, height, p2, tr, labels)?;
        Ok(())
    }

    /// Coarse labels (model grid, into `labels`) from another method's prediction at any grid
    /// that maps onto the model grid (the "universal" input).
    pub fn coarse_from_prediction(
        &self,
        prediction: &LabelGrid,
        labels: &mut [u8],
    ) -> Result<(), ChainError> {
        grid_map::to_model_grid(prediction, self.grid(), labels)?;
        Ok(())
    }

    /// The VAE encoder of the refiner on model-grid coarse labels (kept for the next
    /// [`FlowSsc::sample`]); returns the encoder's token count.
    pub fn encode(&mut self, coarse: &[u8]) -> Result<usize, ChainError> {
        let refiner = self
            .refiner
            .as_mut()
            .ok_or(ChainError::NotBuilt("refiner"))?;
        Ok(refiner.encode(self.isa, coarse)?)
    }

    /// The Shortcut sampler, conditioned on the last [`FlowSsc::encode`]: `steps` DiT steps from
    /// the noise of `(seed, frame_id)`, the refined latent into `latent`.
    pub fn sample(
        &mut self,
        steps: u32,
        seed: u64,
        frame_id: u64,
        latent: &mut [f32],
    ) -> Result<(), ChainError> {
        let refiner = self
            .refiner
            .as_mut()
            .ok_or(ChainError::NotBuilt("refiner"))?;
        Ok(refiner.sample(self.isa, steps, seed, frame_id, latent)?)
    }

    /// [`FlowSsc::encode`] then [`FlowSsc::sample`] (the refine stage); returns the token count.
    pub fn refine(
        &mut self,
        coarse: &[u8],
        steps: u32,
        seed: u64,
        frame_id: u64,
        latent: &mut [f32],
    ) -> Result<usize, ChainError> {
        let refiner = self
            .refiner
            .as_mut()
            .ok_or(ChainError::NotBuilt("refiner"))?;
        Ok(refiner
            .refine(self.isa, coarse, steps, seed, frame_id, latent)?
            .tokens)
    }

    /// The VAE decoder: refined latent -> model-grid labels.
    pub fn decode(&mut self, latent: &[f32], labels: &mut [u8]) -> Result<(), ChainError> {
        let decoder = self
            .decoder
            .as_mut()
            .ok_or(ChainError::NotBuilt("decoder"))?;
        Ok(decoder.forward(self.isa, latent, labels)?)
    }

    /// [`FlowSsc::decode`] that also keeps the class logits `[Gx][Gy][Gz][classes]` (the
    /// decoder then skips its fused last-layer kernel).
    pub fn decode_logits(
        &mut self,
        latent: &[f32],
        labels: &mut [u8],
        logits: &mut [f32],
    ) -> Result<(), ChainError> {
        let decoder = self
            .decoder
            .as_mut()
            .ok_or(ChainError::NotBuilt("decoder"))?;
        Ok(decoder.forward_logits(self.isa, latent, labels, logits)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::StoredDtype;
    use crate::init::write_init_weights;

    fn tiny_weights(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("flowssc-chain-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("w.safetensors");
        let tiny = ModelConfig::load("tiny").unwrap();
        write_init_weights(&tiny, 3, StoredDtype::F32, &path).unwrap();
        path
    }

    #[test]
    fn stage_parts_chained_equal_the_whole_chain() {
        let path = tiny_weights("parts");
        let load = |parts| FlowSsc::load("tiny", Some("f32"), Some(&path), parts).unwrap();
        let mut all = load(Parts::ALL);
        let (mut coarse, mut refine, mut decode) = (
            load(Parts::COARSE),
            load(Parts::REFINE),
            load(Parts::DECODE),
        );
        let [w, h] = [96usize, 32];
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 31 % 251) as u8).collect();
        let p2 = [
            [70.0, 0.0, 48.0, 0.0],
            [0.0, 70.0, 16.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ];
        let tr = [
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
        ];
        let n = all.voxels();
        let (mut c1, mut c2) = (vec![0u8; n], vec![0u8; n]);
        let (mut z1, mut z2) = (vec![0f32; all.latent_len()], vec![0f32; all.latent_len()]);
        let (mut l1, mut l2) = (vec![0u8; n], vec![0u8; n]);
        all.coarse_from_image(&rgb, w, h, &p2, &tr, &mut c1)
            .unwrap();
        all.encode(&c1).unwrap();
        all.sample(1, 7, 4, &mut z1).unwrap();
        all.decode(&z1, &mut l1).unwrap();
        coarse
            .coarse_from_image(&rgb, w, h, &p2, &tr, &mut c2)
            .unwrap();
        refine.refine(&c2, 1, 7, 4, &mut z2).unwrap();
        decode.decode(&z2, &mut l2).unwrap();
        assert_eq!((c1, z1, l1), (c2, z2, l2));
        assert_eq!(all.id(), decode.id());
    }

    #[test]
    fn a_missing_part_and_a_lying_image_size_are_errors_not_panics() {
        let path = tiny_weights("errors");
        let mut decode = FlowSsc::load("tiny", None, Some(&path), Parts::DECODE).unwrap();
        let mut labels = vec![0u8; decode.voxels()];
        let err = decode
            .coarse_from_image(&[0; 3], 1, 1, &[[0.0; 4]; 3], &[[0.0; 4]; 3], &mut labels)
            .unwrap_err();
        assert!(matches!(err, ChainError::NotBuilt("coarse")), "{err}");
        let mut coarse = FlowSsc::load("tiny", None, Some(&path), Parts::COARSE).unwrap();
        let err = coarse
            .coarse_from_image(
                &[0; 3],
                usize::MAX,
                3,
                &[[0.0; 4]; 3],
                &[[0.0; 4]; 3],
                &mut labels,
            )
            .unwrap_err();
        assert!(err.is_image_size(), "{err}");
        let err = decode.decode(&[0.0; 3], &mut labels).unwrap_err();
        assert!(err.to_string().contains("latent"), "{err}");
    }
}
