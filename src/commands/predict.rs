//! `tactile-bench predict`: mean ± σ of x and yaw for tactile images, with the model's tuned
//! MC-dropout settings (or the paper's n = 13, p = 0.11 if it is not tuned).

use anyhow::Result;
use estimator::{DropoutPlacement, McConfig, Model};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Model folder written by `train`.
    #[arg(long)]
    pub model: PathBuf,
    /// Tactile images (128×128 8-bit gray PNG).
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    #[command(flatten)]
    pub mc: McArgs,
    /// Deterministic prediction only (no uncertainty).
    #[arg(long)]
    pub deterministic: bool,
}

/// MC-dropout settings that override the model's tuned ones (`predict`, `evaluate`).
#[derive(Debug, clap::Args)]
pub struct McArgs {
    /// MC samples (default: the tuned value).
    #[arg(long)]
    pub samples: Option<usize>,
    /// MC dropout rate p_MC in [0, 1) (default: the tuned value).
    #[arg(long)]
    pub p: Option<f64>,
    /// Dropout placement: head_only or every_block (default: the tuned one).
    #[arg(long)]
    pub placement: Option<DropoutPlacement>,
    /// Seed of the MC-dropout masks.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl McArgs {
    /// The model's tuned settings with these overrides, validated.
    pub fn resolve(&self, model: &Model) -> estimator::Result<McConfig> {
        let t = model.tuned_mc();
        McConfig::new(
            self.samples.unwrap_or(t.samples),
            self.p.unwrap_or(t.p),
            self.placement.unwrap_or(t.placement),
        )
    }
}

pub fn run(args: Args) -> Result<()> {
    crate::commands::train::quiet_candle_threads();
    let model = Model::load(&args.model)?;
    let mc = args.mc.resolve(&model)?;
    let mut pred = model.uncertain(mc, args.mc.seed);
    for path in &args.images {
        let px = estimator::data::load_image(path)?;
        let p = if args.deterministic {
            model.predict_pixels(&[&px])?[0]
        } else {
            pred.predict_pixels(&[&px])?[0]
        };
        println!(
            "{}: x = {:.3} ± {:.3} mm, yaw = {:.2} ± {:.2}°",
            path.display(),
            p.x_mm,
            p.var_x_mm2.sqrt(),
            p.yaw_deg,
            p.var_yaw_deg2.sqrt()
        );
    }
    Ok(())
}
