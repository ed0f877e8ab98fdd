//! `flowssc init_weights` (under construction: its owner replaces this file).

/// Arguments of `flowssc init_weights`.
#[derive(clap::Args)]
pub struct InitWeightsArgs {}

/// Runs the subcommand.
pub fn run(_args: InitWeightsArgs) -> anyhow::Result<()> {
    anyhow::bail!("this subcommand is not built yet")
}
