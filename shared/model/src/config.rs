//! Model configuration: the TOML files under `config/models/` (presets `tiny`, `edge`, `paper`).
//!
//! Every field is described in `docs/model-spec.md`. Parsing is strict (`deny_unknown_fields`,
//! kebab-case keys); [`ModelConfig::validate`] checks every cross-field rule and reports all
//! violations at once.

use std::path::Path;

use flowssc_kernels::Isa;
use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

/// Names of the presets shipped in `config/models/`, embedded in the binary.
pub const PRESETS: [&str; 3] = ["tiny", "edge", "paper"];

const TINY_TOML: &str = include_str!("../../../config/models/tiny.toml");
const EDGE_TOML: &str = include_str!("../../../config/models/edge.toml");
const PAPER_TOML: &str = include_str!("../../../config/models/paper.toml");

/// A complete FlowSSC model configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ModelConfig {
    /// Name of the config (the preset name for shipped configs).
    pub name: String,
    /// Runtime choices that do not change the weights.
    pub runtime: RuntimeConfig,
    /// Output label grid.
    pub grid: GridConfig,
    /// Triplane latent.
    pub triplane: TriplaneConfig,
    /// VecSet VAE.
    pub vae: VaeConfig,
    /// Built-in coarse predictor.
    pub coarse: CoarseConfig,
    /// Triplane DiT refiner.
    pub dit: DitConfig,
    /// Shortcut sampler.
    pub sampler: SamplerConfig,
    /// Random-initialisation knobs (`flowssc init-weights`).
    pub init: InitConfig,
}

/// Element type used for weights and activations at run time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RuntimeDtype {
    /// 32-bit float.
    F32,
    /// bfloat16 weights (f32 accumulation).
    Bf16,
}

impl RuntimeDtype {
    /// The name as configs and `--dtype` spell it.
    pub fn name(self) -> &'static str {
        match self {
            RuntimeDtype::F32 => "f32",
            RuntimeDtype::Bf16 => "bf16",
        }
    }
}

/// The runtime dtype a config or `--dtype` asks for: a fixed one, or `auto`, the faster one
/// on the CPU at hand for the same weight file ([`DtypeChoice::resolve`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DtypeChoice {
    /// bf16 where the CPU has native bf16 dot products (`avx512_bf16`), f32 everywhere else.
    Auto,
    /// Always f32.
    F32,
    /// Always bf16 weights (widened in software where the CPU lacks bf16 instructions).
    Bf16,
}

/// A dtype name that is not one of `auto`, `f32`, `bf16`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("expected auto, f32 or bf16, found `{0}`")]
pub struct UnknownDtype(pub String);

impl DtypeChoice {
    /// The dtype to run on a CPU whose kernels take dispatch path `isa`.
    ///
    /// `auto` picks bf16 only with `avx512_bf16`: without it every bf16 kernel widens its
    /// operands in software and runs at a quarter to a half of the f32 path (measured on an
    /// AVX2-only EPYC: an edge frame 827 ms in bf16, 439 ms in f32).
    pub fn resolve(self, isa: Isa) -> RuntimeDtype {
        match self {
            DtypeChoice::F32 => RuntimeDtype::F32,
            DtypeChoice::Bf16 => RuntimeDtype::Bf16,
            DtypeChoice::Auto if isa == Isa::Avx512Bf16 => RuntimeDtype::Bf16,
            DtypeChoice::Auto => RuntimeDtype::F32,
        }
    }

    /// Parses `auto`, `f32` or `bf16` (the `--dtype` values).
    pub fn parse(name: &str) -> Result<Self, UnknownDtype> {
        match name {
            "auto" => Ok(DtypeChoice::Auto),
            "f32" => Ok(DtypeChoice::F32),
            "bf16" => Ok(DtypeChoice::Bf16),
            other => Err(UnknownDtype(other.to_owned())),
        }
    }

    /// The name as configs and `--dtype` spell it.
    pub fn name(self) -> &'static str {
        match self {
            DtypeChoice::Auto => "auto",
            DtypeChoice::F32 => "f32",
            DtypeChoice::Bf16 => "bf16",
        }
    }
}

