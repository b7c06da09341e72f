//! Servo jobs and batch experiments.
//!
//! A [`JobConfig`] is everything one closed-loop run needs: the shape, the filter setting,
//! the seed, the estimator (network or oracle), the controller, simulator and limiter
//! settings, and the backend. [`run_servo_job`] runs one job into a folder (`config.toml`,
//! `trajectory.csv`, `trajectory.png`, then `metrics.json` last, each written atomically, so
//! the presence of `metrics.json` means "finished"). The `servo` command, `experiment` and
//! `reproduce` all go through it.
//!
//! An experiment file is a job config in which any value may be a list: the lists are the
//! sweep's axes and [`plan_experiment`] expands them to their cartesian product (axes ordered
//! shape, filter, seed, then the rest by key). [`run_experiment`] runs a plan on a thread
//! pool, skips finished runs on `resume`, runs only every N-th run for a shard, and writes
//! `summary.csv` (or `summary-shard-K-of-N.csv`) and `summary.png`; [`merge_summaries`] joins
//! the shards' summaries.

use crate::backend::{open_robot, BackendError, BackendSpec, SimMotion, SimRobotOptions};
use crate::estimate::{NetEstimator, OracleEstimator};
use crate::fsutil::write_atomic;
use crate::report::{plot_summary, plot_trajectories_titled, SummaryBar};
use controller::{
    run_servo_with, Limiter, LimiterConfig, PoseEstimator, ServoConfig, ServoOutcome, ServoRecord,
    ServoStatus,
};
use estimator::{McConfig, Model};
use serde::{Deserialize, Serialize};
use shapes::{wrap_deg, Contour};
use sim::SensorConfig;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use thiserror::Error;

/// Whether estimates are Kalman-filtered before the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum FilterChoice {
    /// The paper's Kalman filter (eq. 1). The default.
    #[default]
    Kalman,
    /// Raw network estimates.
    None,
}

impl FilterChoice {
    pub fn as_str(&self) -> &'static str {
        match self {
            FilterChoice::Kalman => "kalman",
            FilterChoice::None => "none",
        }
    }
}

/// Where the edge-pose estimates come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorChoice {
    /// The trained network (`model` folder), ADF + MC dropout. The default.
    #[default]
    Net,
    /// The simulator's true edge pose plus Gaussian noise (`[oracle]`): no network needed.
    Oracle,
}

/// Which robot runs the job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum BackendChoice {
    /// The simulated TacTip. The default.
    #[default]
    Sim,
    /// The ABB arm over TCP (`robot` address; needs the `hardware` feature).
    Abb,
}

/// Noise of the oracle estimator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OracleConfig {
    /// Standard deviation of the x error, mm. Default 0.3 (the paper's raw band is 0.2–0.5).
    pub sd_x_mm: f64,
    /// Standard deviation of the yaw error, deg. Default 3 (paper band 2–5).
    pub sd_yaw_deg: f64,
}

impl Default for OracleConfig {
    fn default() -> Self {
        Self {
            sd_x_mm: 0.3,
            sd_yaw_deg: 3.0,
        }
    }
}

/// Simulator-backend settings of a job (the noise seed comes from the job's seed).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSettings {
    /// Render images with the sensor's noise model. Default true.
    pub image_noise: bool,
    /// `slide` (in contact, default) or `tap` between poses.
    pub motion: SimMotion,
}

impl Default for SimSettings {
    fn default() -> Self {
        Self {
            image_noise: true,
            motion: SimMotion::Slide,
        }
    }
}

/// The safety limiter every job's robot is wrapped in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimiterSettings {
    /// The workspace box is the shape's bounding box grown by this, mm. Default 30.
    pub margin_mm: f64,
    /// Largest translation per command, mm. Default 10.
    pub max_step_mm: f64,
    /// Largest rotation per command, deg. Default 45.
    pub max_rotation_deg: f64,
}

impl Default for LimiterSettings {
    fn default() -> Self {
        Self {
            margin_mm: 30.0,
            max_step_mm: 10.0,
            max_rotation_deg: 45.0,
        }
    }
}

/// Everything one servo run needs. Serialised as the run folder's `config.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobConfig {
    /// `disk`, `clover`, `teardrop` or the path of an `x_mm,y_mm` CSV outline.
    pub shape: String,
    /// `kalman` (default) or `none`.
    #[serde(default)]
    pub filter: FilterChoice,
    /// Master seed of the run: image noise, MC-dropout masks and oracle noise derive from it.
    /// Default 0.
    #[serde(default)]
    pub seed: u64,
    /// `net` (default) or `oracle`.
    #[serde(default)]
    pub estimator: EstimatorChoice,
    /// Model folder for `estimator = "net"` (relative to the working directory).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<PathBuf>,
    /// MC-dropout settings; absent: the model's tuned values (paper n = 13, p = 0.11 untuned).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mc: Option<McConfig>,
    /// `sim` (default) or `abb`.
    #[serde(default)]
    pub backend: BackendChoice,
    /// ABB server address `host:port` for `backend = "abb"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<String>,
    /// Hardware config file for `backend = "abb"` (absent: the built-in defaults).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hardware_config: Option<PathBuf>,
    #[serde(default)]
    pub oracle: OracleConfig,
    #[serde(default)]
    pub sim: SimSettings,
    #[serde(default)]
    pub limiter: LimiterSettings,
    /// Controller, filter noise, start pose and stop rules (`servo.use_filter` follows
    /// `filter`).
    #[serde(default)]
    pub servo: ServoConfig,
    /// The simulated sensor.
    #[serde(default)]
    pub sensor: SensorConfig,
}

impl JobConfig {
    /// A job with every default for `shape`.
    pub fn new(shape: &str) -> Self {
        Self {
            shape: shape.to_string(),
            filter: FilterChoice::default(),
            seed: 0,
            estimator: EstimatorChoice::default(),
            model: None,
            mc: None,
            backend: BackendChoice::default(),
            robot: None,
            hardware_config: None,
            oracle: OracleConfig::default(),
            sim: SimSettings::default(),
            limiter: LimiterSettings::default(),
            servo: ServoConfig::default(),
            sensor: SensorConfig::default(),
        }
    }

