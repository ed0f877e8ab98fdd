//! `flowssc gen-config`: prints the default pipeline config (`config/pipeline.toml`).

use anyhow::Result;
use clap::Args;

/// Arguments of `flowssc gen-config` (none).
#[derive(Debug, Args)]
pub struct GenConfigArgs {}

/// Prints the default pipeline config to standard output.
pub fn run(_args: GenConfigArgs) -> Result<()> {
    print!("{}", flowssc_stage::default_config_text());
    Ok(())
}
