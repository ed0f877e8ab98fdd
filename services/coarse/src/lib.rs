//! The coarse stage for `compute = "model"`: the camera image (as ingest publishes it, `u8` RGB
//! `[height, width, 3]`, read in place from the received sample) through [`CoarsePredictor`]
//! with the sequence's calibration (or the `source.camera` calibration of a camera source), or
//! another method's prediction for the same frame (`model.coarse-from`, the "universal" mode),
//! into model-grid coarse labels written straight into the loaned sample.

use std::collections::HashMap;
use std::collections::hash_map::Entry;
use std::path::PathBuf;

use flowssc_model::{FlowSsc, Parts};
use flowssc_scene::Calib;
use flowssc_scene::camera::Camera;
use flowssc_scene::coarse::read_method_prediction;
use flowssc_scene::kitti::{KittiRoot, frame_name, sequence_name};
use flowssc_stage::{
    ComputeError, FieldError, PipelineConfig, SetupError, SourceKind, StageCompute,
};
use flowssc_wire::{CoarseHop, DropReason, FrameHeader, ImageHop, Stage};

/// Why the coarse stage refuses a frame's image or id.
#[derive(Debug, thiserror::Error)]
pub enum CoarseFrameError {
    /// The image header is not `[height, width, 3]`.
    #[error("image shape {found:?}, expected [height, width, 3]")]
    ImageShape {
        /// The header's shape.
        found: Vec<u32>,
    },
    /// The image is not the size of the configured camera.
    #[error("image of {width}x{height}, expected {expected_width}x{expected_height} (the camera of {camera})", camera = .camera.display())]
    CameraSize {
        /// The image's width.
        width: usize,
        /// The image's height.
        height: usize,
        /// The camera's width.
        expected_width: usize,
        /// The camera's height.
        expected_height: usize,
        /// The camera TOML.
        camera: PathBuf,
    },
    /// The frame id has no KITTI file name (more than `u32`).
    #[error("frame id {0} exceeds u32, no KITTI file name")]
    FrameId(u64),
}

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
            .filter(|_| matches!(source.kind, SourceKind::Camera | SourceKind::Service))
        else {
            return Ok(Self::PerSequence {
                data: KittiRoot::new(&source.root),
                calibs: HashMap::new(),
            });
        };
        let camera = Camera::read_toml(path)
            .map_err(|e| SetupError::new(Stage::Coarse, FieldError::new("source.camera", e)))?;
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
                        .map_err(|e| ComputeError::of_frame(header, DropReason::Calibration, e))?,
                ),
            }),
            Self::Camera {
                calib,
                width: w,
                height: h,
                origin,
            } => {
                if (width, height) != (*w, *h) {
                    return Err(ComputeError::of_frame(
                        header,
                        DropReason::ImageShape,
                        CoarseFrameError::CameraSize {
                            width,
                            height,
                            expected_width: *w,
                            expected_height: *h,
                            camera: origin.clone(),
                        },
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
    Predictor { calibration: Box<Calibration> },
    /// Another method's predictions.
    External { dir: PathBuf, class_indices: bool },
}

/// The coarse stage compute: the coarse step of [`FlowSsc`].
pub struct ModelCoarse {
    chain: Box<FlowSsc>,
    source: Source,
}

impl ModelCoarse {
    /// Builds the stage from the pipeline config (builds the predictor unless `coarse-from`).
    pub fn new(config: &PipelineConfig) -> Result<Self, SetupError> {
        let m = &config.model;
        let (parts, source) = match &m.coarse_from {
            Some(dir) => (
                Parts::NONE,
                Source::External {
                    dir: dir.clone(),
                    class_indices: m.coarse_class_indices,
                },
            ),
            None => (
                Parts::COARSE,
                Source::Predictor {
                    calibration: Box::new(Calibration::for_source(config)?),
                },
            ),
        };
        let chain = FlowSsc::load(&m.config, m.dtype.as_deref(), m.weights.as_deref(), parts)
            .map_err(|e| SetupError::new(Stage::Coarse, e))?;
        Ok(Self {
            chain: Box::new(chain),
            source,
        })
    }
}

impl StageCompute for ModelCoarse {
    type In = ImageHop;
    type Out = CoarseHop;

    fn output_len(&self, _input: &FrameHeader) -> Result<usize, ComputeError> {
        Ok(self.chain.voxels())
    }

    fn compute(
        &mut self,
        in_header: &FrameHeader,
        input: &[u8],
        out_header: &mut FrameHeader,
        output: &mut [u8],
    ) -> Result<(), ComputeError> {
        let seq = sequence_name(in_header.scene);
        let frame_id = u32::try_from(in_header.frame_id).map_err(|_| {
            ComputeError::of_frame(
                in_header,
                DropReason::Compute,
                CoarseFrameError::FrameId(in_header.frame_id),
            )
        })?;
        match &mut self.source {
            Source::External { dir, class_indices } => {
                let labels =
                    read_method_prediction(dir, &seq, &frame_name(frame_id), *class_indices)
                        .map_err(|e| {
                            ComputeError::of_frame(in_header, DropReason::CoarseInput, e)
                        })?;
                self.chain
                    .coarse_from_prediction(&labels, output)
                    .map_err(|e| ComputeError::of_frame(in_header, DropReason::CoarseInput, e))?;
            }
            Source::Predictor { calibration } => {
                let &[height, width, 3] = in_header.dims() else {
                    return Err(ComputeError::of_frame(
                        in_header,
                        DropReason::ImageShape,
                        CoarseFrameError::ImageShape {
                            found: in_header.dims().to_vec(),
                        },
                    ));
                };
                let (width, height) = (width as usize, height as usize);
                let calib = calibration.get(in_header, width, height)?;
                self.chain
                    .coarse_from_image(input, width, height, &calib.p2, &calib.tr, output)
                    .map_err(|e| {
                        let reason = if e.is_image_size() {
                            DropReason::ImageShape
                        } else {
                            DropReason::Compute
                        };
                        ComputeError::of_frame(in_header, reason, e)
                    })?;
            }
        }
        out_header.set_shape(&self.chain.grid());
        out_header.model_id = self.chain.id();
        Ok(())
    }
}
