//! `flowssc model_info` (under construction: its owner replaces this file).

/// Arguments of `flowssc model_info`.
#[derive(clap::Args)]
pub struct ModelInfoArgs {}

/// Runs the subcommand.
pub fn run(_args: ModelInfoArgs) -> anyhow::Result<()> {
    anyhow::bail!("this subcommand is not built yet")
}
