//! One servo job: open the backend and the estimator, run the loop, and write the run
//! folder (`config.toml`, `trajectory.csv`, `trajectory.png`, then `metrics.json`). Also the
//! `servo` stage as a library call ([`ServoOptions`], [`servo`]).

use super::job::{
    derive_seed, load_job_shape, BackendChoice, EstimatorChoice, FilterChoice, JobConfig,
};
use super::lap::LapStats;
use super::{io_err, write, ExperimentError};
use crate::backend::{open_robot, BackendSpec, FramePhysics, SimRobotOptions};
use crate::estimate::{NetEstimator, OracleEstimator};
use crate::plot::{plot_lap, plot_trajectories_titled};
use controller::{
    run_servo_until, Limiter, LimiterConfig, PoseEstimator, ServoOutcome, ServoRecord, ServoStatus,
};
use estimator::Model;
use serde::{Deserialize, Serialize};
use shapes::{wrap_deg, Contour};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Loaded models by folder, shared between runs (a model is immutable and cheap to clone).
#[derive(Debug, Clone, Default)]
pub(crate) struct ModelCache {
    models: HashMap<PathBuf, Model>,
}

impl ModelCache {
    /// Load (once) the model folder `dir`.
    pub fn load(&mut self, dir: &Path) -> Result<Model, ExperimentError> {
        if let Some(m) = self.models.get(dir) {
            return Ok(m.clone());
        }
        if crate::default_model::is_default(dir) {
            crate::default_model::resolve(None)?;
        }
        if !dir.is_dir() {
            return Err(ExperimentError::ModelNotFound {
                path: dir.display().to_string(),
            });
        }
        let m = Model::load(dir).map_err(|source| ExperimentError::Model {
            path: dir.display().to_string(),
            source,
        })?;
        self.models.insert(dir.to_path_buf(), m.clone());
        Ok(m)
    }
}

/// The contents of a run's `metrics.json`: the `metrics` command's keys (null where a
/// metric cannot be computed: MAE/MSE on non-circles, or fewer than 3 points), the run's
/// status, step count and mean step latency, and the estimators' errors against the truth
/// where the backend knows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunMetrics {
    /// Radial MAE against the ideal circle, mm (circles only).
    pub mae_mm: Option<f64>,
    /// Radial MSE against the ideal circle, mm² (circles only).
    pub mse_mm2: Option<f64>,
    /// Smoothness S100, % (completed laps only: an open path encloses no meaningful area).
    pub s100_percent: Option<f64>,
    /// Mean |distance| of the trajectory to the contour, mm.
    pub mean_contour_distance_mm: Option<f64>,
    /// Largest |distance| of the trajectory to the contour, mm.
    pub max_contour_distance_mm: Option<f64>,
    /// Fraction of the contour's arc length the trajectory passed near.
    pub coverage: Option<f64>,
    /// `completed`, `lost_off_contour`, `lost_no_estimate`, `step_cap`, `failed` or
    /// `interrupted` (the `servo` command stopped by SIGINT/SIGTERM).
    pub status: ServoStatus,
    /// Servo steps taken.
    pub steps: usize,
    /// Mean wall time of a step, ms.
    pub mean_step_ms: f64,
    /// Mean |raw x estimate − true|, mm (sim only).
    pub raw_x_mae_mm: Option<f64>,
    /// Mean |raw yaw estimate − true|, deg (sim only).
    pub raw_yaw_mae_deg: Option<f64>,
    /// Mean |filtered x estimate − true|, mm (filter on, sim only).
    pub filtered_x_mae_mm: Option<f64>,
    /// Mean |filtered yaw estimate − true|, deg (filter on, sim only).
    pub filtered_yaw_mae_deg: Option<f64>,
    /// Why the metrics are missing, or why the run failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// The raw errors' statistics along the lap, how σ flags the bad frames, and the
    /// simulator's press depth and release events (where there is a truth; `lap.rs`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lap: Option<LapStats>,
    /// How `s100_percent` was sampled: `every step` (the trajectory's points as taken).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub s100_sampling: Option<String>,
    /// S100 of the trajectory resampled every 2 mm of its own arc length
    /// (`shapes::metrics::S100_SPACING_MM`; completed laps only), %.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub s100_2mm_percent: Option<f64>,
    /// The rms change of the signed contour distance from one step to the next, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contour_distance_step_rms_mm: Option<f64>,
    /// Frames taken (steps plus σ-scheduled re-taps).
    #[serde(default)]
    pub frames: u64,
    /// Re-tap frames among them.
    #[serde(default)]
    pub extra_frames: u64,
    /// Steps the σ schedule shortened (and/or whose gains it lowered).
    #[serde(default)]
    pub scheduled_steps: usize,
    /// Length of the commanded path, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path_length_mm: Option<f64>,
    /// Frames per mm of path (the cost of the accuracy).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames_per_mm: Option<f64>,
    /// Steady filter gain and spectral radius of the linearised loop for the job's gains, Q
    /// and the estimator's typical R, with a warning when unstable or within 10 %.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loop_diagnostics: Option<controller::LoopDiagnostics>,
}

