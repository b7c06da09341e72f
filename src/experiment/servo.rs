//! The `servo` stage as a library call: [`ServoOptions`] (the command's flags) become one
//! checked job, which [`super::run`] runs into the `--out` folder.

use super::job::{load_job_shape, BackendChoice, EstimatorChoice, FilterChoice, JobConfig};
use super::metrics::RunMetrics;
use super::run::{run_servo_job, ModelCache};
use super::{io_err, ExperimentError};
#[cfg(feature = "rerun")]
use shapes::Contour;
use std::path::{Path, PathBuf};

/// The `servo` stage: one closed-loop run around a shape, as the `servo` command's flags
/// give it. A job config file (`config`) is read first; the other fields override its
/// top-level keys.
#[derive(Debug, Clone, clap::Args)]
pub struct ServoOptions {
    /// Model folder (from `train`/`tune`) for the default `--estimator net`. Default: the
    /// committed default model, results/model (or $TACTILE_BENCH_MODEL).
    #[arg(long, value_name = "MODEL_DIR")]
    pub model: Option<PathBuf>,
    /// disk, clover, teardrop, or the path of an x_mm,y_mm outline CSV.
    #[arg(long)]
    pub shape: Option<String>,
    /// The filter: none, kalman (the paper's, default), kalman-constant-r,
    /// kalman-compensated, robust, ukf or particle (parameters: the config's `[servo]`).
    #[arg(long, value_parser = filter_parser())]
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
    /// Hardware config file for backend abb (default: the built-in values, accepted for a
    /// loopback address only: a real arm needs one).
    #[arg(long, value_name = "FILE")]
    pub hardware_config: Option<PathBuf>,
    /// Open loop: slide along the true contour holding the start edge pose (`--x`, `--yaw`)
    /// and apply no correction; the estimates are recorded as usual (`servo.open_loop`).
    #[arg(long)]
    pub open_loop: bool,
    /// Start edge pose: distance from the edge along the outward normal, mm (default 0;
    /// `servo.start_x_mm`), in [-20, 20]. With `--open-loop`, held along the whole slide.
    #[arg(long, value_name = "MM", allow_negative_numbers = true, value_parser = crate::args::finite_in(-20.0, 20.0))]
    pub x: Option<f64>,
    /// Start edge pose: heading relative to the edge normal, degrees (default 0;
    /// `servo.start_yaw_deg`), in [-180, 180]. With `--open-loop`, held along the whole slide.
    #[arg(long, value_name = "DEG", allow_negative_numbers = true, value_parser = crate::args::finite_in(-180.0, 180.0))]
    pub yaw: Option<f64>,
    /// Named scenario of stick-slip friction and stimulus surface: `lab` (the default) or
    /// `ideal` (no stick-slip, a flat and level object; configs/scenarios.toml,
    /// docs/scenarios.md); the job's `scenario` key.
    #[arg(long, value_name = "NAME", value_parser = crate::args::scenario)]
    pub scenario: Option<sim::Scenario>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Also record the lap for the rerun viewer into FILE.rrd: per step the tactile image,
    /// the contour and trajectory, the sensor pose, the raw and filtered estimates ± σ and
    /// the commanded correction (`tactile_bench::recording`).
    #[cfg(feature = "rerun")]
    #[arg(long, value_name = "FILE.rrd")]
    pub rerun: Option<PathBuf>,
}

/// `--filter`'s parser: one of [`FilterChoice::names`].
pub fn filter_parser() -> impl clap::builder::TypedValueParser<Value = FilterChoice> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(FilterChoice::names())
        .map(|s| s.parse::<FilterChoice>().unwrap_or_default())
}

impl ServoOptions {
    /// The job these options and their config file describe, checked.
    pub fn job(&self) -> Result<JobConfig, ExperimentError> {
        let file = match &self.config {
            Some(p) => Some((
                std::fs::read_to_string(p).map_err(|source| ExperimentError::Read {
                    path: p.display().to_string(),
                    source,
                })?,
                p.display().to_string(),
            )),
            None => None,
        };
        let text = |s: String| toml::Value::String(s);
        let mut o: Vec<(&str, toml::Value)> = Vec::new();
        if let Some(s) = &self.shape {
            o.push(("shape", text(s.clone())));
        }
        if let Some(f) = self.filter {
            o.push(("filter", text(f.as_str().into())));
        }
        if let Some(s) = self.seed {
            let s = i64::try_from(s).map_err(|_| ExperimentError::Invalid {
                field: "--seed".into(),
                message: "must be below 2^63".into(),
            })?;
            o.push(("seed", toml::Value::Integer(s)));
        }
        if let Some(m) = &self.model {
            o.push(("model", text(m.display().to_string())));
        }
        if let Some(e) = self.estimator {
            let e = match e {
                EstimatorChoice::Net => "net",
                EstimatorChoice::Oracle => "oracle",
            };
            o.push(("estimator", text(e.into())));
        }
        if let Some(b) = self.backend {
            let b = match b {
                BackendChoice::Sim => "sim",
                BackendChoice::Abb => "abb",
            };
            o.push(("backend", text(b.into())));
        }
        if let Some(r) = &self.robot {
            o.push(("robot", text(r.clone())));
        }
        if let Some(h) = &self.hardware_config {
            o.push(("hardware_config", text(h.display().to_string())));
        }
        if self.open_loop {
            o.push(("servo.open_loop", toml::Value::Boolean(true)));
        }
        if let Some(x) = self.x {
            o.push(("servo.start_x_mm", toml::Value::Float(x)));
        }
        if let Some(y) = self.yaw {
            o.push(("servo.start_yaw_deg", toml::Value::Float(y)));
        }
        if let Some(sc) = self.scenario {
            o.push(("scenario", text(sc.as_str().into())));
        }
        JobConfig::from_toml_with_overrides(
            file.as_ref()
                .map(|(t, origin)| (t.as_str(), origin.as_str())),
            o,
        )
    }
}

