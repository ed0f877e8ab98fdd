//! `flowssc stage <role> --config FILE` (hidden): one process of the multi-process pipeline.
//! The supervisor role spawns the four stage roles as `flowssc stage <stage> --config FILE`
//! from this same binary; `flowssc run` (later) wraps the supervisor role.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use flowssc_supervisor::{
    ComputeKind, Launcher, PipelineConfig, RunOutcome, StageExit, Supervisor,
    apply_stage_resources, exit_with_parent, run_test_stage, supervisor_pid,
};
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
        Role::Supervisor => return supervise(config, args.config),
        Role::Ingest => Stage::Ingest,
        Role::Coarse => Stage::Coarse,
        Role::Refine => Stage::Refine,
        Role::Decode => Stage::Decode,
    };
    if let Some(pid) = supervisor_pid() {
        exit_with_parent(pid)?;
    }
    apply_stage_resources(config.stages.get(stage))?;
    let exit = match config.compute {
        ComputeKind::TestTransform => run_test_stage(&config, stage)?,
        ComputeKind::Model => bail!(
            "{}: compute = \"model\": the model stages are not wired into the pipeline yet; \
             use compute = \"test-transform\" (test only)",
            args.config.display()
        ),
    };
    tracing::debug!(%stage, ?exit, "stage exit");
    if exit == StageExit::Orphaned {
        bail!("stage {stage}: supervisor is gone");
    }
    Ok(())
}

fn supervise(config: PipelineConfig, config_path: PathBuf) -> Result<()> {
    let exe = std::env::current_exe().context("cannot find the flowssc executable")?;
    let launcher = Launcher {
        exe,
        args: vec!["stage".into()],
        config_path,
    };
    match Supervisor::new(config, launcher).run()? {
        RunOutcome::Finished => tracing::info!("pipeline finished"),
        RunOutcome::Stopped => tracing::info!("pipeline stopped"),
    }
    Ok(())
}
