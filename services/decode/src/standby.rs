//! The `.label` files and manifest rows of the frames the supervisor's standby publishes while
//! decode is silent (live mode, `flow.frame-deadline`): the same files decode writes for its own
//! DEGRADED frames, written from the supervisor process.

use flowssc_model::ModelConfig;
use flowssc_scene::kitti::{KittiRoot, frame_name, sequence_name};
use flowssc_stage::{
    Cause, ComputeKind, FieldError, Mode, PipelineConfig, SetupError, StandbySink,
};
use flowssc_wire::{FrameHeader, Stage};

use crate::files::{LabelWriter, WriteError};
use crate::manifest::{FrameStatus, Manifest};

/// Writes the standby's frames under `model.out`.
pub struct StandbyFiles {
    out: KittiRoot,
    grid: [usize; 3],
    labels: LabelWriter,
    manifest: Manifest,
}

impl StandbyFiles {
    /// The writer of a live `compute = "model"` pipeline with `flow.frame-deadline` and
    /// `model.out` (the ones with a standby that writes files); `None` otherwise.
    pub fn for_config(config: &PipelineConfig) -> Result<Option<Self>, SetupError> {
        let Some(out) = &config.model.out else {
            return Ok(None);
        };
        let standby = config.mode == Mode::Live && !config.flow.frame_deadline.is_zero();
        if config.compute != ComputeKind::Model || !standby {
            return Ok(None);
        }
        let cfg = ModelConfig::load(&config.model.config)
            .map_err(|e| SetupError::new(Stage::Decode, FieldError::new("model.config", e)))?;
        Ok(Some(Self {
            out: KittiRoot::new(out),
            grid: cfg.grid.size,
            labels: LabelWriter::new(cfg.grid.size).durable(config.model.fsync),
            manifest: Manifest::new(KittiRoot::new(out)).durable(config.model.fsync),
        }))
    }
}

impl StandbySink for StandbyFiles {
    fn publishing(&mut self, header: &FrameHeader, labels: &[u8]) -> Result<(), Cause> {
        Ok(self.write(header, labels)?)
    }
}

impl StandbyFiles {
    /// The `.label` and manifest row of a standby frame (a tombstone: the row alone).
    fn write(&mut self, header: &FrameHeader, labels: &[u8]) -> Result<(), WriteError> {
        let frame = u32::try_from(header.frame_id).map_err(|_| WriteError::frame_id(header))?;
        let (seq, frame) = (sequence_name(header.scene), frame_name(frame));
        if header.is_dropped() {
            self.manifest
                .record(&seq, &frame, FrameStatus::Dropped(header.reason()))?;
            return Ok(());
        }
        WriteError::check_degraded(header, self.grid)?;
        self.labels
            .write(&self.out.prediction_path(&seq, &frame), labels)?;
        self.manifest.record(&seq, &frame, FrameStatus::Degraded)?;
        Ok(())
    }
}
