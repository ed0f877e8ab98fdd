//! The pipeline config (`config/pipeline.toml`): serde, kebab-case, unknown keys rejected,
//! humantime durations. `flowssc gen-config` prints [`default_config_text`].

use std::path::{Path, PathBuf};
use std::time::Duration;

use flowssc_wire::{Stage, TransportConfig};
use serde::{Deserialize, Serialize};

/// How frames are paced through the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// Lossless and in order: ingest keeps at most `flow.window` frames in flight (credits from
    /// the progress service) and re-sends unfinished frames after a stage restart.
    Dataset,
    /// Latest frame wins: ingest sends at `source.rate-hz`; full buffers drop the oldest frame
    /// and every stage counts the gaps it sees.
    Live,
}

/// What the coarse/refine/decode stages compute.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ComputeKind {
    /// The FlowSSC models (wired by the models issue).
    Model,
    /// TEST ONLY: a deterministic hash transform that proves the transport and supervision
    /// without models (`flowssc-testkit`; refused by builds without the test-kit feature).
    TestTransform,
}

/// Where frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SourceKind {
    /// TEST ONLY: deterministic synthetic images (frame index -> pixels; `flowssc-testkit`;
    /// refused by builds without the test-kit feature).
    TestPattern,
    /// Every frame of a KITTI-layout root (`ROOT/sequences/SS/image_2/*.png` + `calib.txt`).
    Kitti,
    /// A live camera: the images of a folder (`ROOT/*.png`, in name order), once or looping
    /// (`source.loop`), with the calibration of `source.camera` (a camera TOML).
    Camera,
    /// External producers: any process publishes camera frames (u8 RGB of the camera's size)
    /// into the pipeline's `flowssc/camera` service (`flowssc produce`, the
    /// `flowssc-producer` crate, `python/flowssc_producer.py`); ingest checks each one and
    /// sends it on. Calibration and size from `source.camera`, paced by the producer
    /// (`rate-hz = 0`). Live mode: the newest frame wins; dataset mode: lossless, the
    /// producers number frames from 0 and send again what a restart lost.
    Service,
}

/// The `[source]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SourceConfig {
    /// Source kind.
    pub kind: SourceKind,
    /// Frames to deliver; 0 = endless (test pattern, live mode only) or every frame (kitti).
    pub frames: u64,
    /// Frames per second; 0 = as fast as the pipeline accepts (dataset mode only).
    pub rate_hz: f64,
    /// Image shape `[channels, height, width]` (for `kitti`: the largest accepted image);
    /// must fit `transport.image.max-len`.
    pub image_shape: [usize; 3],
    /// `kind = "kitti"`: refuse every image that is not exactly `image-shape`. When false,
    /// each sequence's images must have the size of its first readable frame (KITTI's
    /// sequences differ: 1241x376, 1242x375, 1226x370).
    #[serde(default)]
    pub exact_image_shape: bool,
    /// KITTI-layout root (`kind = "kitti"`), or the folder of images (`kind = "camera"`).
    pub root: PathBuf,
    /// Camera calibration TOML (`kind = "camera"`): width, height, intrinsics and the
    /// lidar-to-camera transform (`flowssc_scene::camera::CameraConfig`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<PathBuf>,
    /// `kind = "camera"`: start again after the last image (endless unless `frames` is set).
    #[serde(default, rename = "loop")]
    pub repeat: bool,
}

/// The `[model]` section: what `compute = "model"` runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ModelSection {
    /// Model config: a preset (tiny, edge, paper) or a TOML file.
    pub config: String,
    /// Weights (safetensors); absent = the trained weights shipped for the preset
    /// (`weights/NAME/`), else deterministic random weights (seed 0), resolved once by the
    /// supervisor before it spawns the stages.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<PathBuf>,
    /// Sampler steps; 0 = the model config's default.
    pub steps: u32,
    /// Noise seed (with the frame id it keys each frame's noise).
    pub seed: u64,
    /// Take another method's predictions (`DIR/sequences/SS/predictions/NNNNNN.label` or
    /// `.npy`) as the coarse input instead of the built-in coarse predictor.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coarse_from: Option<PathBuf>,
    /// The `coarse-from` `.label` files hold class indices 0..19 instead of original ids.
    pub coarse_class_indices: bool,
    /// Output root: decode writes `OUT/sequences/SS/predictions/NNNNNN.label`; absent = none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub out: Option<PathBuf>,
    /// With `out`: also draw `OUT/sequences/SS/render/NNNNNN.png` per frame (camera image and
    /// refined grid, as `flowssc infer --png`), off the publish path.
    #[serde(default)]
    pub png: bool,
    /// Runtime dtype of every stage (`auto`, `f32`, `bf16`), overriding the model config's
    /// `runtime.dtype`; absent = the model config's (the presets say `auto`: bf16 where the CPU
    /// has avx512_bf16, f32 elsewhere).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dtype: Option<String>,
    /// With `out`: `fsync` every `.label` and manifest row (and their directory) before the
    /// frame counts as written, so the output survives a power loss. Slower.
    #[serde(default)]
    pub fsync: bool,
}

