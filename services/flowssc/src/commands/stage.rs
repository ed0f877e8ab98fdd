//! `flowssc stage <role> --config FILE` (hidden): one process of the multi-process pipeline.
//! The supervisor role spawns the four stage roles as `flowssc stage <stage> --config FILE`
//! from this same binary; `flowssc run` wraps the supervisor role.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use flowssc_coarse::ModelCoarse;
use flowssc_decode::ModelDecode;
use flowssc_ingest::{CameraSource, KittiSource, ServiceSource};
use flowssc_model::{ModelConfig, WeightFile};
use flowssc_refine::ModelRefine;
use flowssc_stage::{
    ComputeKind, FrameSource, Mode, PipelineConfig, RunDir, STAGE_EXIT_OUTPUT_REFUSED, SourceKind,
    StageCompute, StageError, StageExit, apply_stage_resources, exit_with_parent, run_ingest,
    run_transform, supervisor_pid,
};
use flowssc_supervisor::{Launcher, RunOutcome, RunReport, Supervisor};

use crate::engine::resolve_weights;
use flowssc_wire::Stage;

/// The process roles of the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Role {
    /// Reads frames and publishes images.
    Ingest,
    /// Image -> coarse labels.
    Coarse,
    /// Coarse labels -> refined latent.
    Refine,
    /// Latent -> refined labels (the output service).
    Decode,
    /// Spawns and supervises the four stages.
    Supervisor,
}

/// Arguments of `flowssc stage`.
#[derive(Debug, Args)]
pub struct StageArgs {
    /// The process role.
    #[arg(value_enum)]
    pub role: Role,
    /// Pipeline config file.
    #[arg(long, default_value = "config/pipeline.toml")]
    pub config: PathBuf,
}

/// Runs one pipeline process.
pub fn run(args: StageArgs) -> Result<()> {
    let config = PipelineConfig::from_file(&args.config)?;
    let stage = match args.role {
        Role::Supervisor => {
            let report = supervise(config, args.config)?;
            tracing::info!("run report:\n{report}");
            print!("{report}");
            return Ok(());
        }
        Role::Ingest => Stage::Ingest,
        Role::Coarse => Stage::Coarse,
        Role::Refine => Stage::Refine,
        Role::Decode => Stage::Decode,
    };
    if let Some(pid) = supervisor_pid() {
        exit_with_parent(pid)?;
    }
    apply_stage_resources(config.stages.get(stage))?;
    let result = match config.compute {
        // External producers' frames, whatever the stages compute.
        _ if stage == Stage::Ingest && config.source.kind == SourceKind::Service => {
            service_ingest(&config)
        }
        ComputeKind::TestTransform => run_test_stage(&config, stage),
        // Its errors name the stage and the user's file; the config path is the run's own.
        ComputeKind::Model => run_model_stage(&config, stage),
    };
    let exit = match result {
        Ok(exit) => exit,
        Err(err) => {
            if let Some(refused @ StageError::OutputRefused { .. }) = err.downcast_ref() {
                // Not a crash to restart from: the supervisor stops the run on this status.
                eprintln!("error: {refused}");
                std::process::exit(STAGE_EXIT_OUTPUT_REFUSED);
            }
            return Err(err);
        }
    };
    tracing::debug!(%stage, ?exit, "stage exit");
    if exit == StageExit::Orphaned {
        bail!("stage {stage}: supervisor is gone");
    }
    Ok(())
}

/// Runs `stage` with the FlowSSC models (`compute = "model"`).
fn run_model_stage(config: &PipelineConfig, stage: Stage) -> Result<StageExit> {
    if config.source.kind == SourceKind::TestPattern {
        bail!(
            "compute = \"model\" needs source.kind = \"kitti\", \"camera\" or \"service\" (camera frames with calibration)"
        );
    }
    let t = &config.transport;
    let s = &config.source;
    Ok(match stage {
        Stage::Ingest if s.kind == SourceKind::Camera => ingest(
            config,
            CameraSource::new(&s.root, s.repeat, s.frames, t.image.max_len)?,
        )?,
        Stage::Ingest => ingest(config, kitti_source(config, s.frames)?)?,
        Stage::Coarse => transform(config, stage, ModelCoarse::new(config)?)?,
        Stage::Refine => transform(config, stage, ModelRefine::new(config)?)?,
        Stage::Decode => transform(config, stage, ModelDecode::new(config)?)?,
    })
}

/// Runs the ingest loop over the frames external producers publish (`source.kind =
/// "service"`).
fn service_ingest(config: &PipelineConfig) -> Result<StageExit> {
    let camera = config
        .source
        .camera
        .as_deref()
        .context("source.kind = \"service\" needs source.camera")?;
    let source = ServiceSource::new(camera, config.transport.image.max_len, config.flow.checksum)?;
    match config.mode {
        Mode::Dataset => ingest(config, source.lossless(config.flow.window)),
        Mode::Live => ingest(config, source),
    }
}

