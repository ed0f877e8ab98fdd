//! The coarse stage for `compute = "model"`: the camera image (as ingest publishes it, `u8` RGB
//! `[height, width, 3]`, read in place from the received sample) through [`CoarsePredictor`]
//! with the sequence's calibration (or the `source.camera` calibration of a camera source), or
//! another method's prediction for the same frame (`model.coarse-from`, the "universal" mode),
//! into model-grid coarse labels written straight into the loaned sample.

use std::collections::HashMap;
use std::collections::hash_map::Entry;
use std::path::{Path, PathBuf};

use flowssc_kernels::Isa;
use flowssc_model::LoadedModel;
use flowssc_model::coarse::CoarsePredictor;
use flowssc_model::nn::Loader;
use flowssc_scene::camera::Camera;
use flowssc_scene::coarse::read_method_prediction;
use flowssc_scene::grid_map;
use flowssc_scene::kitti::{KittiRoot, frame_name, sequence_name};
use flowssc_scene::{Calib, LabelGrid};
use flowssc_stage::{ComputeError, PipelineConfig, SetupError, SourceKind, StageCompute};
use flowssc_wire::{CoarseHop, DropReason, FrameHeader, ImageHop, MODEL_ID_LEN, Stage};

/// Where the built-in predictor's camera calibration comes from.
enum Calibration {
    /// A KITTI root's `sequences/SS/calib.txt`, read once per sequence.
    PerSequence {
        data: KittiRoot,
        calibs: HashMap<u32, Calib>,
    },
    /// One camera (`source.camera`) for every frame, which must have its image size.
    Camera {
        calib: Calib,
        width: usize,
        height: usize,
        origin: PathBuf,
    },
}

impl Calibration {
    /// The calibration for the source of `config` (a camera TOML is read and validated here).
    fn for_source(config: &PipelineConfig) -> Result<Self, SetupError> {
        let source = &config.source;
        let Some(path) = source
            .camera
            .as_ref()
            .filter(|_| source.kind == SourceKind::Camera)
        else {
            return Ok(Self::PerSequence {
                data: KittiRoot::new(&source.root),
                calibs: HashMap::new(),
            });
        };
        let camera = Camera::read_toml(path).map_err(|e| SetupError {
            stage: Stage::Coarse,
            message: format!("source.camera: {e}"),
        })?;
        let c = camera.config();
        let k = &c.intrinsics;
        Ok(Self::Camera {
            calib: Calib {
                p2: [
                    [k.fx, 0.0, k.cx, 0.0],
                    [0.0, k.fy, k.cy, 0.0],
                    [0.0, 0.0, 1.0, 0.0],
                ],
                tr: c.lidar_to_camera,
            },
            width: c.width as usize,
            height: c.height as usize,
            origin: path.clone(),
        })
    }

    /// The calibration of a frame of `width x height` pixels.
    fn get(
        &mut self,
        header: &FrameHeader,
        width: usize,
        height: usize,
    ) -> Result<&Calib, ComputeError> {
        match self {
            Self::PerSequence { data, calibs } => Ok(match calibs.entry(header.scene) {
                Entry::Occupied(known) => known.into_mut(),
                Entry::Vacant(slot) => slot.insert(
                    Calib::read(&data.calib_path(&sequence_name(header.scene)))
                        .map_err(|e| fail(header, DropReason::Calibration, e))?,
                ),
            }),
            Self::Camera {
                calib,
                width: w,
                height: h,
                origin,
            } => {
                if (width, height) != (*w, *h) {
                    return Err(fail(
                        header,
                        DropReason::ImageShape,
                        format!(
                            "image of {width}x{height}, expected {w}x{h} (the camera of {})",
                            origin.display()
                        ),
                    ));
                }
                Ok(calib)
            }
        }
    }
}

/// Where the coarse labels come from.
enum Source {
    /// The built-in predictor with the camera calibration.
    Predictor {
        net: Box<CoarsePredictor>,
        calibration: Box<Calibration>,
    },
    /// Another method's predictions.
    External { dir: PathBuf, class_indices: bool },
}

