//! `flowssc run`: the multi-process pipeline over a KITTI-layout dataset. Starts the supervisor
//! (in this process), which spawns the four stage processes; the decode stage writes
//! `OUT/sequences/SS/predictions/NNNNNN.label` exactly as `flowssc infer` does and prints each
//! frame's stage latencies and a summary. Exits 0 once every frame is written (dataset mode).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use crate::exit::DroppedFrames;
use clap::Args;
use flowssc_model::config::DtypeChoice;
use flowssc_stage::{ComputeKind, Mode, PipelineConfig, RunDir, SourceKind};
use flowssc_supervisor::RunOutcome;

use super::stage::supervise;

/// Arguments of `flowssc run` (flags override the config file).
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Pipeline config file; without one (and no `config/pipeline.toml`), the defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// KITTI-layout root with `sequences/SS/image_2/*.png` and `calib.txt` (`source.root`).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Output root for `OUT/sequences/SS/predictions/NNNNNN.label` (`model.out`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Model config: a preset (tiny, edge, paper) or a TOML file (`model.config`).
    #[arg(long)]
    pub model: Option<String>,
    /// Weights (safetensors); default: deterministic random weights (seed 0) (`model.weights`).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Another method's predictions as the coarse input (`model.coarse-from`).
    #[arg(long)]
    pub coarse_from: Option<PathBuf>,
    /// The `--coarse-from` `.label` files hold class indices 0..19 instead of original ids.
    #[arg(long)]
    pub coarse_class_indices: bool,
    /// Sampler steps (a power of two, 1 to 128); default: the model config's (`model.steps`).
    #[arg(long, value_parser = crate::args::parse_steps)]
    pub steps: Option<u32>,
    /// Noise seed (`model.seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// iceoryx2 service prefix (`transport.prefix`), so several pipelines never collide.
    #[arg(long)]
    pub prefix: Option<String>,
    /// Also write a picture per frame to `OUT/sequences/SS/render/NNNNNN.png` (`model.png`).
    #[arg(long)]
    pub png: bool,
    /// Runtime dtype of every stage (`auto`: bf16 where the CPU has avx512_bf16, f32
    /// elsewhere; `f32`; `bf16`) (`model.dtype`); default: the model config's.
    #[arg(long, value_parser = DtypeChoice::parse)]
    pub dtype: Option<DtypeChoice>,
    /// `fsync` every output file and manifest row before the frame counts as written
    /// (`model.fsync`), so the output survives a power loss. Slower.
    #[arg(long)]
    pub fsync: bool,
}

const DEFAULT_CONFIG: &str = "config/pipeline.toml";

/// Runs the subcommand.
pub fn run(args: RunArgs) -> Result<()> {
    let (mut config, origin) = match &args.config {
        Some(path) => (PipelineConfig::from_file(path)?, path.clone()),
        None if std::path::Path::new(DEFAULT_CONFIG).exists() => {
            let path = PathBuf::from(DEFAULT_CONFIG);
            (PipelineConfig::from_file(&path)?, path)
        }
        None => (PipelineConfig::default(), PathBuf::from("<defaults>")),
    };
    if let Some(data) = args.data {
        config.source.kind = SourceKind::Kitti;
        config.source.root = data;
    }
    let m = &mut config.model;
    if let Some(out) = args.out {
        m.out = Some(out);
    }
    if let Some(model) = args.model {
        m.config = model;
    }
    if let Some(weights) = args.weights {
        m.weights = Some(weights);
    }
    if let Some(dir) = args.coarse_from {
        m.coarse_from = Some(dir);
    }
    m.coarse_class_indices |= args.coarse_class_indices;
    m.png |= args.png;
    m.fsync |= args.fsync;
    if let Some(steps) = args.steps {
        m.steps = steps;
    }
    if let Some(seed) = args.seed {
        m.seed = seed;
    }
    if let Some(dtype) = args.dtype {
        m.dtype = Some(dtype.name().to_owned());
    }
    if let Some(prefix) = args.prefix {
        config.transport.prefix = prefix;
    }
    if config.compute != ComputeKind::Model {
        bail!(
            "{}: flowssc run needs compute = \"model\"",
            origin.display()
        );
    }
    if config.model.png && config.model.out.is_none() {
        bail!(
            "{}: --png (model.png) needs an output root (--out, model.out)",
            origin.display()
        );
    }
    config.validate(&origin)?;
    let mut model = flowssc_model::ModelConfig::load(&config.model.config)
        .with_context(|| format!("model.config: loading `{}`", config.model.config))?;
    if let Some(dtype) = &config.model.dtype {
        model.runtime.dtype = DtypeChoice::parse(dtype)?;
    }
    println!(
        "model {}: runtime dtype {}",
        model.name,
        model.runtime_dtype_text()
    );
    if config.source.kind == SourceKind::Kitti {
        crate::args::check_input_root(&config.source.root, "--data (source.root)")
            .map_err(anyhow::Error::msg)?;
    }
    // The stages read the effective config from a file of this run's own, in a directory only
    // this user can enter (removed when the run ends).
    let run_dir = RunDir::create("run").context("creating the run's private directory")?;
    let path = run_dir.path().join("pipeline.toml");
    std::fs::write(&path, config.to_toml())
        .with_context(|| format!("writing the run's config {}", path.display()))?;
    // A live pipeline (e.g. a looping camera) runs until SIGINT/SIGTERM: that is its normal end.
    let live = config.mode == Mode::Live;
    let report = supervise(config, path);
    drop(run_dir);
    let report = report?;
    // The run's summary: frames in / out / degraded / dropped per reason, restarts per stage.
    print!("{report}");
    match report.outcome {
        RunOutcome::Finished if !live && report.frames_in() > 0 && report.frames_out() == 0 => {
            bail!(
                "none of the {} frames was written (the report above counts the reasons; the warnings name each file)",
                report.frames_in()
            )
        }
        RunOutcome::Finished if !live && report.frames.frames_dropped() > 0 => Err(DroppedFrames {
            dropped: report.frames.frames_dropped(),
            frames: report.frames_in(),
        }
        .into()),
        RunOutcome::Finished => Ok(()),
        RunOutcome::Stopped if live => Ok(()),
        RunOutcome::Stopped => bail!("pipeline stopped before every frame was written"),
    }
}
