//! `tactile-bench generate --samples N --seed S --out DIR [--shape …] [--config FILE]
//! [--threads T] [--force | --resume]`: a synthetic tactile dataset (design.md §3) in the
//! folder format of `sim::dataset` (`images/NNNNNN.png`, `targets.csv`, `meta.json`).
//! The output is byte-identical for the same seed whatever `--threads`.

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use shapes::Contour;
use sim::dataset::{generate, ExistingOutput, GenerateConfig, GenerateOptions};
use sim::SimConfig;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Number of samples (≥ 1).
    #[arg(long)]
    pub samples: usize,
    /// Master seed; sample i is seeded from (seed, i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Object: disk, clover, teardrop, or the path of an x_mm,y_mm CSV outline.
    #[arg(long, default_value = "disk")]
    pub shape: String,
    /// Simulator config (TOML; see configs/sim-default.toml). Defaults when omitted.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Worker threads (the output does not depend on it).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Overwrite a non-empty output folder (removes its images/*.png, targets.csv, meta.json).
    #[arg(long, conflicts_with = "resume")]
    pub force: bool,
    /// Complete an interrupted run in the output folder (same seed, count, shape, config).
    #[arg(long)]
    pub resume: bool,
}

/// The config of `--config FILE`, or the defaults.
pub fn load_config(path: Option<&Path>) -> Result<SimConfig> {
    Ok(match path {
        Some(p) => SimConfig::from_toml_file(p)?,
        None => SimConfig::default(),
    })
}

/// The object of `--shape SPEC`.
pub fn load_shape(spec: &str) -> Result<Arc<dyn Contour>> {
    shapes::load_shape(spec).with_context(|| format!("--shape {spec}"))
}

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub fn progress_bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    if let Ok(style) = ProgressStyle::with_template(
        "{msg} [{elapsed_precise}] {wide_bar} {pos}/{len} ({per_sec}, eta {eta})",
    ) {
        pb.set_style(style);
    }
    pb.set_message(what.to_string());
    pb
}

pub fn run(args: Args) -> Result<()> {
    if args.samples == 0 {
        anyhow::bail!("--samples must be ≥ 1, got 0");
    }
    if args.threads == 0 {
        anyhow::bail!("--threads must be ≥ 1, got 0");
    }
    let config = load_config(args.config.as_deref())?;
    let shape = load_shape(&args.shape)?;
    let cfg = GenerateConfig {
        samples: args.samples,
        seed: args.seed,
        config,
    };
    let opts = GenerateOptions {
        threads: args.threads,
        existing: if args.force {
            ExistingOutput::Overwrite
        } else if args.resume {
            ExistingOutput::Resume
        } else {
            ExistingOutput::Refuse
        },
    };
    let pb = progress_bar(args.samples as u64, "generate");
    let t0 = std::time::Instant::now();
    let summary = generate(&cfg, shape, &args.out, &opts, &|| pb.inc(1))?;
    pb.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "wrote {} samples to {} ({} already present), {:.1} samples/s, {:.0} physics steps/sample",
        summary.written,
        args.out.display(),
        summary.skipped,
        summary.written as f64 / secs.max(1e-9),
        summary.mean_steps
    );
    if summary.cap_hits > 0 {
        eprintln!(
            "warning: {} samples stopped at the settle step cap (settle.max_steps)",
            summary.cap_hits
        );
    }
    Ok(())
}
