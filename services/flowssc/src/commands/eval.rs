//! `flowssc eval` (under construction: its owner replaces this file).

/// Arguments of `flowssc eval`.
#[derive(clap::Args)]
pub struct EvalArgs {}

/// Runs the subcommand.
pub fn run(_args: EvalArgs) -> anyhow::Result<()> {
    anyhow::bail!("this subcommand is not built yet")
}
