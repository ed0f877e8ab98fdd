//! The coarse stage for `compute = "model"`: the camera image (as ingest publishes it, `f32` RGB
//! 0..=255 `[height, width, 3]`) through [`CoarsePredictor`] with the sequence's calibration, or
//! another method's prediction for the same frame (`model.coarse-from`, the "universal" mode),
//! into model-grid coarse labels written straight into the loaned sample.

use std::collections::HashMap;
use std::collections::hash_map::Entry;
use std::path::{Path, PathBuf};

use flowssc_kernels::Isa;
use flowssc_model::coarse::CoarsePredictor;
use flowssc_model::nn::Loader;
use flowssc_model::{ModelConfig, WeightFile, grid_map};
use flowssc_scene::coarse::{LabelEncoding, read_prediction};
use flowssc_scene::kitti::{KittiRoot, frame_name, sequence_name};
use flowssc_scene::{Calib, LabelGrid};
use flowssc_supervisor::{ComputeError, ModelSection, PipelineConfig, SetupError, StageCompute};
use flowssc_wire::{CoarseHop, DropReason, FrameHeader, ImageHop, Stage};

/// Loads the model config and validated weights of `model` for `stage`.
pub fn load_model(
    model: &ModelSection,
    stage: Stage,
) -> Result<(ModelConfig, WeightFile), SetupError> {
    let fail = |message: String| SetupError { stage, message };
    let cfg = ModelConfig::load(&model.config)
        .map_err(|e| fail(format!("model config `{}`: {e}", model.config)))?;
    let Some(path) = &model.weights else {
        return Err(fail(
            "model.weights is not set (the supervisor resolves it before spawning the stages)"
                .into(),
        ));
    };
    let file = WeightFile::open_validated(path, &cfg).map_err(|e| fail(e.to_string()))?;
    Ok((cfg, file))
}

/// Where the coarse labels come from.
enum Source {
    /// The built-in predictor, with the data root for the per-sequence calibration.
    Predictor {
        net: Box<CoarsePredictor>,
        data: KittiRoot,
        calibs: HashMap<u32, Calib>,
        rgb: Vec<u8>,
    },
    /// Another method's predictions.
    External { dir: PathBuf, class_indices: bool },
}

/// The coarse stage compute.
pub struct ModelCoarse {
    grid: [usize; 3],
    isa: Isa,
    source: Source,
}

impl ModelCoarse {
    /// Builds the stage from the pipeline config (loads the weights unless `coarse-from`).
    pub fn new(config: &PipelineConfig) -> Result<Self, SetupError> {
        let (cfg, file) = load_model(&config.model, Stage::Coarse)?;
        let source = match &config.model.coarse_from {
            Some(dir) => Source::External {
                dir: dir.clone(),
                class_indices: config.model.coarse_class_indices,
            },
            None => {
                let loader = Loader::new(&file, cfg.runtime.dtype);
                let net = CoarsePredictor::new(&cfg, &loader).map_err(|e| SetupError {
                    stage: Stage::Coarse,
                    message: e.to_string(),
                })?;
                Source::Predictor {
                    net: Box::new(net),
                    data: KittiRoot::new(&config.source.root),
                    calibs: HashMap::new(),
                    rgb: Vec::new(),
                }
            }
        };
        Ok(Self {
            grid: cfg.grid.size,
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
    let root = KittiRoot::new(dir);
    let label = root.prediction_path(seq, frame);
    let npy = label.with_extension("npy");
    let (path, encoding) = if label.exists() {
        let encoding = if class_indices {
            LabelEncoding::ClassIndices
        } else {
            LabelEncoding::OriginalIds
        };
        (label, encoding)
    } else if npy.exists() {
        (npy, LabelEncoding::ClassIndices)
    } else {
        return Err(format!(
            "no coarse prediction: expected {} or {}",
            label.display(),
            npy.display()
        ));
    };
    read_prediction(&path, encoding).map_err(|e| e.to_string())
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
        input: &[f32],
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
            Source::Predictor {
                net,
                data,
                calibs,
                rgb,
            } => {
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
                let calib = match calibs.entry(in_header.scene) {
                    Entry::Occupied(known) => known.into_mut(),
                    Entry::Vacant(slot) => slot.insert(
                        Calib::read(&data.calib_path(&seq))
                            .map_err(|e| fail(in_header, DropReason::Calibration, e))?,
                    ),
                };
                // The predictor takes u8 RGB; the wire carries f32 (one reused buffer, no allocation).
                rgb.clear();
                rgb.extend(input.iter().map(|&v| v.clamp(0.0, 255.0) as u8));
                net.forward(self.isa, rgb, width, height, &calib.p2, &calib.tr, output)
                    .map_err(|e| fail(in_header, DropReason::Compute, e))?;
            }
        }
        out_header.set_shape(&self.grid);
        Ok(())
    }
}
