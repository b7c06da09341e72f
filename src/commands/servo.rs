//! `tactile-bench servo`: one closed-loop run around a shape.
//!
//! Starts on the contour at arc length 0 with edge pose (0 mm, 0°) (configurable under
//! `[servo]` in `--config`), follows the edge once around with the estimator (the network in
//! `--model`, or the simulator's oracle), with or without the Kalman filter, and writes into
//! `--out`: `config.toml` (the resolved run config), `trajectory.csv` (one row per step:
//! `step,x_mm,y_mm,yaw_deg`, the true edge pose, raw and filtered estimates with variances,
//! progress and step latency), `trajectory.png` (contour and sensor path) and, last,
//! `metrics.json` (the keys of `tactile-bench metrics` plus `status`, `steps`,
//! `mean_step_ms` and the estimators' errors against the truth). On a robot or estimator
//! failure the trajectory so far is saved and the error is reported (exit 2).
//!
//! `--config FILE` is a job config (see `configs/quick.toml` for every key, one value each);
//! flags override its top-level keys.

use crate::experiment::{BackendChoice, EstimatorChoice, FilterChoice, JobConfig, ModelCache};
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Model folder (from `train`/`tune`); needed with the default `--estimator net`.
    #[arg(long, value_name = "MODEL_DIR")]
    pub model: Option<PathBuf>,
    /// disk, clover, teardrop, or the path of an x_mm,y_mm outline CSV.
    #[arg(long)]
    pub shape: Option<String>,
    /// Kalman-filter the estimates (`kalman`, the default) or use them raw (`none`).
    #[arg(long, value_enum)]
    pub filter: Option<FilterChoice>,
    /// Master seed: image noise, MC-dropout masks and oracle noise derive from it (default 0).
    #[arg(long)]
    pub seed: Option<u64>,
    /// A job config TOML (single values); flags override it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Where the estimates come from: the network (`net`, default) or the oracle.
    #[arg(long, value_enum)]
    pub estimator: Option<EstimatorChoice>,
    /// `sim` (default) or `abb` (the ABB arm; needs --robot).
    #[arg(long, value_enum)]
    pub backend: Option<BackendChoice>,
    /// ABB server address, host:port (backend abb).
    #[arg(long, value_name = "ADDR")]
    pub robot: Option<String>,
    /// Hardware config file for backend abb (default: built-in values).
    #[arg(long, value_name = "FILE")]
    pub hardware_config: Option<PathBuf>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

fn text(s: impl Into<String>) -> toml::Value {
    toml::Value::String(s.into())
}

/// The job the flags and `--config` describe.
pub fn job_from_args(args: &Args) -> Result<JobConfig> {
    let file = match &args.config {
        Some(p) => Some((
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            p.display().to_string(),
        )),
        None => None,
    };
    let mut o: Vec<(&str, toml::Value)> = Vec::new();
    if let Some(s) = &args.shape {
        o.push(("shape", text(s.as_str())));
    }
    if let Some(f) = args.filter {
        o.push(("filter", text(f.as_str())));
    }
    if let Some(s) = args.seed {
        let s = i64::try_from(s).context("--seed must be below 2^63")?;
        o.push(("seed", toml::Value::Integer(s)));
    }
    if let Some(m) = &args.model {
        o.push(("model", text(m.display().to_string())));
    }
    if let Some(e) = args.estimator {
        o.push((
            "estimator",
            text(match e {
                EstimatorChoice::Net => "net",
                EstimatorChoice::Oracle => "oracle",
            }),
        ));
    }
    if let Some(b) = args.backend {
        o.push((
            "backend",
            text(match b {
                BackendChoice::Sim => "sim",
                BackendChoice::Abb => "abb",
            }),
        ));
    }
    if let Some(r) = &args.robot {
        o.push(("robot", text(r.as_str())));
    }
    if let Some(h) = &args.hardware_config {
        o.push(("hardware_config", text(h.display().to_string())));
    }
    let job = JobConfig::from_toml_with_overrides(
        file.as_ref()
            .map(|(t, origin)| (t.as_str(), origin.as_str())),
        o,
    )?;
    Ok(job)
}

pub fn run(args: Args) -> Result<()> {
    let job = job_from_args(&args)?;
    let contour = crate::experiment::load_job_shape(&job)?;
    let expected = (contour.perimeter() / job.servo.pi.step_mm).ceil() as u64;
    let bar = ProgressBar::with_draw_target(Some(expected), ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template(
            "servo {msg} [{bar:40}] {pos}/{len} steps {per_sec} eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message(format!("{} / {}", contour.name(), job.filter.as_str()));
    let mut models = ModelCache::default();
    let result =
        crate::experiment::run_servo_job(&job, &args.out, &mut models, &mut |_| bar.inc(1));
    bar.finish_and_clear();
    let m = result?;
    let f = |v: Option<f64>, unit: &str| {
        v.map(|v| format!("{v:.3}{unit}"))
            .unwrap_or_else(|| "n/a".into())
    };
    println!(
        "{}: {} after {} steps ({:.1} ms/step); MAE {}, S100 {}, mean distance {}, coverage {}",
        args.out.display(),
        m.status,
        m.steps,
        m.mean_step_ms,
        f(m.mae_mm, " mm"),
        f(m.s100_percent, " %"),
        f(m.mean_contour_distance_mm, " mm"),
        f(m.coverage, ""),
    );
    Ok(())
}