    /// Parse a single job from TOML (no lists); `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ExperimentError> {
        let value: toml::Table = toml::from_str(text).map_err(|e| toml_error(origin, text, &e))?;
        job_from_table(value, origin)
    }

    /// [`Self::from_toml_str`] on a file.
    pub fn from_file(path: &Path) -> Result<Self, ExperimentError> {
        let text = std::fs::read_to_string(path).map_err(|e| ExperimentError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// A job from an optional TOML file (`(text, origin)`; no lists) with top-level keys
    /// replaced by `overrides` (command-line flags), checked like a file.
    pub fn from_toml_with_overrides(
        file: Option<(&str, &str)>,
        overrides: Vec<(&str, toml::Value)>,
    ) -> Result<Self, ExperimentError> {
        let (mut table, origin) = match file {
            Some((text, origin)) => (
                toml::from_str::<toml::Table>(text).map_err(|e| toml_error(origin, text, &e))?,
                origin.to_string(),
            ),
            None => (toml::Table::new(), "command line".to_string()),
        };
        for (k, v) in overrides {
            table.insert(k.to_string(), v);
        }
        let mut axes = Vec::new();
        collect_axes("", &table, &mut axes)?;
        if let Some(a) = axes.first() {
            return Err(ExperimentError::Invalid {
                field: a.key.clone(),
                message: "lists are for `experiment`; a single run takes one value".into(),
            });
        }
        if !table.contains_key("shape") {
            return Err(ExperimentError::Invalid {
                field: "shape".into(),
                message: "missing: pass --shape or set `shape` in the config".into(),
            });
        }
        let job = job_from_table(table, &origin)?;
        job.validate()?;
        Ok(job)
    }

    /// The servo config actually used: `use_filter` set from `filter`.
    pub fn servo_config(&self) -> ServoConfig {
        ServoConfig {
            use_filter: self.filter == FilterChoice::Kalman,
            ..self.servo
        }
    }

    /// Check the values that serde cannot (one-line errors naming the field).
    pub fn validate(&self) -> Result<(), ExperimentError> {
        let bad = |field: &str, message: String| ExperimentError::Invalid {
            field: field.to_string(),
            message,
        };
        self.servo_config()
            .validate()
            .map_err(|e| bad("servo", e.to_string()))?;
        self.sensor
            .validate()
            .map_err(|e| bad("sensor", e.to_string()))?;
        if let Some(mc) = &self.mc {
            mc.validate().map_err(|e| bad("mc", e.to_string()))?;
        }
        for (f, v) in [
            ("oracle.sd_x_mm", self.oracle.sd_x_mm),
            ("oracle.sd_yaw_deg", self.oracle.sd_yaw_deg),
            ("limiter.margin_mm", self.limiter.margin_mm),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(f, format!("must be finite and >= 0, got {v}")));
            }
        }
        for (f, v) in [
            ("limiter.max_step_mm", self.limiter.max_step_mm),
            ("limiter.max_rotation_deg", self.limiter.max_rotation_deg),
        ] {
            if v.is_nan() || v <= 0.0 {
                return Err(bad(f, format!("must be > 0, got {v}")));
            }
        }
        if self.estimator == EstimatorChoice::Net && self.model.is_none() {
            return Err(bad(
                "model",
                "estimator \"net\" needs a model folder (`model = \"DIR\"` or --model)".into(),
            ));
        }
        match self.backend {
            BackendChoice::Abb if self.robot.is_none() => {
                return Err(bad(
                    "robot",
                    "backend \"abb\" needs the robot address (`robot = \"host:port\"`)".into(),
                ))
            }
            BackendChoice::Abb if self.estimator == EstimatorChoice::Oracle => {
                return Err(bad(
                    "estimator",
                    "the oracle needs the simulator's true pose; use backend \"sim\"".into(),
                ))
            }
            _ => {}
        }
        Ok(())
    }

    /// The resolved config as TOML text (what goes in `config.toml`).
    pub fn to_toml(&self) -> Result<String, ExperimentError> {
        let resolved = JobConfig {
            servo: self.servo_config(),
            ..self.clone()
        };
        toml::to_string(&resolved).map_err(|e| ExperimentError::Invalid {
            field: "config".into(),
            message: e.to_string(),
        })
    }
}

/// Errors of jobs and experiments: one line, naming the file, field or value at fault.
#[derive(Debug, Error)]
pub enum ExperimentError {
    #[error("{path}{}: {message}", line.map(|l| format!(", line {l}")).unwrap_or_default())]
    Parse {
        path: String,
        line: Option<usize>,
        message: String,
    },
    #[error("{field}: {message}")]
    Invalid { field: String, message: String },
    #[error("empty parameter list: `{key}` = [] (a list needs at least one value)")]
    EmptyList { key: String },
    /// A shape that cannot be loaded (the message names the spec or file).
    #[error("{message}")]
    Shape { spec: String, message: String },
    #[error("model folder {path}: {message}")]
    Model { path: String, message: String },
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error(transparent)]
    Backend(#[from] BackendError),
    #[error("estimator: {0}")]
    Estimator(String),
    /// The run stopped on a robot or estimator failure; its trajectory so far was saved.
    #[error("run {dir}: {message} (trajectory so far saved)")]
    RunFailed { dir: String, message: String },
    #[error("{dir}: holds a finished run made with a different config; use a new --out folder")]
    ConfigMismatch { dir: String },
    #[error("{dir}: already holds finished runs; pass --resume to continue, or use a new --out")]
    NotEmpty { dir: String },
    #[error("bad --shard '{spec}': expected K/N with 1 <= K <= N")]
    Shard { spec: String },
    #[error("{0}")]
    Report(#[from] crate::report::ReportError),
    #[error("{failed} of {total} runs failed; first: {first}")]
    SomeFailed {
        failed: usize,
        total: usize,
        first: String,
    },
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), ExperimentError> {
    write_atomic(path, bytes).map_err(|e| io_err(path, format!("{e:#}")))
}

/// A TOML parse error as one line naming the file and line (reused by `reproduce`).
pub fn toml_error(origin: &str, text: &str, e: &toml::de::Error) -> ExperimentError {
    let line = e
        .span()
        .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
    ExperimentError::Parse {
        path: origin.to_string(),
        line,
        message: e.message().trim().replace('\n', " "),
    }
}

fn job_from_table(table: toml::Table, origin: &str) -> Result<JobConfig, ExperimentError> {
    let explicit_use_filter = table
        .get("servo")
        .and_then(|s| s.get("use_filter"))
        .and_then(|v| v.as_bool());
    let job: JobConfig = toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| ExperimentError::Parse {
            path: origin.to_string(),
            line: None,
            message: e.message().trim().replace('\n', " "),
        })?;
    if let Some(u) = explicit_use_filter {
        if u != (job.filter == FilterChoice::Kalman) {
            return Err(ExperimentError::Invalid {
                field: "servo.use_filter".into(),
                message: format!(
                    "contradicts filter = \"{}\"; set `filter` only",
                    job.filter.as_str()
                ),
            });
        }
    }
    Ok(job)
}