/// The values `model.dtype` accepts.
pub const MODEL_DTYPES: [&str; 3] = ["auto", "f32", "bf16"];

/// The `[flow]` section: credits, replays, heartbeats.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct FlowConfig {
    /// Dataset mode: frames in flight at most; must not exceed any hop's `buffer-size`, so no
    /// buffer ever overflows.
    pub window: usize,
    /// Dataset mode: re-send unfinished frames when no frame completed for this long.
    #[serde(with = "humantime_serde")]
    pub replay_after: Duration,
    /// How often an idle stage sends a heartbeat and checks that its supervisor lives.
    #[serde(with = "humantime_serde")]
    pub heartbeat_interval: Duration,
    /// Seal an FNV-1a checksum of every payload into its header.
    pub checksum: bool,
    /// Live mode: when a frame's refined labels are not out by capture time + this, decode
    /// publishes its coarse labels flagged DEGRADED (a late refined result is then dropped,
    /// reason `late`); "0s" = off. Dataset mode never degrades.
    #[serde(with = "humantime_serde", default)]
    pub frame_deadline: Duration,
}

/// One `[stages.<name>]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct StageConfig {
    /// CPU cores the process is pinned to (empty = not pinned).
    pub cores: Vec<usize>,
    /// Worker threads of the stage's thread pool.
    pub threads: usize,
    /// Longest silence (no heartbeat, e.g. one frame's compute or a stopped process) before the
    /// supervisor declares the stage stalled and restarts it.
    #[serde(with = "humantime_serde")]
    pub deadline: Duration,
}

/// The `[stages]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct StagesConfig {
    /// Image ingest.
    pub ingest: StageConfig,
    /// Coarse prediction.
    pub coarse: StageConfig,
    /// Latent refinement.
    pub refine: StageConfig,
    /// Voxel decoding.
    pub decode: StageConfig,
}

impl StagesConfig {
    /// The section of one stage.
    pub fn get(&self, stage: Stage) -> &StageConfig {
        match stage {
            Stage::Ingest => &self.ingest,
            Stage::Coarse => &self.coarse,
            Stage::Refine => &self.refine,
            Stage::Decode => &self.decode,
        }
    }
}

/// The `[supervisor]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct SupervisorConfig {
    /// How long a (re)started stage may take to report ready.
    #[serde(with = "humantime_serde")]
    pub ready_timeout: Duration,
    /// Delay before the second consecutive restart of a stage (the first is immediate);
    /// doubles per further consecutive failure.
    #[serde(with = "humantime_serde")]
    pub restart_backoff: Duration,
    /// Upper bound of the restart delay.
    #[serde(with = "humantime_serde")]
    pub restart_backoff_max: Duration,
    /// Consecutive failures of one stage (without a healthy period between them) before the
    /// supervisor gives up (the run fails).
    pub max_restarts: u32,
    /// A stage ready for this long is healthy again: its next failure counts as the first
    /// consecutive one (immediate restart, the backoff and `max-restarts` start afresh).
    #[serde(with = "humantime_serde")]
    pub healthy_after: Duration,
    /// Dataset mode: a frame in flight at this many crashes of its stage is quarantined (sent
    /// on as a `poison` tombstone) and the run goes on; 0 never quarantines.
    pub poison_after: u32,
    /// How long stopping stages get after SIGTERM before SIGKILL.
    #[serde(with = "humantime_serde")]
    pub shutdown_grace: Duration,
    /// Supervision tick: reaping, stall and restart checks.
    #[serde(with = "humantime_serde")]
    pub tick: Duration,
}