/// The coarse stage compute.
pub struct ModelCoarse {
    grid: [usize; 3],
    model_id: [u8; MODEL_ID_LEN],
    isa: Isa,
    source: Source,
}

impl ModelCoarse {
    /// Builds the stage from the pipeline config (loads the weights unless `coarse-from`).
    pub fn new(config: &PipelineConfig) -> Result<Self, SetupError> {
        let m = &config.model;
        let LoadedModel { cfg, file, id } =
            LoadedModel::load(&m.config, m.dtype.as_deref(), m.weights.as_deref())
                .map_err(|e| SetupError::new(Stage::Coarse, e))?;
        let source = match &config.model.coarse_from {
            Some(dir) => Source::External {
                dir: dir.clone(),
                class_indices: config.model.coarse_class_indices,
            },
            None => {
                let loader = Loader::new(&file, cfg.runtime_dtype());
                let net = CoarsePredictor::new(&cfg, &loader).map_err(|e| SetupError {
                    stage: Stage::Coarse,
                    message: e.to_string(),
                })?;
                Source::Predictor {
                    net: Box::new(net),
                    calibration: Box::new(Calibration::for_source(config)?),
                }
            }
        };
        Ok(Self {
            grid: cfg.grid.size,
            model_id: id,
            isa: Isa::active(),
            source,
        })
    }
}

fn fail(
    header: &FrameHeader,
    reason: DropReason,
    message: impl core::fmt::Display,
) -> ComputeError {
    ComputeError::new(
        header.frame_id,
        reason,
        format!(
            "scene {} frame {}: {message}",
            header.scene, header.frame_id
        ),
    )
}

/// Reads another method's prediction (`.label`, else `.npy`) for `seq/frame`.
fn read_external(
    dir: &Path,
    seq: &str,
    frame: &str,
    class_indices: bool,
) -> Result<LabelGrid, String> {
    read_method_prediction(dir, seq, frame, class_indices).map_err(|e| e.to_string())
}

impl StageCompute for ModelCoarse {
    type In = ImageHop;
    type Out = CoarseHop;

    fn output_len(&self, _input: &FrameHeader) -> Result<usize, ComputeError> {
        Ok(self.grid.iter().product())
    }

    fn compute(
        &mut self,
        in_header: &FrameHeader,
        input: &[u8],
        out_header: &mut FrameHeader,
        output: &mut [u8],
    ) -> Result<(), ComputeError> {
        let seq = sequence_name(in_header.scene);
        let frame_id = u32::try_from(in_header.frame_id)
            .map_err(|_| fail(in_header, DropReason::Compute, "frame id exceeds u32"))?;
        match &mut self.source {
            Source::External { dir, class_indices } => {
                let labels = read_external(dir, &seq, &frame_name(frame_id), *class_indices)
                    .map_err(|e| fail(in_header, DropReason::CoarseInput, e))?;
                let d = labels.dims();
                let dims = [d.nx, d.ny, d.nz];
                if dims == self.grid {
                    output.copy_from_slice(labels.as_slice());
                } else {
                    grid_map::downsample(labels.as_slice(), dims, output, self.grid)
                        .map_err(|e| fail(in_header, DropReason::CoarseInput, e))?;
                }
            }
            Source::Predictor { net, calibration } => {
                let &[height, width, 3] = in_header.dims() else {
                    return Err(fail(
                        in_header,
                        DropReason::ImageShape,
                        format!(
                            "image shape {:?}, expected [height, width, 3]",
                            in_header.dims()
                        ),
                    ));
                };
                let (width, height) = (width as usize, height as usize);
                if input.len() != width * height * 3 {
                    return Err(fail(
                        in_header,
                        DropReason::ImageShape,
                        format!(
                            "{} image values, expected {}",
                            input.len(),
                            width * height * 3
                        ),
                    ));
                }
                let calib = calibration.get(in_header, width, height)?;
                net.forward(self.isa, input, width, height, &calib.p2, &calib.tr, output)
                    .map_err(|e| fail(in_header, DropReason::Compute, e))?;
            }
        }
        out_header.set_shape(&self.grid);
        out_header.model_id = self.model_id;
        Ok(())
    }
}