/// Loaded models by folder, shared between runs (a model is immutable and cheap to clone).
#[derive(Debug, Clone, Default)]
pub struct ModelCache {
    models: HashMap<PathBuf, Model>,
}

impl ModelCache {
    /// Load (once) the model folder `dir`.
    pub fn load(&mut self, dir: &Path) -> Result<Model, ExperimentError> {
        if let Some(m) = self.models.get(dir) {
            return Ok(m.clone());
        }
        if !dir.is_dir() {
            return Err(ExperimentError::Model {
                path: dir.display().to_string(),
                message: "not found (train one with `tactile-bench train`)".into(),
            });
        }
        let m = Model::load(dir).map_err(|e| ExperimentError::Model {
            path: dir.display().to_string(),
            message: e.to_string(),
        })?;
        self.models.insert(dir.to_path_buf(), m.clone());
        Ok(m)
    }

    pub fn get(&self, dir: &Path) -> Option<&Model> {
        self.models.get(dir)
    }
}

/// The contents of a run's `metrics.json`: the `metrics` command's keys (null where a
/// metric cannot be computed: MAE/MSE on non-circles, or fewer than 3 points), the run's
/// status, step count and mean step latency, and the estimators' errors against the truth
/// where the backend knows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunMetrics {
    pub mae_mm: Option<f64>,
    pub mse_mm2: Option<f64>,
    pub s100_percent: Option<f64>,
    pub mean_contour_distance_mm: Option<f64>,
    pub max_contour_distance_mm: Option<f64>,
    pub coverage: Option<f64>,
    /// `completed`, `lost_off_contour`, `lost_no_estimate`, `step_cap` or `failed`.
    pub status: ServoStatus,
    pub steps: usize,
    pub mean_step_ms: f64,
    /// Mean |raw estimate − true| of x, mm, and of yaw, deg (sim only).
    pub raw_x_mae_mm: Option<f64>,
    pub raw_yaw_mae_deg: Option<f64>,
    /// The same for the filtered estimates (filter on, sim only).
    pub filtered_x_mae_mm: Option<f64>,
    pub filtered_yaw_mae_deg: Option<f64>,
    /// Why the metrics are missing, or why the run failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

