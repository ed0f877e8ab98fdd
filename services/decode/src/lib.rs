//! The decode stage for `compute = "model"`: refined latent -> VAE decoder -> model-grid labels
//! written straight into the loaned output sample, with the model identity in the header; with
//! `model.out` it also writes `OUT/sequences/SS/predictions/NNNNNN.label` (mapped to the
//! 256 x 256 x 32 dataset grid, exactly as `flowssc infer` does) and, with `model.png`,
//! `OUT/sequences/SS/render/NNNNNN.png` on a render thread off the publish path; it prints each
//! frame's stage latencies (the run's summary is the supervisor's `RunReport`). A frame published
//! DEGRADED (live mode, `flow.frame-deadline`) gets its coarse labels written the same way, and
//! every output frame gets a row in `OUT/sequences/SS/frames.csv` (see [`manifest`]). Files
//! are written in [`StageCompute::publishing`], once the frame surely goes out, so a refined
//! result that turns out late never overwrites a DEGRADED one.

mod files;
pub mod manifest;
mod render;
mod standby;

pub use files::{LabelWriter, WriteError};
pub use manifest::{FrameStatus, MANIFEST_NAME, Manifest, ManifestRow, read_manifest};
pub use render::Renderer;
pub use standby::StandbyFiles;

use std::path::PathBuf;
use std::time::Instant;

use flowssc_model::{FlowSsc, Parts};
use flowssc_scene::SceneError;
use flowssc_scene::kitti::{KittiRoot, frame_name, sequence_name};
use flowssc_stage::{
    ComputeError, FieldError, PipelineConfig, RESUME_AT_ENV, SetupError, SourceKind, StageCompute,
};
use flowssc_wire::{
    DropReason, FrameHeader, LabelsHop, LatentHop, MODEL_ID_LEN, Stage, flags, now_ns,
};

/// The decode stage compute: the decode step of [`FlowSsc`], then the files.
pub struct ModelDecode {
    chain: Box<FlowSsc>,
    out: Option<KittiRoot>,
    labels: LabelWriter,
    /// The frame manifest (with `model.out`).
    manifest: Option<Manifest>,
    /// Pictures (`model.png` with `model.out`).
    renderer: Option<Renderer>,
    /// Camera images for the pictures (a KITTI source with the built-in coarse predictor).
    camera_root: Option<KittiRoot>,
    /// Wall time of the last frame's decoder pass (for its per-frame line).
    decode_ms: f64,
}

impl ModelDecode {
    /// Builds the stage from the pipeline config (loads the weights).
    pub fn new(config: &PipelineConfig) -> Result<Self, SetupError> {
        let m = &config.model;
        let chain = FlowSsc::load(
            &m.config,
            m.dtype.as_deref(),
            m.weights.as_deref(),
            Parts::DECODE,
        )
        .map_err(|e| SetupError::new(Stage::Decode, e))?;
        let manifest = config
            .model
            .out
            .as_ref()
            .map(|p| Manifest::new(KittiRoot::new(p)).durable(config.model.fsync));
        // The run's first decode process starts the manifests afresh; a restarted one (the
        // supervisor passes it a resume point) appends.
        if let Some(manifest) = &manifest
            && std::env::var_os(RESUME_AT_ENV).is_none()
        {
            let seqs = source_sequences(config)
                .map_err(|e| SetupError::new(Stage::Decode, FieldError::new("source.root", e)))?;
            manifest
                .start_afresh(seqs.iter().map(String::as_str))
                .map_err(|e| SetupError::new(Stage::Decode, e))?;
        }
        let grid = chain.grid();
        Ok(Self {
            chain: Box::new(chain),
            out: config
                .model
                .out
                .as_ref()
                .map(|p: &PathBuf| KittiRoot::new(p)),
            labels: LabelWriter::new(grid).durable(config.model.fsync),
            manifest,
            renderer: (config.model.png && config.model.out.is_some()).then(Renderer::new),
            camera_root: (config.source.kind == SourceKind::Kitti
                && config.model.coarse_from.is_none())
            .then(|| KittiRoot::new(&config.source.root)),
            decode_ms: 0.0,
        })
    }