/// Runs a model stage's compute; with the test kit, inside the faults of the run's faults file.
fn transform<C: StageCompute>(
    config: &PipelineConfig,
    stage: Stage,
    compute: C,
) -> Result<StageExit> {
    #[cfg(feature = "test-kit")]
    let compute = flowssc_testkit::faults::Faulty::new(&test_faults()?, stage, compute);
    Ok(run_transform(config, stage, compute)?)
}

/// Runs the ingest loop over `source`; with the test kit, inside the run's ingest faults.
fn ingest<S: FrameSource>(config: &PipelineConfig, source: S) -> Result<StageExit> {
    #[cfg(feature = "test-kit")]
    let source = flowssc_testkit::faults::FaultySource::new(&test_faults()?, source);
    Ok(run_ingest(config, source)?)
}

/// TEST ONLY: the faults of the file `FLOWSSC_TEST_FAULTS` names (none when unset).
#[cfg(feature = "test-kit")]
fn test_faults() -> Result<flowssc_testkit::TestFaults> {
    Ok(flowssc_testkit::TestFaults::from_env()?)
}

/// TEST ONLY: `stage` with the test kit's hash transform / test pattern (`compute =
/// "test-transform"`).
#[cfg(feature = "test-kit")]
fn run_test_stage(config: &PipelineConfig, stage: Stage) -> Result<StageExit> {
    Ok(flowssc_testkit::run_test_stage(
        config,
        stage,
        &test_faults()?,
    )?)
}

/// Builds without the test kit refuse `compute = "test-transform"` when the config is read,
/// so this is reached only by a config that skipped validation.
#[cfg(not(feature = "test-kit"))]
fn run_test_stage(_config: &PipelineConfig, stage: Stage) -> Result<StageExit> {
    bail!("stage {stage}: compute = \"test-transform\" needs a build with the test-kit feature")
}

/// The KITTI source a pipeline config describes (root, at most `frames` frames or all of them
/// with 0, and its image-size rule: `source.exact-image-shape` or each sequence's first frame).
/// The ingest stage, `bench pipeline`'s other layouts and the soak's reference chain all read
/// frames through it, so they refuse the same frames.
pub(crate) fn kitti_source(config: &PipelineConfig, frames: u64) -> Result<KittiSource> {
    let s = &config.source;
    let mut source = KittiSource::new(&s.root, frames, config.transport.image.max_len)?;
    if let (true, [_, height, width]) = (s.exact_image_shape, s.image_shape) {
        source = source.with_exact_size(width as u32, height as u32);
    }
    Ok(source)
}

/// Supervises the pipeline of the config file `config_path` until it finishes or is stopped.
/// With `compute = "model"` and no `model.weights`, the deterministic random weights are
/// resolved here, once, and the stages get a config naming them (so every stage agrees).
pub fn supervise(mut config: PipelineConfig, mut config_path: PathBuf) -> Result<RunReport> {
    let mut resolved = None;
    if config.compute == ComputeKind::Model {
        // Everything a stage would refuse is checked here, before any process starts serving.
        let cfg = ModelConfig::load(&config.model.config)
            .with_context(|| format!("model.config: loading `{}`", config.model.config))?;
        if let Some(weights) = &config.model.weights {
            WeightFile::open_validated(weights, &cfg)
                .with_context(|| format!("model.weights: {} is unusable", weights.display()))?;
        } else {
            config.model.weights = Some(resolve_weights(&cfg, None)?);
            let dir = RunDir::create("pipeline").context("creating the run's private directory")?;
            let path = dir.path().join("pipeline.toml");
            std::fs::write(&path, config.to_toml())
                .with_context(|| format!("writing the resolved config {}", path.display()))?;
            config_path = path;
            resolved = Some(dir);
        }
    }
    let outcome = supervise_file(config, config_path);
    drop(resolved);
    outcome
}

fn supervise_file(config: PipelineConfig, config_path: PathBuf) -> Result<RunReport> {
    let exe = std::env::current_exe().context("cannot find the flowssc executable")?;
    let launcher = Launcher {
        exe,
        args: vec!["stage".into()],
        config_path,
    };
    // Live mode with a frame deadline: the standby's DEGRADED frames get `.label` files too.
    let standby_files = flowssc_decode::StandbyFiles::for_config(&config)?;
    let mut supervisor = Supervisor::new(config, launcher);
    if let Some(files) = standby_files {
        supervisor = supervisor.with_standby_sink(Box::new(files));
    }
    let report = supervisor.run_reporting()?;
    match report.outcome {
        RunOutcome::Finished => tracing::info!("pipeline finished"),
        RunOutcome::Stopped => tracing::info!("pipeline stopped"),
    }
    Ok(report)
}
