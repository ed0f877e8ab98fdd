//! `flowssc init-weights`: deterministic random weights for a model config.

use std::path::PathBuf;

use anyhow::Context;
use flowssc_model::init::write_init_weights;
use flowssc_model::{ModelConfig, StoredDtype, WeightFile};

/// Stored element type of the written file.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum DtypeArg {
    /// 32-bit float.
    F32,
    /// bfloat16.
    Bf16,
    /// IEEE half.
    F16,
}

/// Arguments of `flowssc init-weights`.
#[derive(clap::Args)]
pub struct InitWeightsArgs {
    /// Preset name (tiny, edge, paper) or path to a model TOML file.
    #[arg(long)]
    pub config: String,
    /// Seed of the random draw (same seed, same bits).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output safetensors file.
    #[arg(long)]
    pub out: PathBuf,
    /// Stored element type.
    #[arg(long, value_enum, default_value_t = DtypeArg::F32)]
    pub dtype: DtypeArg,
}

/// Runs the subcommand.
pub fn run(args: InitWeightsArgs) -> anyhow::Result<()> {
    let cfg = ModelConfig::load(&args.config)
        .with_context(|| format!("loading model config `{}`", args.config))?;
    let dtype = match args.dtype {
        DtypeArg::F32 => StoredDtype::F32,
        DtypeArg::Bf16 => StoredDtype::Bf16,
        DtypeArg::F16 => StoredDtype::F16,
    };
    write_init_weights(&cfg, args.seed, dtype, &args.out)?;
    // Read back through the loader: the file we hand out must pass its own validation.
    WeightFile::open_validated(&args.out, &cfg)?;
    tracing::info!(config = %cfg.name, seed = args.seed, out = %args.out.display(), "wrote random weights");
    Ok(())
}