impl RunMetrics {
    /// Metrics of an outcome against its contour. Each metric is computed on its own, so
    /// one that cannot be (S100 of a straight path, MAE of a non-circle) leaves the others.
    pub fn of(outcome: &ServoOutcome, contour: &dyn Contour) -> Self {
        use shapes::metrics;
        let traj = outcome.trajectory();
        let mut notes: Vec<String> = Vec::new();
        let mut keep = |r: Result<f64, shapes::ShapeError>, what: &str| match r {
            Ok(v) => Some(v),
            Err(e) => {
                let msg = format!("{what}: {e}");
                if !notes.contains(&msg) {
                    notes.push(msg);
                }
                None
            }
        };
        let radial = contour
            .circle()
            .map(|(c, r)| metrics::radial_errors(&traj, c, r));
        let (mae_mm, mse_mm2) = match radial {
            Some(Ok((mae, mse))) => (Some(mae), Some(mse)),
            Some(Err(e)) => {
                keep(Err(e), "mae/mse");
                (None, None)
            }
            None => (None, None),
        };
        let dist = metrics::contour_distances(contour, &traj);
        let (mean_d, max_d) = match dist {
            Ok((a, b)) => (Some(a), Some(b)),
            Err(e) => {
                keep(Err(e), "contour distance");
                (None, None)
            }
        };
        let s100 = keep(metrics::s100_percent(contour, &traj), "s100");
        let cov = keep(
            metrics::coverage(contour, &traj, metrics::COVERAGE_RADIUS_MM),
            "coverage",
        );
        let note = (!notes.is_empty()).then(|| notes.join("; "));
        let m = MetricValues {
            mae_mm,
            mse_mm2,
            s100_percent: s100,
            mean_contour_distance_mm: mean_d,
            max_contour_distance_mm: max_d,
            coverage: cov,
        };
        let err_mean = |f: &dyn Fn(&ServoRecord) -> Option<f64>| {
            let v: Vec<f64> = outcome.records.iter().filter_map(f).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        Self {
            mae_mm: m.mae_mm,
            mse_mm2: m.mse_mm2,
            s100_percent: m.s100_percent,
            mean_contour_distance_mm: m.mean_contour_distance_mm,
            max_contour_distance_mm: m.max_contour_distance_mm,
            coverage: m.coverage,
            status: outcome.status,
            steps: outcome.records.len(),
            mean_step_ms: outcome.mean_step_ms(),
            raw_x_mae_mm: err_mean(&|r| Some((r.raw?.x_mm - r.true_edge?.x_mm).abs())),
            raw_yaw_mae_deg: err_mean(&|r| {
                Some(wrap_deg(r.raw?.yaw_deg - r.true_edge?.yaw_deg).abs())
            }),
            filtered_x_mae_mm: err_mean(&|r| Some((r.filtered?.x_mm - r.true_edge?.x_mm).abs())),
            filtered_yaw_mae_deg: err_mean(&|r| {
                Some(wrap_deg(r.filtered?.yaw_deg - r.true_edge?.yaw_deg).abs())
            }),
            note: outcome.error.as_ref().map(|e| e.to_string()).or(note),
        }
    }
}

struct MetricValues {
    mae_mm: Option<f64>,
    mse_mm2: Option<f64>,
    s100_percent: Option<f64>,
    mean_contour_distance_mm: Option<f64>,
    max_contour_distance_mm: Option<f64>,
    coverage: Option<f64>,
}

/// The header of `trajectory.csv`.
pub const TRAJECTORY_HEADER: [&str; 17] = [
    "step",
    "x_mm",
    "y_mm",
    "yaw_deg",
    "true_x_mm",
    "true_yaw_deg",
    "raw_x_mm",
    "raw_yaw_deg",
    "raw_var_x_mm2",
    "raw_var_yaw_deg2",
    "filtered_x_mm",
    "filtered_yaw_deg",
    "filtered_var_x_mm2",
    "filtered_var_yaw_deg2",
    "progress_mm",
    "step_ms",
    "contour_distance_mm",
];

/// `trajectory.csv` text of an outcome: one row per step, empty cells where a value is
/// unknown (no truth on hardware, no estimate, filter off).
pub fn trajectory_csv(outcome: &ServoOutcome, contour: &dyn Contour) -> Vec<u8> {
    let opt = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
    let mut s = TRAJECTORY_HEADER.join(",");
    s.push('\n');
    for r in &outcome.records {
        let cells = [
            r.step.to_string(),
            format!("{:.6}", r.pose.x_mm),
            format!("{:.6}", r.pose.y_mm),
            format!("{:.6}", r.pose.yaw_deg),
            opt(r.true_edge.map(|t| t.x_mm)),
            opt(r.true_edge.map(|t| t.yaw_deg)),
            opt(r.raw.map(|m| m.x_mm)),
            opt(r.raw.map(|m| m.yaw_deg)),
            opt(r.raw.map(|m| m.var_x_mm2)),
            opt(r.raw.map(|m| m.var_yaw_deg2)),
            opt(r.filtered.map(|m| m.x_mm)),
            opt(r.filtered.map(|m| m.yaw_deg)),
            opt(r.filtered.map(|m| m.var_x_mm2)),
            opt(r.filtered.map(|m| m.var_yaw_deg2)),
            format!("{:.6}", r.progress_mm),
            format!("{:.3}", r.step_ms),
            format!("{:.6}", contour.signed_distance(r.pose.position())),
        ];
        s.push_str(&cells.join(","));
        s.push('\n');
    }
    s.into_bytes()
}

/// Derive a stream seed from a master seed (splitmix64 of seed ⊕ stream).
pub fn derive_seed(seed: u64, stream: u64) -> u64 {
    let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Load the job's shape.
pub fn load_job_shape(job: &JobConfig) -> Result<Arc<dyn Contour>, ExperimentError> {
    shapes::load_shape(&job.shape).map_err(|e| ExperimentError::Shape {
        spec: job.shape.clone(),
        message: e.to_string(),
    })
}

/// Run one job into `dir`: write `config.toml`, run the servo loop, write `trajectory.csv`
/// and `trajectory.png`, then `metrics.json`. On a robot or estimator failure the
/// trajectory so far is written, `metrics.json` is not, and the error is returned.
/// `models` is used (and filled) for the network; `on_step` sees every step.
pub fn run_servo_job(
    job: &JobConfig,
    dir: &Path,
    models: &mut ModelCache,
    on_step: &mut dyn FnMut(&ServoRecord),
) -> Result<RunMetrics, ExperimentError> {
    job.validate()?;
    let contour = load_job_shape(job)?;
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    write(&dir.join("config.toml"), job.to_toml()?.as_bytes())?;
    // An interrupted earlier attempt may have left a metrics.json only if it finished, so
    // a rerun starts by removing it: the folder is "unfinished" until the end.
    let metrics_path = dir.join("metrics.json");
    if metrics_path.exists() {
        std::fs::remove_file(&metrics_path).map_err(|e| io_err(&metrics_path, e))?;
    }

    let spec = match job.backend {
        BackendChoice::Sim => BackendSpec::Sim {
            sensor: Box::new(job.sensor.clone()),
            object: Arc::clone(&contour),
            options: SimRobotOptions {
                image_noise: job.sim.image_noise,
                seed: derive_seed(job.seed, 1),
                motion: job.sim.motion,
            },
        },
        BackendChoice::Abb => BackendSpec::Abb {
            addr: job.robot.clone().unwrap_or_default(),
            config: job.hardware_config.clone(),
        },
    };
    let opened = open_robot(&spec)?;
    let mut estimator: Box<dyn PoseEstimator> = match job.estimator {
        EstimatorChoice::Net => {
            let dir = job.model.as_deref().unwrap_or(Path::new(""));
            let model = models.load(dir)?;
            Box::new(NetEstimator::from_model(
                &model,
                job.mc,
                derive_seed(job.seed, 2),
            ))
        }
        EstimatorChoice::Oracle => {
            let truth = opened.truth.clone().ok_or_else(|| {
                ExperimentError::Estimator("the oracle needs a simulator backend".into())
            })?;
            Box::new(
                OracleEstimator::new(
                    truth,
                    job.oracle.sd_x_mm,
                    job.oracle.sd_yaw_deg,
                    derive_seed(job.seed, 3),
                )
                .map_err(|e| ExperimentError::Estimator(e.to_string()))?,
            )
        }
    };
    let bb = contour.bounding_box();
    let limits = LimiterConfig::around(
        (bb.min.x, bb.min.y),
        (bb.max.x, bb.max.y),
        job.limiter.margin_mm,
        job.limiter.max_step_mm,
        job.limiter.max_rotation_deg,
    );
    let mut robot = Limiter::new(opened.robot, limits);
    let outcome = run_servo_with(
        &mut robot,
        estimator.as_mut(),
        contour.as_ref(),
        &job.servo_config(),
        on_step,
    );
    write(
        &dir.join("trajectory.csv"),
        &trajectory_csv(&outcome, contour.as_ref()),
    )?;
    let traj = outcome.trajectory();
    let png = dir.join("trajectory.png");
    if traj.is_empty() && png.exists() {
        // Do not leave an earlier attempt's plot beside this attempt's empty trajectory.
        std::fs::remove_file(&png).map_err(|e| io_err(&png, e))?;
    }
    if !traj.is_empty() {
        let title = format!(
            "{} — filter {} — seed {} — {}",
            contour.name(),
            job.filter.as_str(),
            job.seed,
            outcome.status
        );
        plot_trajectories_titled(contour.as_ref(), &[("sensor", &traj)], &png, &title)?;
    }
    let metrics = RunMetrics::of(&outcome, contour.as_ref());
    if let Some(e) = &outcome.error {
        return Err(ExperimentError::RunFailed {
            dir: dir.display().to_string(),
            message: e.to_string(),
        });
    }
    let json = serde_json::to_vec_pretty(&metrics).map_err(|e| io_err(&metrics_path, e))?;
    write(&metrics_path, &json)?;
    Ok(metrics)
}

// ---------------------------------------------------------------------------------------
// Experiments

/// One sweep axis: a dotted key and its values.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    pub key: String,
    pub values: Vec<toml::Value>,
}

/// One run of a plan.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedRun {
    /// Position in the full cartesian product (0-based), the same in every shard.
    pub index: usize,
    /// Folder name under the experiment's output folder.
    pub name: String,
    /// (axis key, value as text) for every axis.
    pub axis_values: Vec<(String, String)>,
    pub job: JobConfig,
}

