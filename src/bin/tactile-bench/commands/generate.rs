//! `tactile-bench generate --samples N --seed S --out DIR [--shape …] [--config FILE]
//! [--threads T] [--force | --resume]`: a synthetic tactile dataset
//! ([`tactile_bench::generate`]).

use anyhow::Result;
use tactile_bench::generate::{generate, GenerateOptions};

/// Arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub options: GenerateOptions,
}

pub fn run(args: Args) -> Result<()> {
    println!("{}", generate(&args.options)?);
    Ok(())
}