/// The whole pipeline config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct PipelineConfig {
    /// Dataset (lossless, in order) or live (latest frame wins).
    pub mode: Mode,
    /// Models, or the test-only transform.
    pub compute: ComputeKind,
    /// Frame source.
    pub source: SourceConfig,
    /// The model stages (`compute = "model"`).
    pub model: ModelSection,
    /// Credits, replays, heartbeats.
    pub flow: FlowConfig,
    /// iceoryx2 prefix and per-hop QoS.
    pub transport: TransportConfig,
    /// Per-stage pinning, threads, deadlines.
    pub stages: StagesConfig,
    /// Restart policy.
    pub supervisor: SupervisorConfig,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        let stage = |cores: Vec<usize>, threads, secs| StageConfig {
            cores,
            threads,
            deadline: Duration::from_secs(secs),
        };
        Self {
            mode: Mode::Dataset,
            compute: ComputeKind::Model,
            source: SourceConfig {
                kind: SourceKind::Kitti,
                frames: 0,
                rate_hz: 0.0,
                image_shape: [3, 376, 1241],
                exact_image_shape: false,
                root: PathBuf::from("data/demo"),
                camera: None,
                repeat: false,
            },
            model: ModelSection {
                config: "edge".into(),
                weights: None,
                steps: 0,
                seed: 0,
                coarse_from: None,
                coarse_class_indices: false,
                out: None,
                png: false,
                dtype: None,
                fsync: false,
            },
            flow: FlowConfig {
                window: 4,
                replay_after: Duration::from_secs(30),
                heartbeat_interval: Duration::from_millis(500),
                checksum: false,
                frame_deadline: Duration::ZERO,
            },
            transport: TransportConfig::default(),
            stages: StagesConfig {
                ingest: stage(vec![], 1, 30),
                coarse: stage(vec![], 2, 60),
                refine: stage(vec![], 4, 120),
                decode: stage(vec![], 2, 60),
            },
            supervisor: SupervisorConfig {
                ready_timeout: Duration::from_secs(60),
                restart_backoff: Duration::from_millis(200),
                restart_backoff_max: Duration::from_secs(5),
                max_restarts: 10,
                healthy_after: Duration::from_secs(10),
                poison_after: 3,
                shutdown_grace: Duration::from_secs(10),
                tick: Duration::from_millis(100),
            },
        }
    }
}

/// Why a config could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read pipeline config {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML is malformed, has an unknown key or a wrong type.
    #[error("invalid pipeline config {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// toml's message (names the key, the expected and the found value).
        message: String,
    },
    /// Values that parse but do not fit together.
    #[error("invalid pipeline config {path}: {field}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Config key.
        field: &'static str,
        /// Expected versus found.
        message: String,
    },
}

