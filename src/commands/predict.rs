//! `tactile-bench predict` (being built: see the open issues).

/// Arguments (none yet).
#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("'predict' is not built yet")
}
