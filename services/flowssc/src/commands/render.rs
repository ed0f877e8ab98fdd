//! `flowssc render` (under construction: its owner replaces this file).

/// Arguments of `flowssc render`.
#[derive(clap::Args)]
pub struct RenderArgs {}

/// Runs the subcommand.
pub fn run(_args: RenderArgs) -> anyhow::Result<()> {
    anyhow::bail!("this subcommand is not built yet")
}
