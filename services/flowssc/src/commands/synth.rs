//! `flowssc synth` (under construction: its owner replaces this file).

/// Arguments of `flowssc synth`.
#[derive(clap::Args)]
pub struct SynthArgs {}

/// Runs the subcommand.
pub fn run(_args: SynthArgs) -> anyhow::Result<()> {
    anyhow::bail!("this subcommand is not built yet")
}