/// An expanded experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct ExperimentPlan {
    pub axes: Vec<Axis>,
    pub runs: Vec<PlannedRun>,
}

fn collect_axes(
    prefix: &str,
    table: &toml::Table,
    out: &mut Vec<Axis>,
) -> Result<(), ExperimentError> {
    for (k, v) in table {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Array(a) if a.is_empty() => {
                return Err(ExperimentError::EmptyList { key })
            }
            toml::Value::Array(a) => out.push(Axis {
                key,
                values: a.clone(),
            }),
            toml::Value::Table(t) => collect_axes(&key, t, out)?,
            _ => {}
        }
    }
    Ok(())
}

fn set_path(table: &mut toml::Table, key: &str, value: toml::Value) {
    let mut parts = key.split('.').peekable();
    let mut t = table;
    while let Some(p) = parts.next() {
        if parts.peek().is_none() {
            t.insert(p.to_string(), value);
            return;
        }
        let Some(toml::Value::Table(next)) = t.get_mut(p) else {
            return;
        };
        t = next;
    }
}

fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// A folder-name-safe short form of an axis value (a CSV path becomes its file stem).
fn short(key: &str, v: &toml::Value) -> String {
    let text = value_text(v);
    let text = if key == "shape" && text.contains(['/', '\\', '.']) {
        Path::new(&text)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or(text)
    } else {
        text
    };
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_') {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Expand an experiment file (a job config whose values may be lists) into its runs.
/// Every run's config is checked (unknown keys, values, shapes) before anything runs.
pub fn plan_experiment(text: &str, origin: &str) -> Result<ExperimentPlan, ExperimentError> {
    let table: toml::Table = toml::from_str(text).map_err(|e| toml_error(origin, text, &e))?;
    let mut axes = Vec::new();
    collect_axes("", &table, &mut axes)?;
    let rank = |k: &str| match k {
        "shape" => 0,
        "filter" => 1,
        "seed" => 2,
        _ => 3,
    };
    axes.sort_by(|a, b| (rank(&a.key), &a.key).cmp(&(rank(&b.key), &b.key)));
    let total: usize = axes.iter().map(|a| a.values.len()).product();
    let mut runs = Vec::with_capacity(total);
    for index in 0..total {
        // Mixed-radix digits, first axis slowest.
        let mut rem = index;
        let mut picks = vec![0usize; axes.len()];
        for (i, a) in axes.iter().enumerate().rev() {
            picks[i] = rem % a.values.len();
            rem /= a.values.len();
        }
        let mut t = table.clone();
        let mut axis_values = Vec::new();
        let mut name = format!("{index:04}");
        for (a, &p) in axes.iter().zip(&picks) {
            let v = a.values[p].clone();
            let label = match a.key.as_str() {
                "shape" | "filter" => short(&a.key, &v),
                "seed" => format!("s{}", short(&a.key, &v)),
                k => format!("{}={}", k.rsplit('.').next().unwrap_or(k), short(k, &v)),
            };
            name.push('_');
            name.push_str(&label);
            axis_values.push((a.key.clone(), value_text(&v)));
            set_path(&mut t, &a.key, v);
        }
        let job = job_from_table(t, origin)?;
        job.validate()?;
        runs.push(PlannedRun {
            index,
            name,
            axis_values,
            job,
        });
    }
    // Shapes are loaded once per distinct spec, so a bad file is reported before any run.
    let mut seen = std::collections::BTreeSet::new();
    for r in &runs {
        if seen.insert(r.job.shape.clone()) {
            load_job_shape(&r.job)?;
        }
    }
    Ok(ExperimentPlan { axes, runs })
}

/// [`plan_experiment`] on a file.
pub fn plan_experiment_file(path: &Path) -> Result<ExperimentPlan, ExperimentError> {
    let text = std::fs::read_to_string(path).map_err(|e| io_err(path, e))?;
    plan_experiment(&text, &path.display().to_string())
}

/// `--shard K/N`: K in 1..=N.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub k: usize,
    pub n: usize,
}

impl std::str::FromStr for Shard {
    type Err = ExperimentError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = || ExperimentError::Shard {
            spec: s.to_string(),
        };
        let (k, n) = s.split_once('/').ok_or_else(err)?;
        let k: usize = k.trim().parse().map_err(|_| err())?;
        let n: usize = n.trim().parse().map_err(|_| err())?;
        if n == 0 || k == 0 || k > n {
            return Err(err());
        }
        Ok(Shard { k, n })
    }
}