/// `--out` may be absent or an empty folder, nothing else.
fn refuse_non_empty(out: &Path) -> Result<(), ExperimentError> {
    let bad = |message: String| ExperimentError::Invalid {
        field: "--out".into(),
        message,
    };
    match std::fs::read_dir(out) {
        Ok(mut entries) => match entries.next() {
            None => Ok(()),
            Some(_) => Err(bad(format!(
                "{} is not empty: a servo run does not overwrite another; use a new folder",
                out.display()
            ))),
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(_) if out.exists() && !out.is_dir() => {
            Err(bad(format!("{} is a file, not a folder", out.display())))
        }
        Err(e) => Err(io_err(out, e)),
    }
}

/// What one `servo` run gave, for its one-line summary.
#[derive(Debug, Clone)]
pub struct ServoReport {
    /// The run folder.
    pub out: PathBuf,
    /// What the run's `metrics.json` holds.
    pub metrics: RunMetrics,
}

impl std::fmt::Display for ServoReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let m = &self.metrics;
        let v = |v: Option<f64>, unit: &str| {
            v.map(|v| format!("{v:.3}{unit}"))
                .unwrap_or_else(|| "n/a".into())
        };
        write!(
            f,
            "{}: {} after {} steps ({:.1} ms/step); MAE {}, S100 {}, mean distance {}, coverage {}",
            self.out.display(),
            m.status,
            m.steps,
            m.mean_step_ms,
            v(m.mae_mm, " mm"),
            v(m.s100_percent, " %"),
            v(m.mean_contour_distance_mm, " mm"),
            v(m.coverage, ""),
        )?;
        if let Some(w) = m.loop_diagnostics.as_ref().and_then(|d| d.warning.as_ref()) {
            write!(f, "\nwarning: {w}")?;
        }
        Ok(())
    }
}

/// Run the job `options` describe into `options.out`, with a progress bar on stderr.
pub fn servo(options: &ServoOptions) -> Result<ServoReport, ExperimentError> {
    servo_until(options, &|| false)
}

/// [`servo`], asking `stop` after every step: `true` ends the run there with status
/// `interrupted`, its trajectory and metrics written (the `servo` command's SIGINT/SIGTERM).
/// `--out` must be absent or an empty folder: a run never overwrites another.
pub fn servo_until(
    options: &ServoOptions,
    stop: &dyn Fn() -> bool,
) -> Result<ServoReport, ExperimentError> {
    use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
    let job = options.job()?;
    refuse_non_empty(&options.out)?;
    let contour = load_job_shape(&job)?;
    if let (EstimatorChoice::Net, Some(dir), None) = (job.estimator, &job.model, &job.mc) {
        // As predict says it: what stands in for the tuning.
        if !dir.join("mc.json").exists() {
            let d = estimator::McConfig::default();
            eprintln!(
                "note: {} has no mc.json (not tuned): using the paper's MC settings n = {}, \
                 p = {} ({:?}) and no recalibration; run `tactile-bench tune` first",
                dir.display(),
                d.samples,
                d.p,
                d.placement
            );
        }
    }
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
    #[cfg(feature = "rerun")]
    if let Some(path) = &options.rerun {
        let result = record_servo_job(
            &job,
            options,
            path,
            contour.as_ref(),
            &mut models,
            &bar,
            stop,
        );
        bar.finish_and_clear();
        return Ok(ServoReport {
            out: options.out.clone(),
            metrics: result?,
        });
    }
    let result = run_servo_job(&job, &options.out, &mut models, &mut |_| bar.inc(1), stop);
    bar.finish_and_clear();
    Ok(ServoReport {
        out: options.out.clone(),
        metrics: result?,
    })
}

/// [`run_servo_job`] with a rerun recording of every step into `path` (finished, and
/// renamed into place, whether or not the lap completes).
#[cfg(feature = "rerun")]
fn record_servo_job(
    job: &JobConfig,
    options: &ServoOptions,
    path: &Path,
    contour: &dyn Contour,
    models: &mut ModelCache,
    bar: &indicatif::ProgressBar,
    stop: &dyn Fn() -> bool,
) -> Result<RunMetrics, ExperimentError> {
    use crate::recording::ServoRecorder;
    use std::cell::RefCell;
    let recorder = ServoRecorder::to_file(path, contour, job.servo.pi.step_mm)?;
    let recorder = RefCell::new(recorder);
    let mut on_image = |img: &image::GrayImage| recorder.borrow_mut().image(img);
    let result = super::run::run_servo_job_tapped(
        job,
        &options.out,
        models,
        &mut |r| {
            bar.inc(1);
            recorder.borrow_mut().step(r);
        },
        Some(&mut on_image),
        stop,
    );
    let finished = recorder.into_inner().finish();
    let metrics = result?;
    finished?;
    Ok(metrics)
}