impl RunMetrics {
    /// Metrics of an outcome against its contour. Each metric is computed on its own, so
    /// one that cannot be (S100 of a straight path, MAE of a non-circle) leaves the others.
    pub(crate) fn of(outcome: &ServoOutcome, contour: &dyn Contour) -> Self {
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
        // S100 compares the path's area with the contour's: it means something only for a
        // path that went once around.
        let closed = outcome.status == ServoStatus::Completed;
        let s100 = if closed {
            keep(metrics::s100_percent(contour, &traj), "s100")
        } else {
            None
        };
        let s100_2mm = if closed {
            keep(
                metrics::s100_resampled_percent(contour, &traj, metrics::S100_SPACING_MM),
                "s100_2mm",
            )
        } else {
            None
        };
        let step_rms = keep(
            metrics::contour_distance_step_rms(contour, &traj),
            "contour distance step rms",
        );
        let cov = keep(
            metrics::coverage(contour, &traj, metrics::COVERAGE_RADIUS_MM),
            "coverage",
        );
        if !closed {
            notes.push(format!(
                "s100: only for a completed lap (this run: {})",
                outcome.status
            ));
        }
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
            lap: None,
            s100_sampling: s100.map(|_| "every step".to_string()),
            s100_2mm_percent: s100_2mm,
            contour_distance_step_rms_mm: step_rms,
            frames: outcome.frames(),
            extra_frames: outcome.frames() - outcome.records.len() as u64,
            scheduled_steps: outcome.records.iter().filter(|r| r.scheduled).count(),
            path_length_mm: (traj.len() >= 2).then(|| metrics::path_length(&traj)),
            frames_per_mm: (traj.len() >= 2)
                .then(|| metrics::path_length(&traj))
                .filter(|l| *l > 0.0)
                .map(|l| outcome.frames() as f64 / l),
            loop_diagnostics: None,
        }
    }

    /// The loop diagnostics of `job` with its typical R ([`super::diagnostics::typical_r`]),
    /// or, where none is known, the mean variance the estimator reported over `outcome`.
    pub(crate) fn with_loop_diagnostics(mut self, job: &JobConfig, outcome: &ServoOutcome) -> Self {
        let typical = super::diagnostics::typical_r(job)
            .map(|r| (r.x_mm2, r.yaw_deg2, r.source))
            .or_else(|| {
                let raws: Vec<_> = outcome
                    .records
                    .iter()
                    .filter_map(|r| r.raw)
                    .filter(|m| m.var_x_mm2.is_finite() && m.var_yaw_deg2.is_finite())
                    .collect();
                let n = raws.len() as f64;
                (n > 0.0).then(|| {
                    (
                        raws.iter().map(|m| m.var_x_mm2).sum::<f64>() / n,
                        raws.iter().map(|m| m.var_yaw_deg2).sum::<f64>() / n,
                        "lap",
                    )
                })
            });
        self.loop_diagnostics = typical
            .map(|(rx, ry, src)| controller::LoopDiagnostics::of(&job.servo_config(), rx, ry, src));
        self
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

/// The header of `trajectory.csv` (the last four columns: the simulator's physics at the
/// frame, empty on hardware).
const TRAJECTORY_HEADER: [&str; 22] = [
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
    "frames",
    "press_depth_mm",
    "surface_height_mm",
    "released_pins",
    "release_event",
];

/// `trajectory.csv`, written as the run goes: the header first, then one row per finished
/// step, flushed at once, so a run stopped in any way (an error, a signal, a kill) leaves
/// every finished step on disk. Each row is formatted whole in memory and written with one
/// call; should the write fail part-way (a full disk), the file is cut back to the rows
/// before it, so it never ends in half a row. Empty cells where a value is unknown (no
/// truth on hardware, no estimate, filter off).
pub(crate) struct TrajectoryWriter<W: RowSink> {
    out: W,
    /// Bytes of whole rows written so far.
    len: u64,
}

/// Where [`TrajectoryWriter`] writes: a file, or memory in tests; `cut` drops bytes past
/// `len` after a failed write.
pub(crate) trait RowSink: std::io::Write {
    fn cut(&mut self, len: u64) -> std::io::Result<()>;
}

impl RowSink for std::fs::File {
    fn cut(&mut self, len: u64) -> std::io::Result<()> {
        use std::io::Seek;
        self.set_len(len)?;
        self.seek(std::io::SeekFrom::Start(len)).map(drop)
    }
}

impl RowSink for &mut Vec<u8> {
    fn cut(&mut self, len: u64) -> std::io::Result<()> {
        self.truncate(len as usize);
        Ok(())
    }
}

impl<W: RowSink> TrajectoryWriter<W> {
    /// Write the header to `out`.
    pub fn new(out: W) -> Result<Self, csv::Error> {
        let mut w = Self { out, len: 0 };
        w.write_cells(TRAJECTORY_HEADER.iter().map(|s| s.to_string()))?;
        Ok(w)
    }

    fn write_cells(&mut self, cells: impl IntoIterator<Item = String>) -> Result<(), csv::Error> {
        let mut csv = crate::io::csv_writer();
        csv.write_record(cells)?;
        let bytes = crate::io::csv_bytes(csv)?;
        let written = self.out.write_all(&bytes).and_then(|()| self.out.flush());
        if let Err(e) = written {
            let _ = self.out.cut(self.len);
            return Err(e.into());
        }
        self.len += bytes.len() as u64;
        Ok(())
    }

    /// Append (and flush) the row of one step, with the simulator's physics at its frame
    /// where known.
    pub fn row(
        &mut self,
        r: &ServoRecord,
        contour: &dyn Contour,
        physics: Option<&FramePhysics>,
    ) -> Result<(), csv::Error> {
        let opt = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
        let count = |v: Option<usize>| v.map(|v| v.to_string()).unwrap_or_default();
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
            r.frames.to_string(),
            opt(physics.map(|p| p.press_depth_mm)),
            opt(physics.map(|p| p.surface_height_mm)),
            count(physics.map(|p| p.released_pins)),
            count(physics.map(|p| usize::from(p.release_event))),
        ];
        self.write_cells(cells)
    }
}

