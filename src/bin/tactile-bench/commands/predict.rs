//! `tactile-bench predict`: mean ± σ of x and yaw for tactile images, with the model's tuned
//! MC-dropout settings (or the paper's n = 13, p = 0.11 if it is not tuned).

use anyhow::Result;
use estimator::Model;
use std::path::PathBuf;
use tactile_bench::evaluate::McOverrides;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Model folder written by `train`.
    #[arg(long)]
    pub model: PathBuf,
    /// Tactile images (128×128 8-bit gray PNG).
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    #[command(flatten)]
    pub mc: McOverrides,
    /// Deterministic prediction only (no uncertainty).
    #[arg(long)]
    pub deterministic: bool,
}

pub fn run(args: Args) -> Result<()> {
    tactile_bench::train::quiet_candle_threads();
    let model = Model::load(&args.model)?;
    let mc = args.mc.resolve(&model)?;
    if let Some(note) = args
        .mc
        .untuned_note(&model, &args.model)
        .filter(|_| !args.deterministic)
    {
        eprintln!("{note}");
    }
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
