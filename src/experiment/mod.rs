//! Servo jobs and batch experiments.
//!
//! A [`JobConfig`] is everything one closed-loop run needs: the shape, the filter setting,
//! the seed, the estimator (network or oracle), the controller, simulator and limiter
//! settings, and the backend. `run_servo_job` (behind [`servo`]) runs one job into a folder (`config.toml`,
//! `trajectory.csv` streamed one flushed row per step, then `trajectory.png` and, last,
//! `metrics.json`, written atomically, so the presence of `metrics.json` means "finished"). The `servo` command, `experiment` and
//! `reproduce` all go through it.
//!
//! An experiment file is a job config in which any value may be a list: the lists are the
//! sweep's axes and [`plan_experiment`] expands them to their cartesian product (axes ordered
//! shape, filter, seed, then the rest by key). [`run_experiment`] runs a plan on a thread
//! pool, skips finished runs on `resume`, runs only every N-th run for a shard, and writes
//! `summary.csv` (or `summary-shard-K-of-N.csv`) and `summary.png`; [`merge_summaries`] joins
//! the shards' summaries.
//!
//! Files: `job.rs` (the job schema and its checks), `run.rs` (one job: robot, estimator,
//! servo loop, run folder), `servo.rs` (the `servo` stage), `metrics.rs` (`metrics.json`),
//! `trajectory.rs` (`trajectory.csv`, whole rows), `lap.rs` (the per-lap error statistics
//! and physics of `metrics.json`'s `lap`), `plan.rs` (expanding, sharding and
//! running a sweep) and `summary.rs` (`summary.csv`, its plot, merging shards).

pub mod diagnostics;
mod job;
mod lap;
mod metrics;
mod plan;
mod run;
mod servo;
mod summary;
mod trajectory;

pub use job::{
    derive_seed, load_job_shape, BackendChoice, EstimatorChoice, FilterChoice, JobConfig,
    LimiterSettings, OracleConfig, SimSettings,
};
pub use lap::{ErrorStats, LapStats};
pub use metrics::RunMetrics;
pub use plan::{
    plan_experiment, plan_experiment_file, plan_experiment_file_limited, plan_experiment_limited,
    run_experiment, run_experiment_until, Axis, ExperimentPlan, ExperimentReport, PlannedRun,
    RunOptions, Shard, DEFAULT_MAX_RUNS, MAX_RUNS_CAP,
};
pub use servo::{filter_parser, servo, servo_until, ServoOptions, ServoReport};
pub use summary::{merge_summaries, MergeReport, MergedFolder, SummaryRow};

use crate::backend::BackendError;
use crate::io::IoError;
use std::path::Path;
use thiserror::Error;

/// A boxed error from another crate's config check, kept as the source.
pub type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// Errors of jobs and experiments: one line, naming the file, field or value at fault.
/// Each variant's `#[error]` text is its documentation; `source` is the cause where one exists.
#[allow(missing_docs)]
#[derive(Debug, Error)]
pub enum ExperimentError {
    #[error("{path}{}: {message}", line.map(|l| format!(", line {l}")).unwrap_or_default())]
    Parse {
        path: String,
        line: Option<usize>,
        message: String,
        #[source]
        source: Box<toml::de::Error>,
    },
    /// A value the job's own checks reject.
    #[error("{field}: {message}")]
    Invalid { field: String, message: String },
    /// A part of the job (`servo`, `sensor`, `mc`) that its own crate's check rejects.
    #[error("{field}: {source}")]
    InvalidPart {
        field: &'static str,
        #[source]
        source: BoxError,
    },
    #[error("empty parameter list: `{key}` = [] (a list needs at least one value)")]
    EmptyList { key: String },
    /// A shape that cannot be loaded (the message names the spec or file).
    #[error("{source}")]
    Shape {
        spec: String,
        #[source]
        source: shapes::ShapeError,
    },
    #[error("model folder {path}: not found (train one with `tactile-bench train`)")]
    ModelNotFound { path: String },
    /// A rerun recording that cannot be written.
    #[cfg(feature = "rerun")]
    #[error(transparent)]
    Recording(#[from] crate::recording::RecordingError),
    /// No model named and no default model folder.
    #[error(transparent)]
    DefaultModel(#[from] crate::default_model::DefaultModelMissing),
    #[error("model folder {path}: {source}")]
    Model {
        path: String,
        #[source]
        source: estimator::EstimatorError,
    },
    #[error("reading {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Write {
        path: String,
        #[source]
        source: IoError,
    },
    #[error("{path}: {source}")]
    Csv {
        path: String,
        #[source]
        source: csv::Error,
    },
    #[error("{path}: {source}")]
    Json {
        path: String,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}: {message}")]
    BadSummary { path: String, message: String },
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// An output folder of another kind.
    #[error(transparent)]
    OutDir(#[from] crate::out_dir::OutDirError),
    #[error(
        "estimator: the oracle needs the true pose, which only the simulator and the \
         abb-emulator know (a real arm's images come from a camera or a replay)"
    )]
    OracleNeedsSim,
    #[error("estimator: {0}")]
    Oracle(#[source] controller::EstimateError),
    /// The run stopped on a robot or estimator failure; its trajectory so far and its
    /// metrics (status `failed`, the fault in `note`) were saved.
    #[error("run {dir}: {source} (trajectory so far saved; metrics.json says failed)")]
    RunFailed {
        dir: String,
        #[source]
        source: controller::ServoError,
    },
    #[error("{dir}: holds a finished run made with a different config; use a new --out folder")]
    ConfigMismatch { dir: String },
    #[error("{dir}: already holds finished runs; pass --resume to continue, or use a new --out")]
    NotEmpty { dir: String },
    #[error(
        "{origin}: {runs} runs ({axes}) is more than {max}; pass --max-runs N to allow more \
         (each run is a servo lap: seconds of CPU and its own folder)"
    )]
    TooManyRuns {
        origin: String,
        runs: String,
        axes: String,
        max: usize,
    },
    #[error("bad --shard '{spec}': expected K/N with 1 <= K <= N")]
    Shard { spec: String },
    #[error(transparent)]
    Plot(#[from] crate::plot::PlotError),
    /// SIGINT/SIGTERM stopped the sweep; the summary was written.
    #[error(
        "interrupted: {left} of {total} runs not finished (see {summary}); --resume runs them"
    )]
    Interrupted {
        left: usize,
        total: usize,
        summary: String,
    },
    #[error("{failed} of {total} runs failed; first: {first}")]
    SomeFailed {
        failed: usize,
        total: usize,
        first: String,
    },
}

fn io_err(path: &Path, source: std::io::Error) -> ExperimentError {
    ExperimentError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn csv_err(path: &Path, source: csv::Error) -> ExperimentError {
    ExperimentError::Csv {
        path: path.display().to_string(),
        source,
    }
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), ExperimentError> {
    crate::io::write_atomic(path, bytes).map_err(|source| ExperimentError::Write {
        path: path.display().to_string(),
        source,
    })
}

/// A TOML parse error as one line naming the file and line (`origin`).
pub(crate) fn toml_error(origin: &str, text: &str, e: toml::de::Error) -> ExperimentError {
    ExperimentError::Parse {
        path: origin.to_string(),
        line: crate::io::toml_line(text, &e),
        message: crate::io::toml_message(&e),
        source: Box::new(e),
    }
}
