//! `tactile-bench reproduce`: regenerate the paper's results into one folder
//! ([`tactile_bench::reproduce`]).

use anyhow::Result;
use tactile_bench::reproduce::{reproduce, ReproduceOptions};

/// Arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub options: ReproduceOptions,
}

pub fn run(args: Args) -> Result<()> {
    reproduce(&args.options)
}