impl Shard {
    /// Whether run `index` belongs to this shard (every N-th run, starting at K−1).
    pub fn contains(&self, index: usize) -> bool {
        index % self.n == self.k - 1
    }
}

/// How to run a plan.
#[derive(Debug, Clone, Copy, Default)]
pub struct RunOptions {
    /// Skip runs whose folder already has `metrics.json` (with the same config).
    pub resume: bool,
    pub shard: Option<Shard>,
    /// Worker threads; 0 = the number of cores.
    pub jobs: usize,
}

/// One row of `summary.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct SummaryRow {
    pub run: String,
    pub index: usize,
    pub axis_values: Vec<(String, String)>,
    /// `None` for a run that failed (no metrics.json).
    pub metrics: Option<RunMetrics>,
    pub error: Option<String>,
}

/// What [`run_experiment`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct ExperimentReport {
    pub rows: Vec<SummaryRow>,
    /// Runs executed now (not skipped).
    pub ran: usize,
    /// Runs skipped because they had finished before.
    pub skipped: usize,
    pub summary_csv: PathBuf,
}

fn finished_metrics(dir: &Path) -> Option<RunMetrics> {
    let text = std::fs::read_to_string(dir.join("metrics.json")).ok()?;
    serde_json::from_str(&text).ok()
}

/// Run a plan into `out`: one folder per run, then the summary CSV and plot. Runs are
/// spread over `options.jobs` threads. A failing run does not stop the others; if any
/// failed, the summary is still written and [`ExperimentError::SomeFailed`] is returned.
pub fn run_experiment(
    plan: &ExperimentPlan,
    out: &Path,
    options: RunOptions,
    on_run_done: &(dyn Fn(&SummaryRow) + Sync),
) -> Result<ExperimentReport, ExperimentError> {
    use rayon::prelude::*;
    let selected: Vec<&PlannedRun> = plan
        .runs
        .iter()
        .filter(|r| options.shard.is_none_or(|s| s.contains(r.index)))
        .collect();
    // Decide what to skip, checking finished folders against the plan.
    let mut todo = Vec::new();
    let mut done_rows = Vec::new();
    for r in &selected {
        let dir = out.join(&r.name);
        let Some(m) = finished_metrics(&dir) else {
            todo.push(*r);
            continue;
        };
        if !options.resume {
            return Err(ExperimentError::NotEmpty {
                dir: out.display().to_string(),
            });
        }
        let on_disk = std::fs::read_to_string(dir.join("config.toml")).unwrap_or_default();
        if on_disk != r.job.to_toml()? {
            return Err(ExperimentError::ConfigMismatch {
                dir: dir.display().to_string(),
            });
        }
        done_rows.push(SummaryRow {
            run: r.name.clone(),
            index: r.index,
            axis_values: r.axis_values.clone(),
            metrics: Some(m),
            error: None,
        });
    }
    let skipped = done_rows.len();
    // Load every model once, up front: a missing folder fails before any run starts.
    let mut models = ModelCache::default();
    for r in &todo {
        if let (EstimatorChoice::Net, Some(m)) = (r.job.estimator, &r.job.model) {
            models.load(m)?;
        }
    }
    std::fs::create_dir_all(out).map_err(|e| io_err(out, e))?;
    let threads = if options.jobs == 0 {
        std::thread::available_parallelism().map_or(2, |n| n.get())
    } else {
        options.jobs
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| io_err(out, e))?;
    let new_rows: Vec<SummaryRow> = pool.install(|| {
        todo.par_iter()
            .map(|r| {
                let mut models = models.clone();
                let result = run_servo_job(&r.job, &out.join(&r.name), &mut models, &mut |_| {});
                let row = SummaryRow {
                    run: r.name.clone(),
                    index: r.index,
                    axis_values: r.axis_values.clone(),
                    metrics: result.as_ref().ok().cloned(),
                    error: result.err().map(|e| e.to_string()),
                };
                on_run_done(&row);
                row
            })
            .collect()
    });
    let ran = new_rows.len();
    let mut rows = done_rows;
    rows.extend(new_rows);
    rows.sort_by_key(|r| r.index);
    let axis_keys: Vec<String> = plan.axes.iter().map(|a| a.key.clone()).collect();
    let summary_csv = out.join(summary_name(options.shard));
    write(&summary_csv, summary_text(&axis_keys, &rows).as_bytes())?;
    write_summary_plot(&axis_keys, &rows, &out.join("summary.png"))?;
    let failed: Vec<&SummaryRow> = rows.iter().filter(|r| r.error.is_some()).collect();
    if let Some(first) = failed.first() {
        return Err(ExperimentError::SomeFailed {
            failed: failed.len(),
            total: rows.len(),
            first: format!("{}: {}", first.run, first.error.clone().unwrap_or_default()),
        });
    }
    Ok(ExperimentReport {
        rows,
        ran,
        skipped,
        summary_csv,
    })
}

fn summary_name(shard: Option<Shard>) -> String {
    match shard {
        Some(s) if s.n > 1 => format!("summary-shard-{}-of-{}.csv", s.k, s.n),
        _ => "summary.csv".into(),
    }
}

/// The metric columns of `summary.csv`, after `run,index` and the axis columns.
pub const SUMMARY_METRIC_COLUMNS: [&str; 15] = [
    "status",
    "steps",
    "mae_mm",
    "mse_mm2",
    "s100_percent",
    "mean_contour_distance_mm",
    "max_contour_distance_mm",
    "coverage",
    "mean_step_ms",
    "raw_x_mae_mm",
    "raw_yaw_mae_deg",
    "filtered_x_mae_mm",
    "filtered_yaw_mae_deg",
    "note",
    "error",
];

fn csv_cell(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\"").replace('\n', " "))
    } else {
        s.to_string()
    }
}

