//! `tactile-bench shapes` (being built: see the open issues).

/// Arguments (none yet).
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("'shapes' is not built yet")
}