impl PipelineConfig {
    /// Reads, parses and validates a config file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml(&text, path)
    }

    /// Parses and validates config text; `path` only names the origin in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        config.validate(path)?;
        Ok(config)
    }

    /// The TOML text of this config.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("the pipeline config always serialises")
    }

    /// Checks the cross-field rules.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let invalid = |field, message: String| ConfigError::Invalid {
            path: path.to_owned(),
            field,
            message,
        };
        let t = &self.transport;
        let image_len: usize = self.source.image_shape.iter().product();
        if image_len == 0 || image_len > t.image.max_len {
            return Err(invalid(
                "source.image-shape",
                format!(
                    "expected 1..={} elements (transport.image.max-len), found {:?} = {image_len}",
                    t.image.max_len, self.source.image_shape
                ),
            ));
        }
        if self.source.exact_image_shape && self.source.image_shape[0] != 3 {
            return Err(invalid(
                "source.image-shape",
                format!(
                    "expected 3 channels (RGB) with source.exact-image-shape, found {:?}",
                    self.source.image_shape
                ),
            ));
        }
        let hops = [
            ("transport.image", &t.image),
            ("transport.coarse", &t.coarse),
            ("transport.latent", &t.latent),
            ("transport.labels", &t.labels),
        ];
        for (name, hop) in hops {
            if hop.max_len == 0 || hop.buffer_size == 0 || hop.max_borrowed == 0 {
                return Err(invalid(
                    "transport.<hop>",
                    format!("{name}: max-len, buffer-size and max-borrowed must be >= 1"),
                ));
            }
            if hop.max_publishers < 2 || hop.max_subscribers < 1 {
                return Err(invalid(
                    "transport.<hop>",
                    format!(
                        "{name}: expected max-publishers >= 2 (a restarted stage) and max-subscribers >= 1"
                    ),
                ));
            }
        }
        match self.mode {
            Mode::Dataset => {
                if self.source.frames == 0 && self.source.kind == SourceKind::TestPattern {
                    return Err(invalid(
                        "source.frames",
                        "dataset mode needs a finite frame count, found 0".into(),
                    ));
                }
                let smallest = hops.iter().map(|(_, h)| h.buffer_size).min().unwrap_or(0);
                if self.flow.window == 0 || self.flow.window > smallest {
                    return Err(invalid(
                        "flow.window",
                        format!(
                            "expected 1..={smallest} (the smallest hop buffer-size, so no buffer overflows), found {}",
                            self.flow.window
                        ),
                    ));
                }
            }
            Mode::Live => {
                if !self.flow.frame_deadline.is_zero() && t.coarse.max_borrowed < 2 {
                    return Err(invalid(
                        "transport.coarse.max-borrowed",
                        format!(
                            "flow.frame-deadline holds coarse samples for the DEGRADED fallback: expected >= 2, found {}",
                            t.coarse.max_borrowed
                        ),
                    ));
                }
                // External producers pace themselves (checked below).
                if self.source.kind != SourceKind::Service
                    && !(self.source.rate_hz > 0.0 && self.source.rate_hz.is_finite())
                {
                    return Err(invalid(
                        "source.rate-hz",
                        format!("live mode needs a rate > 0, found {}", self.source.rate_hz),
                    ));
                }
            }
        }
        if !(self.source.rate_hz >= 0.0 && self.source.rate_hz.is_finite()) {
            return Err(invalid(
                "source.rate-hz",
                format!("expected a finite rate >= 0, found {}", self.source.rate_hz),
            ));
        }
        for stage in Stage::ALL {
            if self.stages.get(stage).threads == 0 {
                return Err(invalid(
                    "stages.<stage>.threads",
                    format!("stages.{stage}.threads: expected >= 1, found 0"),
                ));
            }
        }
        if let Some(dtype) = &self.model.dtype
            && !MODEL_DTYPES.contains(&dtype.as_str())
        {
            return Err(invalid(
                "model.dtype",
                format!("expected one of auto, f32, bf16, found `{dtype}`"),
            ));
        }
        if self.model.png && self.model.out.is_none() {
            return Err(invalid(
                "model.png",
                "pictures need an output root (model.out), found none".into(),
            ));
        }
        let kind = self.source.kind;
        if matches!(kind, SourceKind::Camera | SourceKind::Service) && self.source.camera.is_none()
        {
            let name = if kind == SourceKind::Camera {
                "camera"
            } else {
                "service"
            };
            return Err(invalid(
                "source.camera",
                format!("source.kind = \"{name}\" needs a camera calibration TOML, found none"),
            ));
        }
        if kind == SourceKind::Service && self.source.rate_hz != 0.0 {
            return Err(invalid(
                "source.rate-hz",
                format!(
                    "source.kind = \"service\": expected 0 (the producers set the rate), found {}",
                    self.source.rate_hz
                ),
            ));
        }
        if !cfg!(feature = "test-kit") {
            if self.compute == ComputeKind::TestTransform {
                return Err(invalid(
                    "compute",
                    "expected \"model\": \"test-transform\" is the test suite's stand-in, in builds with the test-kit feature only".into(),
                ));
            }
            if self.source.kind == SourceKind::TestPattern {
                return Err(invalid(
                    "source.kind",
                    "expected \"kitti\" or \"camera\": \"test-pattern\" is the test suite's source, in builds with the test-kit feature only".into(),
                ));
            }
        }
        if self.flow.heartbeat_interval.is_zero() || self.supervisor.tick.is_zero() {
            return Err(invalid(
                "flow.heartbeat-interval / supervisor.tick",
                "expected a duration > 0".into(),
            ));
        }
        Ok(())
    }
}

