//! `tactile-bench evaluate`: offline evaluation on the model's test split, with Kalman
//! filtering (paper Fig. 4; [`tactile_bench::evaluate`]).

use anyhow::Result;
use tactile_bench::evaluate::{evaluate, EvaluateOptions};

/// Arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub options: EvaluateOptions,
}

pub fn run(args: Args) -> Result<()> {
    let offline = evaluate(&args.options)?;
    let json = args.options.out.join("offline.json");
    println!("{offline}; wrote {}", json.display());
    Ok(())
}
