//! The FlowSSC pipeline's process framework.
//!
//! * [`PipelineConfig`]: `config/pipeline.toml` (kebab-case, unknown keys rejected).
//! * Stage runtime: [`run_transform`] runs a [`StageCompute`] (coarse, refine, decode) and
//!   [`run_ingest`] a [`FrameSource`] as one process each, blocking on iceoryx2 events.
//! * [`Supervisor`]: spawns, watches, restarts and stops the stage processes.
//! * [`test_transform`]: TEST ONLY deterministic stand-ins for the models.
//!
//! Process layout: the single `flowssc` binary is every process; the supervisor starts
//! `flowssc stage <name> --config <file>` for each stage (see [`Launcher`]).

mod account;
mod claim;
mod compute;
mod config;
mod degrade;
mod fallback;
mod health;
mod ingest;
mod launch;
mod order;
mod process;
mod report;
mod runtime;
pub mod socket_runtime;
mod supervise;
pub mod test_transform;

pub use account::UNKNOWN_FRAME_ID;
pub use claim::{ClaimError, OutputClaim, claim_path};
pub use compute::{ComputeError, FrameSource, SetupError, StageCompute};
pub use config::{
    ComputeKind, ConfigError, FlowConfig, Mode, ModelSection, PipelineConfig, SourceConfig,
    SourceKind, StageConfig, StagesConfig, SupervisorConfig, default_config_text,
};
pub use fallback::StandbySink;
pub use health::HealthReporter;
pub use ingest::{RESUME_AT_ENV, run_ingest};
pub use launch::Launcher;
pub use order::{Gap, GapCounter, OrderGate};
pub use process::{
    ProcessError, SUPERVISOR_PID_ENV, apply_stage_resources, exit_with_parent, supervisor_pid,
};
pub use report::{FrameTotals, ProcessFigures, RunReport, StageReport};
pub use runtime::{STAGE_EXIT_OUTPUT_REFUSED, StageError, StageExit, node_name, run_transform};
pub use supervise::{RunOutcome, SuperviseError, Supervisor};

use flowssc_wire::{CoarseHop, ImageHop, LabelsHop, LatentHop, Stage};

/// Runs `stage` with the TEST ONLY transform / test-pattern source of [`test_transform`].
pub fn run_test_stage(config: &PipelineConfig, stage: Stage) -> Result<StageExit, StageError> {
    use test_transform::faults::{Faulty, FaultySource};
    use test_transform::{HashTransform, TestPatternSource};
    let t = &config.transport;
    let f = &config.test_faults;
    match stage {
        Stage::Ingest => run_ingest(
            config,
            FaultySource::new(
                f,
                TestPatternSource::new(config.source.frames, config.source.image_shape),
            ),
        ),
        Stage::Coarse => run_transform(
            config,
            stage,
            Faulty::new(
                f,
                stage,
                HashTransform::<ImageHop, CoarseHop>::new(stage, t.coarse.max_len),
            ),
        ),
        Stage::Refine => run_transform(
            config,
            stage,
            Faulty::new(
                f,
                stage,
                HashTransform::<CoarseHop, LatentHop>::new(stage, t.latent.max_len),
            ),
        ),
        Stage::Decode => run_transform(
            config,
            stage,
            Faulty::new(
                f,
                stage,
                HashTransform::<LatentHop, LabelsHop>::new(stage, t.labels.max_len),
            ),
        ),
    }
}
