//! `tactile-bench train`: train the pose network on a dataset folder
//! ([`tactile_bench::train`]).
//!
//! Writes MODEL_DIR/{model.safetensors, model.json, split.json, train_log.csv, last.*}.
//! Settings come from the defaults of `estimator::TrainConfig`, then `--config FILE` (TOML,
//! the same field names; `[net]` and `[adf]` tables), then the flags.

use anyhow::Result;
use tactile_bench::train::{train, TrainOptions};

/// Arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub options: TrainOptions,
}

pub fn run(args: Args) -> Result<()> {
    println!("{}", train(&args.options)?);
    Ok(())
}
