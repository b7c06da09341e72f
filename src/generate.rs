//! The `generate` stage: a synthetic tactile dataset (the simulated sensor of the `sim`
//! crate) in the folder format of `sim::dataset` (`images/NNNNNN.png`, `targets.csv`,
//! `meta.json`; see `docs/dataset.md`). The output is byte-identical for the same seed
//! whatever the thread count.

use crate::error::{Result, StageError};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use shapes::Contour;
use sim::dataset::{ExistingOutput, GenerateConfig};
use sim::SimConfig;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The `generate` stage's settings (the command's flags).
#[derive(Debug, Clone, clap::Args)]
pub struct GenerateOptions {
    /// Number of samples, in [1, 10000000].
    #[arg(long, value_parser = crate::args::int_in(1usize, 10_000_000))]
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
    /// Worker threads (the output does not depend on it), in [1, 256].
    #[arg(long, default_value_t = 2, value_parser = crate::args::int_in(1usize, 256))]
    pub threads: usize,
    /// Overwrite a non-empty output folder (removes its images/*.png, targets.csv, meta.json).
    #[arg(long, conflicts_with = "resume")]
    pub force: bool,
    /// Complete an interrupted run in the output folder (same seed, count, shape, config).
    #[arg(long)]
    pub resume: bool,
    /// Named scenario of stick-slip friction and stimulus surface: `lab` (the default) or
    /// `ideal` (docs/scenarios.md); replaces the config's `scenario` key.
    #[arg(long, value_name = "NAME", value_parser = crate::args::scenario)]
    pub scenario: Option<sim::Scenario>,
}

/// The config of `--config FILE`, or the defaults.
pub fn load_config(path: Option<&Path>) -> Result<SimConfig> {
    load_config_in(path, None)
}

/// [`load_config`] with a scenario replacing the file's `scenario` key. With neither a
/// file nor a scenario: the defaults under [`sim::Scenario::DEFAULT`] (`lab`).
pub fn load_config_in(path: Option<&Path>, scenario: Option<sim::Scenario>) -> Result<SimConfig> {
    Ok(match (path, scenario) {
        (Some(p), _) => SimConfig::from_toml_file_in(p, scenario)?,
        (None, Some(s)) => SimConfig::for_scenario(s)?,
        (None, None) => SimConfig::for_scenario(sim::Scenario::DEFAULT)?,
    })
}

/// The object of `--shape SPEC`.
pub fn load_shape(spec: &str) -> Result<Arc<dyn Contour>> {
    shapes::load_shape(spec).map_err(|source| StageError::Shape {
        spec: spec.to_string(),
        source,
    })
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

/// What [`generate`] wrote, for its one-line summary.
#[derive(Debug, Clone)]
pub struct GenerateReport {
    /// The dataset folder.
    pub out: PathBuf,
    /// What the generator did (written, skipped, settle statistics).
    pub summary: sim::dataset::GenerateSummary,
    /// Wall time, s.
    pub seconds: f64,
}

impl std::fmt::Display for GenerateReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = &self.summary;
        write!(
            f,
            "wrote {} samples to {} ({} already present), {:.1} samples/s, {:.0} physics steps/sample",
            s.written,
            self.out.display(),
            s.skipped,
            s.written as f64 / self.seconds.max(1e-9),
            s.mean_steps
        )
    }
}

/// Generate the dataset `args` describe, with a progress bar on stderr.
pub fn generate(args: &GenerateOptions) -> Result<GenerateReport> {
    if args.samples == 0 {
        return Err(StageError::Flag("--samples must be ≥ 1, got 0".into()));
    }
    if args.threads == 0 {
        return Err(StageError::Flag("--threads must be ≥ 1, got 0".into()));
    }
    // Even --force replaces only a dataset, never a model or a run.
    crate::out_dir::check(&args.out, crate::out_dir::FolderKind::Dataset)?;
    let config = load_config_in(args.config.as_deref(), args.scenario)?;
    let shape = load_shape(&args.shape)?;
    let cfg = GenerateConfig {
        samples: args.samples,
        seed: args.seed,
        config,
    };
    let opts = sim::dataset::GenerateOptions {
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
    let summary = sim::dataset::generate(&cfg, shape, &args.out, &opts, &|| pb.inc(1))?;
    pb.finish_and_clear();
    let seconds = t0.elapsed().as_secs_f64();
    if summary.cap_hits > 0 {
        eprintln!(
            "warning: {} samples stopped at the settle step cap (settle.max_steps)",
            summary.cap_hits
        );
    }
    Ok(GenerateReport {
        out: args.out.clone(),
        summary,
        seconds,
    })
}