/// The text `flowssc gen-config` prints and `config/pipeline.toml` holds: a short header and
/// the defaults.
pub fn default_config_text() -> String {
    format!(
        "# FlowSSC pipeline config (`flowssc gen-config` prints these defaults).\n\
         # Keys are documented in shared/stage/src/config.rs and docs/pipeline.md.\n\n{}",
        PipelineConfig::default().to_toml()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_parse_back_and_validate() {
        let text = default_config_text();
        let parsed = PipelineConfig::from_toml(&text, Path::new("x.toml")).unwrap();
        assert_eq!(parsed, PipelineConfig::default());
    }

    #[test]
    fn an_unknown_key_names_the_file_and_the_key() {
        let text = default_config_text().replace("[flow]", "[flow]\nwindoww = 3");
        let err = PipelineConfig::from_toml(&text, Path::new("p.toml")).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("p.toml") && msg.contains("windoww"), "{msg}");
    }

    #[test]
    fn a_window_larger_than_a_buffer_is_refused() {
        let mut c = PipelineConfig::default();
        c.flow.window = c.transport.latent.buffer_size + 1;
        let err = c.validate(Path::new("p.toml")).unwrap_err().to_string();
        assert!(
            err.contains("flow.window") && err.contains("found 5"),
            "{err}"
        );
    }

    #[test]
    fn an_image_larger_than_its_hop_is_refused() {
        let mut c = PipelineConfig::default();
        c.source.image_shape = [3, 377, 1241];
        let err = c.validate(Path::new("p.toml")).unwrap_err().to_string();
        assert!(err.contains("source.image-shape"), "{err}");
        let mut c = PipelineConfig::default();
        c.source.exact_image_shape = true;
        c.validate(Path::new("p.toml")).unwrap();
        c.source.image_shape = [1, 376, 1241];
        let err = c.validate(Path::new("p.toml")).unwrap_err().to_string();
        assert!(
            err.contains("exact-image-shape") && err.contains("3 channels"),
            "{err}"
        );
    }

    #[test]
    fn a_camera_needs_its_calibration_and_pictures_need_an_output() {
        let mut c = PipelineConfig::default();
        c.source.kind = SourceKind::Camera;
        let err = c.validate(Path::new("p.toml")).unwrap_err().to_string();
        assert!(err.contains("source.camera"), "{err}");
        c.source.camera = Some(PathBuf::from("cam.toml"));
        c.validate(Path::new("p.toml")).unwrap();
        c.model.png = true;
        let err = c.validate(Path::new("p.toml")).unwrap_err().to_string();
        assert!(err.contains("model.png"), "{err}");
        c.model.out = Some(PathBuf::from("out"));
        c.validate(Path::new("p.toml")).unwrap();
        let text = c.to_toml();
        assert!(text.contains("loop = false") && text.contains("camera = \"cam.toml\""));
        assert_eq!(
            PipelineConfig::from_toml(&text, Path::new("p.toml")).unwrap(),
            c
        );
    }

    #[test]
    fn live_mode_needs_a_rate() {
        let mut c = PipelineConfig {
            mode: Mode::Live,
            ..PipelineConfig::default()
        };
        let err = c.validate(Path::new("p.toml")).unwrap_err().to_string();
        assert!(err.contains("source.rate-hz"), "{err}");
        c.source.rate_hz = 10.0;
        c.validate(Path::new("p.toml")).unwrap();
    }

    #[test]
    fn external_producers_need_a_camera_and_no_rate_of_their_own() {
        let mut c = PipelineConfig {
            mode: Mode::Live,
            ..PipelineConfig::default()
        };
        c.source.kind = SourceKind::Service;
        let err = c.validate(Path::new("p.toml")).unwrap_err().to_string();
        assert!(err.contains("source.camera"), "{err}");
        c.source.camera = Some(PathBuf::from("cam.toml"));
        c.validate(Path::new("p.toml")).unwrap();
        c.source.rate_hz = 10.0;
        let err = c.validate(Path::new("p.toml")).unwrap_err().to_string();
        assert!(
            err.contains("source.rate-hz") && err.contains("producers"),
            "{err}"
        );
        c.source.rate_hz = 0.0;
        // Dataset mode: the producers replay what a restart lost (lossless).
        c.mode = Mode::Dataset;
        c.validate(Path::new("p.toml")).unwrap();
    }
}