fn summary_text(axis_keys: &[String], rows: &[SummaryRow]) -> String {
    let mut header = vec!["run".to_string(), "index".to_string()];
    header.extend(axis_keys.iter().cloned());
    header.extend(SUMMARY_METRIC_COLUMNS.iter().map(|s| s.to_string()));
    let mut s = header.join(",");
    s.push('\n');
    let f = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
    for r in rows {
        let mut cells = vec![csv_cell(&r.run), r.index.to_string()];
        for k in axis_keys {
            let v = r
                .axis_values
                .iter()
                .find(|(key, _)| key == k)
                .map(|(_, v)| v.as_str())
                .unwrap_or("");
            cells.push(csv_cell(v));
        }
        match &r.metrics {
            Some(m) => cells.extend([
                m.status.as_str().to_string(),
                m.steps.to_string(),
                f(m.mae_mm),
                f(m.mse_mm2),
                f(m.s100_percent),
                f(m.mean_contour_distance_mm),
                f(m.max_contour_distance_mm),
                f(m.coverage),
                format!("{:.3}", m.mean_step_ms),
                f(m.raw_x_mae_mm),
                f(m.raw_yaw_mae_deg),
                f(m.filtered_x_mae_mm),
                f(m.filtered_yaw_mae_deg),
                csv_cell(m.note.as_deref().unwrap_or("")),
            ]),
            None => {
                cells.push("failed".into());
                cells.extend(std::iter::repeat_n(String::new(), 13));
            }
        }
        cells.push(csv_cell(r.error.as_deref().unwrap_or("")));
        s.push_str(&cells.join(","));
        s.push('\n');
    }
    s
}

