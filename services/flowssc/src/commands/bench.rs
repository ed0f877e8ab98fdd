//! `flowssc bench` (under construction: its owner replaces this file).

/// Arguments of `flowssc bench`.
#[derive(clap::Args)]
pub struct BenchArgs {}

/// Runs the subcommand.
pub fn run(_args: BenchArgs) -> anyhow::Result<()> {
    anyhow::bail!("this subcommand is not built yet")
}