impl From<RuntimeDtype> for DtypeChoice {
    fn from(dtype: RuntimeDtype) -> Self {
        match dtype {
            RuntimeDtype::F32 => DtypeChoice::F32,
            RuntimeDtype::Bf16 => DtypeChoice::Bf16,
        }
    }
}

/// Runtime choices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct RuntimeConfig {
    /// Runtime element type (`auto`, `f32`, `bf16`); the weight file may store any of f32,
    /// bf16, f16.
    pub dtype: DtypeChoice,
}

/// The output voxel grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct GridConfig {
    /// Voxels along x, y, z (SemanticKITTI: 256, 256, 32).
    pub size: [usize; 3],
    /// Number of semantic classes including empty (20).
    pub classes: usize,
    /// Lower corner of the scene in metres (LiDAR frame).
    pub extent_min: [f64; 3],
    /// Upper corner of the scene in metres (LiDAR frame).
    pub extent_max: [f64; 3],
}

/// The triplane latent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct TriplaneConfig {
    /// Resolution H, W, D along x, y, z.
    pub size: [usize; 3],
    /// Latent channels C.
    pub channels: usize,
}

/// The VecSet VAE.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct VaeConfig {
    /// Cross-attention encoder.
    pub encoder: EncoderConfig,
    /// Triplane decoder.
    pub decoder: DecoderConfig,
}

/// Which voxel tokens a triplane query attends to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AttentionMode {
    /// Every query sees every token (the paper).
    Global,
    /// Each query sees the tokens of its projected column or band.
    Local,
}

/// VAE encoder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct EncoderConfig {
    /// Token / query width E.
    pub dim: usize,
    /// Attention heads.
    pub heads: usize,
    /// PointEmbed frequencies per axis.
    pub point_freqs: usize,
    /// 2D Fourier frequencies per axis of the triplane queries.
    pub plane_freqs: usize,
    /// GEGLU hidden width as a multiple of `dim`.
    pub ff_mult: usize,
    /// Global or local-window attention.
    pub attention: AttentionMode,
    /// Local window radius in triplane cells (0 = own cell only).
    pub local_radius: usize,
    /// Non-empty voxels assumed for FLOP estimates.
    pub expected_tokens: usize,
}

/// VAE decoder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct DecoderConfig {
    /// Grid at which the triplane is sampled (before upsampling).
    pub sample_size: [usize; 3],
    /// Hidden widths of the point MLP.
    pub mlp: Vec<usize>,
    /// Output channels of the 3x3x3 convs at sample resolution.
    pub convs: Vec<usize>,
    /// Output channels of the 2x transposed-conv upsamplers (log2(grid/sample) of them).
    pub ups: Vec<usize>,
}

/// How voxel centres are projected into the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Projection {
    /// Full `P2 * Tr` projection.
    Exact,
    /// MonoScene's `vox2pix` (intrinsics only, P2's translation ignored).
    Monoscene,
}

/// Coarse predictor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct CoarseConfig {
    /// Network input size [height, width] after box-downsampling.
    pub image: [usize; 2],
    /// Box-downsampling factor applied to the cropped camera frame.
    pub downsample: usize,
    /// Channels of the backbone levels (strides 2, 4, 8, ...).
    pub backbone: Vec<usize>,
    /// Residual blocks per level.
    pub blocks: usize,
    /// Channels of the lifted 3D features.
    pub lift_dim: usize,
    /// FLoSP lift grid along x, y, z.
    pub lift_grid: [usize; 3],
    /// 3D encoder-decoder channels [full, half resolution].
    pub unet: [usize; 2],
    /// Projection model.
    pub projection: Projection,
}

/// Triplane DiT.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct DitConfig {
    /// Hidden width Dm.
    pub dim: usize,
    /// Number of adaLN-Zero blocks.
    pub depth: usize,
    /// Attention heads.
    pub heads: usize,
    /// Patch size p.
    pub patch: usize,
    /// MLP hidden width as a multiple of `dim`.
    pub mlp_ratio: usize,
    /// Width of the sinusoidal frequency embedding of t and d.
    pub freq_dim: usize,
}