/// Run one job into `dir`: write `config.toml`, run the servo loop streaming
/// `trajectory.csv` (one flushed row per step), then write `trajectory.png` and
/// `metrics.json`. On a robot or estimator failure the trajectory so far is on disk,
/// `metrics.json` is not, and the error is returned. `models` is used (and filled) for the
/// network; `on_step` sees every step; `stop` is asked after every step, and `true` ends the
/// run with status `interrupted` (its metrics written as for any other ending).
pub(crate) fn run_servo_job(
    job: &JobConfig,
    dir: &Path,
    models: &mut ModelCache,
    on_step: &mut dyn FnMut(&ServoRecord),
    stop: &dyn Fn() -> bool,
) -> Result<RunMetrics, ExperimentError> {
    run_servo_job_tapped(job, dir, models, on_step, None, stop)
}

/// An estimator that shows every image to `on_image` before estimating from it.
struct ImageTap<'a> {
    inner: &'a mut dyn PoseEstimator,
    on_image: &'a mut dyn FnMut(&image::GrayImage),
}

impl PoseEstimator for ImageTap<'_> {
    fn estimate(
        &mut self,
        image: &image::GrayImage,
    ) -> Result<Option<controller::Measurement>, controller::EstimateError> {
        (self.on_image)(image);
        self.inner.estimate(image)
    }
}

