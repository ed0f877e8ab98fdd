//! The FlowSSC stage framework: what every pipeline process is built on. It depends on the
//! wire layer only; the stages (ingest, coarse, refine, decode) and the supervisor build on it.
//!
//! * [`PipelineConfig`]: `config/pipeline.toml` (kebab-case, unknown keys rejected).
//! * [`StageCompute`] / [`FrameSource`]: what a stage computes; [`StandbySink`]: where the
//!   supervisor's standby writes its frames.
//! * [`run_transform`] (`runtime.rs`) runs a [`StageCompute`] and [`run_ingest`] (`ingest.rs`) a
//!   [`FrameSource`] as one process each, blocking on iceoryx2 events: credits, order, health
//!   ([`HealthReporter`]), accounting, the output claim ([`OutputClaim`]) and the live-mode
//!   DEGRADED fallback ([`Fallback`], `degrade.rs`). Every received header passes
//!   [`Admission`] (`admit.rs`) before its payload is touched.
//! * Process set-up: [`apply_stage_resources`], [`exit_with_parent`]; private run state on
//!   disk: [`RunDir`], [`user_cache_dir`].
//! * The TEST ONLY stand-ins (`compute = "test-transform"`, `source.kind = "test-pattern"`)
//!   live in `flowssc-testkit`; without the `test-kit` feature a config naming them is refused.

mod account;
mod admit;
mod claim;
mod compute;
mod config;
mod degrade;
mod health;
mod ingest;
mod order;
mod poison;
mod private_dir;
mod process;
mod runtime;

pub use account::{MAX_GAP_TOMBSTONES, UNKNOWN_FRAME_ID, bounded_gap};
pub use admit::{Admission, HeaderFault};
pub use claim::{ClaimError, OutputClaim, RUN_DIR_ENV, claim_path, run_dir_from_env};
pub use compute::{
    Cause, ComputeError, FieldError, FrameSource, SetupError, SourceListener, StageCompute,
    StandbySink,
};
pub use config::{
    ComputeKind, ConfigError, FlowConfig, Mode, ModelSection, PipelineConfig, SourceConfig,
    SourceKind, StageConfig, StagesConfig, SupervisorConfig, default_config_text,
};
pub use degrade::Fallback;
pub use health::{HealthReporter, RESTARTS_ENV};
pub use ingest::{RESUME_AT_ENV, run_ingest};
pub use order::{Gap, GapCounter, OrderGate};
pub use poison::{parse_poison, poison_path, read_poison, write_poison};
pub use private_dir::{RunDir, is_private, user_cache_dir};
pub use process::{
    ProcessError, SUPERVISOR_PID_ENV, apply_stage_resources, exit_with_parent, supervisor_pid,
};
pub use runtime::{
    STAGE_EXIT_OUTPUT_REFUSED, StageError, StageExit, node_name, run_transform, waitset_error,
};