/// Shortcut sampler.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SamplerConfig {
    /// log2 of the finest step count M (7: M = 128).
    pub max_log2_steps: u32,
    /// Steps used when the caller does not choose.
    pub default_steps: u32,
}

/// Random-initialisation knobs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct InitConfig {
    /// Added to the class-0 bias of both label heads so random models predict mostly empty.
    pub empty_bias: f32,
}

impl ModelConfig {
    /// Parses TOML text; `origin` names the source in error messages.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let config: ModelConfig = toml::from_str(text).map_err(|err| ConfigError::Parse {
            origin: origin.to_owned(),
            message: err.to_string(),
        })?;
        config.validate().map_err(|problems| ConfigError::Invalid {
            origin: origin.to_owned(),
            problems,
        })?;
        Ok(config)
    }

    /// One of the shipped presets (`tiny`, `edge`, `paper`).
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        let text = match name {
            "tiny" => TINY_TOML,
            "edge" => EDGE_TOML,
            "paper" => PAPER_TOML,
            other => {
                return Err(ConfigError::UnknownPreset {
                    name: other.to_owned(),
                });
            }
        };
        Self::from_toml_str(text, &format!("preset `{name}`"))
    }

    /// A preset name or a path to a TOML file.
    pub fn load(name_or_path: &str) -> Result<Self, ConfigError> {
        if PRESETS.contains(&name_or_path) {
            return Self::preset(name_or_path);
        }
        let path = Path::new(name_or_path);
        if !path.exists() && !name_or_path.contains(['/', '.']) {
            return Err(ConfigError::UnknownPreset {
                name: name_or_path.to_owned(),
            });
        }
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The dtype this process runs: the config's choice resolved for the active dispatch path.
    pub fn runtime_dtype(&self) -> RuntimeDtype {
        self.runtime.dtype.resolve(Isa::active())
    }

    /// The dtype this process runs and why, e.g. `f32 (auto: avx2 has no native bf16)`.
    pub fn runtime_dtype_text(&self) -> String {
        let isa = Isa::active();
        let dtype = self.runtime_dtype();
        match self.runtime.dtype {
            DtypeChoice::Auto if dtype == RuntimeDtype::Bf16 => {
                format!("bf16 (auto: {isa} has native bf16)")
            }
            DtypeChoice::Auto => format!("{} (auto: {isa} has no native bf16)", dtype.name()),
            fixed => format!("{} (forced; dispatch path {isa})", fixed.name()),
        }
    }

    /// Every violated rule, or `Ok(())`.
    pub fn validate(&self) -> Result<(), Vec<String>> {
        crate::validate::validate(self)
    }

    /// Grid-to-triplane upsampling factor r (same on every axis; valid configs only).
    pub fn triplane_factor(&self) -> usize {
        self.grid.size[0] / self.triplane.size[0]
    }

    /// Grid-to-decoder-sample upsampling factor (valid configs only).
    pub fn decoder_factor(&self) -> usize {
        self.grid.size[0] / self.vae.decoder.sample_size[0]
    }

    /// Grid-to-lift-grid upsampling factor of the coarse head (valid configs only).
    pub fn coarse_factor(&self) -> usize {
        self.grid.size[0] / self.coarse.lift_grid[0]
    }

    /// Number of triplane queries `HW + HD + WD`.
    pub fn num_queries(&self) -> usize {
        let [h, w, d] = self.triplane.size;
        h * w + h * d + w * d
    }

    /// Roll-out canvas size `[H + D, W + D]`.
    pub fn canvas(&self) -> [usize; 2] {
        let [h, w, d] = self.triplane.size;
        [h + d, w + d]
    }

    /// DiT token grid `[(H + D)/p, (W + D)/p]`.
    pub fn token_grid(&self) -> [usize; 2] {
        let [sh, sw] = self.canvas();
        [sh / self.dit.patch, sw / self.dit.patch]
    }

    /// Voxels in the output grid.
    pub fn num_voxels(&self) -> usize {
        self.grid.size.iter().product()
    }
}
