//! `tactile-bench tune`: sweep the MC-dropout rate p_MC on the validation split by Gaussian
//! NLL (paper Fig. 6) and store the best in the model folder ([`tactile_bench::tune`]).

use anyhow::Result;
use tactile_bench::tune::{tune, TuneOptions};

/// Arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub options: TuneOptions,
}

pub fn run(args: Args) -> Result<()> {
    println!("{}", tune(&args.options)?);
    Ok(())
}
