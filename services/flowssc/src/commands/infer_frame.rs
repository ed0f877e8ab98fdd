//! One frame of `flowssc infer`: read its inputs (an image of its sequence's size, as the
//! pipeline's ingest requires), run the model, write its outputs; a failure says why the frame
//! is dropped ([`DropReason`]) and whether the whole run must stop.

use std::path::{Path, PathBuf};

use anyhow::Context;
use flowssc_model::ModelConfig;
use flowssc_scene::coarse::{LabelEncoding, read_method_prediction};
use flowssc_scene::image_io::read_png;
use flowssc_scene::image_size::{ExpectedSize, check_plausible};
use flowssc_scene::kitti::KittiRoot;
use flowssc_scene::npy::{NpyDtype, write_f32_array, write_grid};
use flowssc_scene::voxel_io::write_label;
use flowssc_scene::{Calib, SceneError};
use flowssc_wire::DropReason;

use crate::commands::infer::InferArgs;
use crate::engine::{CoarseInput, Engine, StageTimes};

/// Why a frame was not written, and whether the run can go on.
#[derive(Debug)]
pub struct FrameFailure {
    /// The reason counted and recorded in the manifest.
    pub reason: DropReason,
    /// What went wrong, naming the file.
    pub error: anyhow::Error,
    /// The output file system is full or read-only: every later frame would fail too.
    pub stops_run: bool,
}

impl FrameFailure {
    fn new(reason: DropReason, error: impl Into<anyhow::Error>) -> Self {
        Self {
            reason,
            error: error.into(),
            stops_run: false,
        }
    }

    /// A failed output write; a full or read-only file system stops the run.
    fn write(error: SceneError) -> Self {
        let stops_run = error.refuses_writes();
        Self {
            reason: DropReason::Write,
            error: error.into(),
            stops_run,
        }
    }
}

/// What a written frame reports (its line and its timings).
pub struct FrameDone {
    /// Stage timings.
    pub times: StageTimes,
    /// Encoder tokens.
    pub tokens: usize,
    /// The refined `.label` written.
    pub path: PathBuf,
}

/// Everything a frame needs that does not change between frames.
pub struct FrameJob<'a> {
    /// The command line.
    pub args: &'a InferArgs,
    /// The model config.
    pub cfg: &'a ModelConfig,
    /// Input root.
    pub data: &'a KittiRoot,
    /// Output root.
    pub out: &'a KittiRoot,
    /// Sampler steps.
    pub steps: u32,
}

impl FrameJob<'_> {
    /// Runs and writes frame `seq/frame` (with the sequence's calibration for image input).
    pub fn run(
        &self,
        engine: &mut Engine,
        seq: &str,
        frame: &str,
        calib: Option<&Calib>,
        size: Option<&ExpectedSize>,
    ) -> Result<FrameDone, FrameFailure> {
        let args = self.args;
        let frame_id: u64 = frame.parse().map_err(|_| {
            FrameFailure::new(
                DropReason::SourceRead,
                anyhow::anyhow!("frame name `{frame}` of sequence {seq}: expected a number"),
            )
        })?;
        let image = match &args.coarse_from {
            None => {
                let path = self.data.image_path(seq, frame);
                let image =
                    read_png(&path).map_err(|e| FrameFailure::new(DropReason::SourceRead, e))?;
                let shape = |e: SceneError| FrameFailure::new(DropReason::ImageShape, e);
                if let Some(size) = size {
                    size.check(&path, image.width, image.height)
                        .map_err(shape)?;
                }
                check_plausible(&path, image.width, image.height).map_err(shape)?;
                Some(image)
            }
            Some(_) => None,
        };
        let coarse = match &args.coarse_from {
            Some(dir) => Some(
                read_coarse(dir, seq, frame, args.coarse_class_indices)
                    .map_err(|e| FrameFailure::new(DropReason::CoarseInput, e))?,
            ),
            None => None,
        };
        let input = match (&coarse, &image, calib) {
            (Some(coarse), _, _) => CoarseInput::External(coarse),
            (None, Some(image), Some(calib)) => CoarseInput::Image { image, calib },
            _ => unreachable!("an image with its calibration, or an external coarse grid"),
        };
        let result = engine
            .run(input, self.steps, args.seed, frame_id)
            .map_err(|e| FrameFailure::new(DropReason::Compute, e))?;
        let path = self.out.prediction_path(seq, frame);
        let write = FrameFailure::write;
        write_label(&path, result.refined).map_err(write)?;
        if args.npy {
            let npy = path.with_extension("npy");
            write_grid(
                &npy,
                result.refined,
                NpyDtype::U8,
                LabelEncoding::ClassIndices,
            )
            .map_err(write)?;
        }
        if let Some(logits) = result.logits {
            let [gx, gy, gz] = self.cfg.grid.size;
            let file = self.output(seq, "logits", frame, "npy");
            let shape = [gx, gy, gz, logits.len() / (gx * gy * gz)];
            write_f32_array(&file, &shape, logits).map_err(write)?;
        }
        if args.png {
            let truth = crate::picture::read_truth(
                &self.data.voxels_dir(seq),
                frame,
                result.refined.dims(),
            );
            crate::picture::write_frame_picture(
                &self.output(seq, "render", frame, "png"),
                image.as_ref(),
                result.coarse,
                result.refined,
                truth.as_ref(),
            )
            .map_err(|e| FrameFailure::new(DropReason::Write, e))?;
        }
        if args.write_coarse {
            write_label(&self.output(seq, "coarse", frame, "label"), result.coarse)
                .map_err(write)?;
        }
        Ok(FrameDone {
            times: result.times,
            tokens: result.tokens,
            path,
        })
    }

    /// `OUT/sequences/SS/FOLDER/NNNNNN.EXT`.
    fn output(&self, seq: &str, folder: &str, frame: &str, ext: &str) -> PathBuf {
        self.out
            .sequence_dir(seq)
            .join(folder)
            .join(format!("{frame}.{ext}"))
    }
}

/// Reads another method's prediction for `seq/frame` (`.label`, else `.npy`).
pub fn read_coarse(
    dir: &Path,
    seq: &str,
    frame: &str,
    class_indices: bool,
) -> anyhow::Result<flowssc_scene::LabelGrid> {
    read_method_prediction(dir, seq, frame, class_indices)
        .with_context(|| format!("coarse input of {seq}/{frame}"))
}