/// Bars per group of runs that differ only in seed: S100 and mean contour distance.
fn write_summary_plot(
    axis_keys: &[String],
    rows: &[SummaryRow],
    path: &Path,
) -> Result<(), ExperimentError> {
    let mut groups: BTreeMap<(usize, String), (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    let mut order: HashMap<String, usize> = HashMap::new();
    for r in rows {
        let Some(m) = &r.metrics else { continue };
        let label: Vec<String> = axis_keys
            .iter()
            .filter(|k| k.as_str() != "seed")
            .filter_map(|k| {
                r.axis_values
                    .iter()
                    .find(|(key, _)| key == k)
                    .map(|(_, v)| short(k, &toml::Value::String(v.clone())))
            })
            .collect();
        let label = if label.is_empty() {
            "all".to_string()
        } else {
            label.join("/")
        };
        let next = order.len();
        let pos = *order.entry(label.clone()).or_insert(next);
        let g = groups.entry((pos, label)).or_default();
        if let Some(v) = m.s100_percent {
            g.0.push(v);
        }
        if let Some(v) = m.mean_contour_distance_mm {
            g.1.push(v);
        }
    }
    let bar = |label: &str, v: &[f64]| -> Option<SummaryBar> {
        if v.is_empty() {
            return None;
        }
        Some(SummaryBar {
            label: label.to_string(),
            mean: v.iter().sum::<f64>() / v.len() as f64,
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        })
    };
    let s100: Vec<SummaryBar> = groups
        .iter()
        .filter_map(|((_, l), g)| bar(l, &g.0))
        .collect();
    let dist: Vec<SummaryBar> = groups
        .iter()
        .filter_map(|((_, l), g)| bar(l, &g.1))
        .collect();
    if s100.is_empty() && dist.is_empty() {
        return Ok(());
    }
    plot_summary(
        &[
            ("S100 (%)", &s100),
            ("mean distance to contour (mm)", &dist),
        ],
        path,
        "experiment summary (bars: mean over seeds; whiskers: min–max)",
    )?;
    Ok(())
}

/// Join the summaries found in `dirs` (`summary.csv` and `summary-shard-*.csv`) into
/// `out/summary.csv` and `out/summary.png`: rows are deduplicated by run name and sorted by
/// index. All summaries must have the same columns.
pub fn merge_summaries(dirs: &[PathBuf], out: &Path) -> Result<PathBuf, ExperimentError> {
    let mut header: Option<Vec<String>> = None;
    let mut rows: BTreeMap<(usize, String), Vec<String>> = BTreeMap::new();
    for d in dirs {
        let entries = std::fs::read_dir(d).map_err(|e| io_err(d, e))?;
        let mut names: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                    n == "summary.csv" || (n.starts_with("summary-shard-") && n.ends_with(".csv"))
                })
            })
            .collect();
        names.sort();
        for f in names {
            let mut rdr = csv::Reader::from_path(&f).map_err(|e| io_err(&f, e))?;
            let h: Vec<String> = rdr
                .headers()
                .map_err(|e| io_err(&f, e))?
                .iter()
                .map(String::from)
                .collect();
            if h.len() < 2 || h[0] != "run" || h[1] != "index" {
                return Err(io_err(
                    &f,
                    "not an experiment summary (no run,index columns)",
                ));
            }
            match &header {
                None => header = Some(h),
                Some(h0) if *h0 != h => {
                    return Err(io_err(&f, "columns differ from the other summaries"))
                }
                _ => {}
            }
            for rec in rdr.records() {
                let rec = rec.map_err(|e| io_err(&f, e))?;
                let cells: Vec<String> = rec.iter().map(String::from).collect();
                let index: usize = cells[1]
                    .parse()
                    .map_err(|_| io_err(&f, format!("bad index '{}'", cells[1])))?;
                rows.insert((index, cells[0].clone()), cells);
            }
        }
    }
    let header = header.ok_or_else(|| ExperimentError::Io {
        path: dirs
            .iter()
            .map(|d| d.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
        message: "no summary.csv or summary-shard-*.csv found".into(),
    })?;
    let mut s = header.join(",");
    s.push('\n');
    for cells in rows.values() {
        let c: Vec<String> = cells.iter().map(|c| csv_cell(c)).collect();
        s.push_str(&c.join(","));
        s.push('\n');
    }
    let path = out.join("summary.csv");
    write(&path, s.as_bytes())?;
    // Rebuild rows for the plot from the merged table.
    let n_axes = header.len() - 2 - SUMMARY_METRIC_COLUMNS.len();
    let axis_keys: Vec<String> = header[2..2 + n_axes].to_vec();
    let col = |name: &str| header.iter().position(|h| h == name);
    let (s100_i, dist_i) = (col("s100_percent"), col("mean_contour_distance_mm"));
    let plot_rows: Vec<SummaryRow> = rows
        .iter()
        .map(|((index, run), cells)| {
            let get = |i: Option<usize>| i.and_then(|i| cells.get(i)).and_then(|c| c.parse().ok());
            SummaryRow {
                run: run.clone(),
                index: *index,
                axis_values: axis_keys
                    .iter()
                    .enumerate()
                    .map(|(i, k)| (k.clone(), cells[2 + i].clone()))
                    .collect(),
                metrics: Some(RunMetrics {
                    mae_mm: None,
                    mse_mm2: None,
                    s100_percent: get(s100_i),
                    mean_contour_distance_mm: get(dist_i),
                    max_contour_distance_mm: None,
                    coverage: None,
                    status: ServoStatus::Completed,
                    steps: 0,
                    mean_step_ms: 0.0,
                    raw_x_mae_mm: None,
                    raw_yaw_mae_deg: None,
                    filtered_x_mae_mm: None,
                    filtered_yaw_mae_deg: None,
                    note: None,
                }),
                error: None,
            }
        })
        .collect();
    write_summary_plot(&axis_keys, &plot_rows, &out.join("summary.png"))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_expand_to_the_cartesian_product() -> Result<(), ExperimentError> {
        let text = r#"
            shape = ["disk", "clover"]
            filter = ["none", "kalman"]
            seed = [1, 2, 3]
            estimator = "oracle"
            [servo.pi]
            kp_x = [0.4, 0.5]
        "#;
        let plan = plan_experiment(text, "t.toml")?;
        assert_eq!(plan.runs.len(), 24);
        let keys: Vec<&str> = plan.axes.iter().map(|a| a.key.as_str()).collect();
        assert_eq!(keys, ["shape", "filter", "seed", "servo.pi.kp_x"]);
        let r = &plan.runs[0];
        assert_eq!(r.name, "0000_disk_none_s1_kp_x=0.4");
        assert_eq!(r.job.shape, "disk");
        assert_eq!(r.job.filter, FilterChoice::None);
        assert_eq!(r.job.servo.pi.kp_x, 0.4);
        let last = &plan.runs[23];
        assert_eq!(last.job.shape, "clover");
        assert_eq!(last.job.seed, 3);
        assert_eq!(last.job.filter, FilterChoice::Kalman);
        assert_eq!(last.job.servo.pi.kp_x, 0.5);
        // Names are unique.
        let names: std::collections::BTreeSet<_> = plan.runs.iter().map(|r| &r.name).collect();
        assert_eq!(names.len(), 24);
        Ok(())
    }

    #[test]
    fn bad_experiment_files_are_one_line_errors() {
        let cases = [
            ("shape = []", "empty parameter list"),
            ("shape = \"disk\"\nestimator = \"oracle\"\ncolour = 3", "colour"),
            ("shape = \"hexagon\"\nestimator = \"oracle\"", "unknown shape"),
            ("shape = \"disk\"", "model"),
            ("shape = \"disk\"\nestimator = \"oracle\"\n[servo]\nlost_distance_mm = -1", "lost_distance_mm"),
            ("shape = \"disk\"\nestimator = \"oracle\"\nfilter = \"none\"\n[servo]\nuse_filter = true", "use_filter"),
            ("shape = [\"disk\"", "t.toml"),
        ];
        for (text, want) in cases {
            let e = plan_experiment(text, "t.toml").unwrap_err().to_string();
            assert!(e.contains(want), "{text:?}: {e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn resolved_config_round_trips() -> Result<(), ExperimentError> {
        let mut job = JobConfig::new("teardrop");
        job.estimator = EstimatorChoice::Oracle;
        job.filter = FilterChoice::None;
        job.seed = 7;
        job.servo.pi.kp_yaw = 0.7;
        let text = job.to_toml()?;
        let back = JobConfig::from_toml_str(&text, "config.toml")?;
        assert_eq!(back.to_toml()?, text);
        assert!(!back.servo.use_filter);
        Ok(())
    }

    #[test]
    fn shards_partition_the_runs() -> Result<(), ExperimentError> {
        let shards: Vec<Shard> = ["1/3", "2/3", "3/3"]
            .iter()
            .map(|s| s.parse())
            .collect::<Result<_, _>>()?;
        for i in 0..20 {
            assert_eq!(shards.iter().filter(|s| s.contains(i)).count(), 1);
        }
        for bad in ["0/3", "4/3", "1/0", "x", "1-3"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
        Ok(())
    }

    fn outcome(poses: &[shapes::Pose2]) -> ServoOutcome {
        ServoOutcome {
            records: poses
                .iter()
                .enumerate()
                .map(|(step, &pose)| ServoRecord {
                    step,
                    pose,
                    true_edge: None,
                    raw: None,
                    filtered: None,
                    progress_mm: 0.0,
                    step_ms: 2.0,
                })
                .collect(),
            status: ServoStatus::LostOffContour,
            error: None,
            perimeter_mm: 1.0,
        }
    }

    #[test]
    fn metrics_that_cannot_be_computed_leave_the_others() {
        let disk = shapes::Disk::default();
        // A straight path: no area, so no S100; the distances still exist.
        let line: Vec<shapes::Pose2> = (0..5)
            .map(|i| shapes::Pose2::new(50.0, i as f64, 0.0))
            .collect();
        let m = RunMetrics::of(&outcome(&line), &disk);
        assert!(m.s100_percent.is_none());
        assert!(m.note.as_deref().is_some_and(|n| n.contains("s100")));
        assert!(m.mae_mm.is_some() && m.mean_contour_distance_mm.is_some());
        assert_eq!(m.steps, 5);
        assert_eq!(m.mean_step_ms, 2.0);
        assert!(m.raw_x_mae_mm.is_none());
        // Too few points: every trajectory metric is missing, with a note.
        let m = RunMetrics::of(&outcome(&line[..1]), &disk);
        assert!(m.mae_mm.is_none() && m.coverage.is_none() && m.note.is_some());
    }

    #[test]
    fn derived_seeds_differ_by_stream() {
        assert_ne!(derive_seed(1, 1), derive_seed(1, 2));
        assert_ne!(derive_seed(1, 1), derive_seed(2, 1));
        assert_eq!(derive_seed(5, 3), derive_seed(5, 3));
    }
}