/// [`run_servo_job`], showing each step's image to `on_image` (before that step's record
/// goes to `on_step`).
pub(crate) fn run_servo_job_tapped(
    job: &JobConfig,
    dir: &Path,
    models: &mut ModelCache,
    on_step: &mut dyn FnMut(&ServoRecord),
    on_image: Option<&mut dyn FnMut(&image::GrayImage)>,
    stop: &dyn Fn() -> bool,
) -> Result<RunMetrics, ExperimentError> {
    job.validate()?;
    let contour = load_job_shape(job)?;
    let toml_text = job.to_toml()?;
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
    let physics_cell = opened.physics.clone();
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
            let truth = opened
                .truth
                .clone()
                .ok_or(ExperimentError::OracleNeedsSim)?;
            Box::new(
                OracleEstimator::new(
                    truth,
                    job.oracle.sd_x_mm,
                    job.oracle.sd_yaw_deg,
                    derive_seed(job.seed, 3),
                )
                .and_then(|o| o.with_correlation(job.oracle.correlation))
                .and_then(|o| {
                    o.with_outliers(
                        job.oracle.outlier_rate,
                        job.oracle.outlier_scale,
                        job.oracle.outliers_flagged,
                    )
                })
                .map_err(ExperimentError::Oracle)?,
            )
        }
    };
    // The backend and the estimator are open: only now is anything written, so a run that
    // cannot start (no model, no robot) leaves no folder behind.
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    write(&dir.join("config.toml"), toml_text.as_bytes())?;
    // An interrupted earlier attempt may have left a metrics.json only if it finished, so
    // a rerun starts by removing it: the folder is "unfinished" until the end.
    let metrics_path = dir.join("metrics.json");
    if metrics_path.exists() {
        std::fs::remove_file(&metrics_path).map_err(|e| io_err(&metrics_path, e))?;
    }
    let bb = contour.bounding_box();
    let limits = LimiterConfig::around(
        (bb.min.x, bb.min.y),
        (bb.max.x, bb.max.y),
        job.limiter.margin_mm,
        job.limiter.max_step_mm,
        job.limiter.max_rotation_deg,
    );
    let mut robot = Limiter::new(opened.robot, limits);
    let mut tap;
    let estimator: &mut dyn PoseEstimator = match on_image {
        Some(on_image) => {
            tap = ImageTap {
                inner: estimator.as_mut(),
                on_image,
            };
            &mut tap
        }
        None => estimator.as_mut(),
    };
    let traj_path = dir.join("trajectory.csv");
    let file = std::fs::File::create(&traj_path).map_err(|e| io_err(&traj_path, e))?;
    let mut writer = TrajectoryWriter::new(file).map_err(|e| super::csv_err(&traj_path, e))?;
    let mut write_error = None;
    let mut physics: Vec<Option<FramePhysics>> = Vec::new();
    let outcome = run_servo_until(
        &mut robot,
        estimator,
        contour.as_ref(),
        &job.servo_config(),
        &mut |r| {
            on_step(r);
            // The cell holds the physics of this step's frame (published when it was rendered).
            let p = physics_cell.as_ref().and_then(|c| c.get());
            physics.push(p);
            if let Err(e) = writer.row(r, contour.as_ref(), p.as_ref()) {
                write_error = Some(e);
                return false;
            }
            !stop()
        },
    );
    // The robot is done with: dropping it ends the connection (an arm gets `close`).
    drop(robot);
    if let Some(e) = write_error {
        return Err(super::csv_err(&traj_path, e));
    }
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
    let mut metrics =
        RunMetrics::of(&outcome, contour.as_ref()).with_loop_diagnostics(job, &outcome);
    metrics.lap = LapStats::of(&outcome.records, &physics);
    let lap_png = dir.join("lap.png");
    if physics.iter().any(|p| p.is_some()) && metrics.lap.is_some() {
        let title = format!(
            "{} — filter {} — seed {}{}",
            contour.name(),
            job.filter.as_str(),
            job.seed,
            job.scenario
                .map(|s| format!(" — scenario {s}"))
                .unwrap_or_default()
        );
        plot_lap(&outcome.records, &physics, &lap_png, &title)?;
    } else if lap_png.exists() {
        std::fs::remove_file(&lap_png).map_err(|e| io_err(&lap_png, e))?;
    }
    if let Some(source) = outcome.error {
        return Err(ExperimentError::RunFailed {
            dir: dir.display().to_string(),
            source,
        });
    }
    let json = serde_json::to_vec_pretty(&metrics).map_err(|source| ExperimentError::Json {
        path: metrics_path.display().to_string(),
        source,
    })?;
    write(&metrics_path, &json)?;
    Ok(metrics)
}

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
    let result = run_servo_job_tapped(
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

#[cfg(test)]
mod tests {
    use super::*;
    use controller::ServoStatus;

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
                    frames: 1,
                    scheduled: false,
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
        // A completed straight path: S100 is tried and fails on the zero area.
        let mut done = outcome(&line);
        done.status = ServoStatus::Completed;
        let m = RunMetrics::of(&done, &disk);
        assert!(m.s100_percent.is_none());
        assert!(m.note.as_deref().is_some_and(|n| n.contains("s100")));
    }

    #[test]
    fn s100_is_reported_only_for_a_completed_lap() {
        let disk = shapes::Disk::default();
        let (c, r) = disk.circle().unwrap();
        let ring: Vec<shapes::Pose2> = (0..200)
            .map(|i| {
                let a = i as f64 / 200.0 * std::f64::consts::TAU;
                shapes::Pose2::new(c.x + r * a.cos(), c.y + r * a.sin(), 0.0)
            })
            .collect();
        // The same points: a lap that was lost (here, interrupted) gets no S100 ...
        let mut run = outcome(&ring);
        run.status = ServoStatus::Interrupted;
        let m = RunMetrics::of(&run, &disk);
        assert!(m.s100_percent.is_none());
        assert!(
            m.note
                .as_deref()
                .is_some_and(|n| n.contains("only for a completed lap (this run: interrupted)")),
            "{:?}",
            m.note
        );
        assert!(m.mae_mm.is_some());
        // ... a completed one does.
        run.status = ServoStatus::Completed;
        let m = RunMetrics::of(&run, &disk);
        assert!(
            m.s100_percent.is_some_and(|s| (s - 100.0).abs() < 1.0),
            "{m:?}"
        );
    }

    #[test]
    fn trajectory_csv_has_the_documented_columns_and_empty_unknowns() -> Result<(), csv::Error> {
        let disk = shapes::Disk::default();
        let pose = shapes::Pose2::new(50.0, 0.0, 0.0);
        let mut bytes = Vec::new();
        let mut w = TrajectoryWriter::new(&mut bytes)?;
        for r in &outcome(&[pose]).records {
            w.row(r, &disk, None)?;
        }
        let text = String::from_utf8(bytes).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(TRAJECTORY_HEADER.join(",").as_str()));
        assert_eq!(
            lines.next(),
            Some("0,50.000000,0.000000,0.000000,,,,,,,,,,,0.000000,2.000,0.000000,1,,,,")
        );
        let mut bytes = Vec::new();
        {
            let mut w = TrajectoryWriter::new(&mut bytes)?;
            let p = FramePhysics {
                press_depth_mm: 3.25,
                surface_height_mm: 0.25,
                released_pins: 12,
                contact_pins: 40,
                release_event: true,
            };
            w.row(&outcome(&[pose]).records[0], &disk, Some(&p))?;
        }
        let text = String::from_utf8(bytes).unwrap();
        assert!(
            text.lines()
                .nth(1)
                .is_some_and(|l| l.ends_with(",3.250000,0.250000,12,1")),
            "{text}"
        );
        assert!(text.ends_with('\n') && !text.contains('\r'));
        Ok(())
    }

    /// Accepts `room` bytes, then fails as a full disk does.
    struct FullDisk {
        bytes: Vec<u8>,
        room: usize,
    }
    impl std::io::Write for FullDisk {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let n = buf.len().min(self.room - self.bytes.len());
            if n == 0 {
                return Err(std::io::Error::other("no space left on device"));
            }
            self.bytes.extend_from_slice(&buf[..n]);
            Ok(n)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    impl RowSink for FullDisk {
        fn cut(&mut self, len: u64) -> std::io::Result<()> {
            self.bytes.truncate(len as usize);
            Ok(())
        }
    }

    #[test]
    fn a_full_disk_never_leaves_half_a_trajectory_row() {
        // Issue 38: `servo --out` on a full filesystem left a half-written last row (10 of
        // 17 fields).
        let disk = shapes::Disk::default();
        let poses: Vec<_> = (0..3)
            .map(|i| shapes::Pose2::new(50.0, i as f64, 0.0))
            .collect();
        // The header and one row (~80 bytes) fit, the second row does not.
        let sink = FullDisk {
            bytes: Vec::new(),
            room: TRAJECTORY_HEADER.join(",").len() + 1 + 120,
        };
        let mut w = TrajectoryWriter::new(sink).unwrap();
        let mut failed = false;
        for r in &outcome(&poses).records {
            failed |= w.row(r, &disk, None).is_err();
        }
        assert!(failed, "the disk filled up");
        let text = String::from_utf8(w.out.bytes).unwrap();
        assert!(text.ends_with('\n'), "{text}");
        for line in text.lines() {
            assert_eq!(line.split(',').count(), TRAJECTORY_HEADER.len(), "{line}");
        }
    }
}