    fn report(&mut self, header: &FrameHeader, decode_ms: f64, path: &str) {
        let ms = |a: u64, b: u64| b.saturating_sub(a) as f64 / 1e6;
        let mut stage_ms = [0.0; 4];
        for stage in [Stage::Ingest, Stage::Coarse, Stage::Refine] {
            let i = stage.index();
            stage_ms[i] = ms(header.stage_start_ns[i], header.stage_end_ns[i]);
        }
        stage_ms[Stage::Decode.index()] = decode_ms;
        let end_to_end = ms(header.capture_ns, now_ns());
        // Capture to the coarse stage's start: the camera's (or producer's) hop and ingest.
        let to_coarse = ms(
            header.capture_ns,
            header.stage_start_ns[Stage::Coarse.index()],
        );
        println!(
            "{}/{}: ingest {:7.1} ms  coarse {:7.1} ms  refine {:7.1} ms  decode {:7.1} ms  end-to-end {:7.1} ms (capture to coarse {:.3} ms)  -> {path}",
            sequence_name(header.scene),
            header.frame_id,
            stage_ms[0],
            stage_ms[1],
            stage_ms[2],
            stage_ms[3],
            end_to_end,
            to_coarse
        );
    }
}

impl StageCompute for ModelDecode {
    type In = LatentHop;
    type Out = LabelsHop;

    fn input_model_id(&self) -> Option<[u8; MODEL_ID_LEN]> {
        Some(self.chain.id())
    }

    fn output_len(&self, _input: &FrameHeader) -> Result<usize, ComputeError> {
        Ok(self.chain.voxels())
    }

    fn compute(
        &mut self,
        in_header: &FrameHeader,
        input: &[f32],
        out_header: &mut FrameHeader,
        output: &mut [u8],
    ) -> Result<(), ComputeError> {
        let t0 = Instant::now();
        self.chain
            .decode(input, output)
            .map_err(|e| ComputeError::of_frame(in_header, DropReason::Compute, e))?;
        out_header.set_shape(&self.chain.grid());
        out_header.model_id = self.chain.id();
        // The files are written once the frame surely goes out (`publishing`).
        self.decode_ms = t0.elapsed().as_secs_f64() * 1e3;
        Ok(())
    }

    fn publishing(&mut self, header: &FrameHeader, output: &[u8]) -> Result<(), ComputeError> {
        let status = if header.is_dropped() {
            FrameStatus::Dropped(header.reason())
        } else if header.has_flag(flags::DEGRADED) {
            WriteError::check_degraded(header, self.chain.grid())
                .map_err(|e| ComputeError::of_frame(header, DropReason::CoarseInput, e))?;
            FrameStatus::Degraded
        } else {
            FrameStatus::Ok
        };
        let written = self.write_frame(header, output, status).map_err(|e| {
            let stops_run = e.refuses_writes();
            let err = ComputeError::of_frame(header, header.reason(), e);
            if stops_run { err.stopping_run() } else { err }
        })?;
        if status == FrameStatus::Ok {
            let decode_ms = self.decode_ms;
            self.report(header, decode_ms, &written);
        }
        Ok(())
    }
}

impl ModelDecode {
    /// With `model.out`: writes the `.label` (and picture) of an `ok` or `degraded` frame and
    /// appends its manifest row; returns what was written, for the per-frame line.
    fn write_frame(
        &mut self,
        header: &FrameHeader,
        labels: &[u8],
        status: FrameStatus,
    ) -> Result<String, WriteError> {
        let Some(out) = &self.out else {
            return Ok("(not written)".into());
        };
        let frame = u32::try_from(header.frame_id).map_err(|_| WriteError::frame_id(header))?;
        let (seq, frame) = (sequence_name(header.scene), frame_name(frame));
        let mut written = String::from("(dropped: no .label)");
        if !matches!(status, FrameStatus::Dropped(_)) {
            let path = out.prediction_path(&seq, &frame);
            self.labels.write(&path, labels)?;
            written = path.display().to_string();
            if let Some(renderer) = &self.renderer {
                let camera = self
                    .camera_root
                    .as_ref()
                    .map(|r| r.image_path(&seq, &frame));
                let picture = out
                    .sequence_dir(&seq)
                    .join("render")
                    .join(format!("{frame}.png"));
                renderer.submit(self.labels.dataset_grid(), camera, picture);
            }
        }
        if let Some(manifest) = &mut self.manifest {
            manifest.record(&seq, &frame, status)?;
        }
        Ok(written)
    }
}

/// The sequence names the source produces (their manifests start afresh): every sequence of a
/// KITTI root, "00" for a camera or external producers (scene 0).
fn source_sequences(config: &PipelineConfig) -> Result<Vec<String>, SceneError> {
    match config.source.kind {
        SourceKind::Kitti => KittiRoot::new(&config.source.root).list_sequences(),
        SourceKind::Camera | SourceKind::Service | SourceKind::TestPattern => {
            Ok(vec![sequence_name(0)])
        }
    }
}
