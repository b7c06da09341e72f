//! One servo job: open the backend and the estimator, run the loop, and write the run
//! folder (`config.toml`, `trajectory.csv`, `trajectory.png`, then `metrics.json`). The
//! `servo` stage that calls it for one run is [`super::servo`]; sweeps, [`super::plan`].

use super::job::{derive_seed, load_job_shape, BackendChoice, EstimatorChoice, JobConfig};
use super::lap::LapStats;
use super::metrics::RunMetrics;
use super::trajectory::TrajectoryWriter;
use super::{io_err, write, ExperimentError};
use crate::backend::{open_robot, BackendSpec, FramePhysics, SimRobotOptions};
use crate::estimate::{NetEstimator, OracleEstimator};
use crate::plot::{plot_lap, plot_trajectories_titled};
use controller::{
    run_servo_until, Limiter, LimiterConfig, PoseEstimator, ServoRecord, ServoStatus,
};
use estimator::Model;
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
        // A refused move or a robot or estimator fault: the run's metrics say so (status
        // `failed`, the fault in `note`), as a lost lap's do, and the error is returned
        // (exit 2). `--resume` runs a failed run again.
        metrics.status = ServoStatus::Failed;
        let fault = source.to_string();
        metrics.note = Some(match metrics.note.take() {
            Some(n) => format!("{fault}; {n}"),
            None => fault,
        });
        write_metrics(&metrics_path, &metrics)?;
        return Err(ExperimentError::RunFailed {
            dir: dir.display().to_string(),
            source,
        });
    }
    write_metrics(&metrics_path, &metrics)?;
    Ok(metrics)
}

/// Write `metrics` to `path` (pretty JSON, atomically).
fn write_metrics(path: &Path, metrics: &RunMetrics) -> Result<(), ExperimentError> {
    let json = serde_json::to_vec_pretty(metrics).map_err(|source| ExperimentError::Json {
        path: path.display().to_string(),
        source,
    })?;
    write(path, &json)
}
