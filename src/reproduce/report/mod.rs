//! The report `reproduce` writes: numbers gathered from the stages' own output files
//! (`offline.json`, each run's `metrics.json`, the model's `model.json` and `mc.json`), read
//! into their typed structs, the paper's figures beside them, and the plots. One job a file:
//! [`paper`] (the figures), [`read`] (the stage outputs), [`checks`] (the fidelity checks as
//! data), [`latency`] (timing), [`publish`] (the model), [`markdown`] (the prose); the series
//! statistics are [`crate::stats`].
//!
//! `summary.json` keeps every number the report shows. Its nested objects (`net`, `offline`,
//! each run's `metrics`) are written with their keys sorted, as they always were.

mod checks;
mod latency;
mod markdown;
pub(crate) mod paper;
mod publish;
mod read;

pub(crate) use latency::measure_latency;
pub use latency::Latency;
pub(crate) use markdown::markdown;
pub(crate) use publish::{copy_tune_outputs, publish_model};
pub use read::{LapErrors, OpenLoopSlide, SigmaDrivers, SigmaProfile};

use super::config::ReproduceConfig;
use crate::evaluate::Offline;
use crate::experiment::RunMetrics;
use anyhow::Result;
use estimator::NetConfig;
use read::read_json;
use serde::{Serialize, Serializer};
use std::path::Path;

/// Serialise `v` through a `serde_json::Value`, which sorts object keys.
fn sorted_keys<T: Serialize, S: Serializer>(v: &T, s: S) -> Result<S::Ok, S::Error> {
    serde_json::to_value(v)
        .map_err(serde::ser::Error::custom)?
        .serialize(s)
}

/// Folder name of one servo run.
pub(crate) fn run_name(shape: &str, filter: &str) -> String {
    let stem = Path::new(shape)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| shape.to_string());
    format!("{stem}-{filter}")
}

/// One servo run's numbers, read from its `metrics.json`.
#[derive(Debug, Clone, Serialize)]
pub struct ServoRun {
    pub shape: String,
    /// The run's label: its filter (`none`, `kalman`) or a variant's name.
    pub filter: String,
    pub dir: String,
    #[serde(serialize_with = "sorted_keys")]
    pub metrics: RunMetrics,
}

/// The run label (folder suffix) of the open-loop slide.
pub(crate) const OPEN_LOOP_LABEL: &str = "open-loop";

/// Everything the report shows.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub config: ReproduceConfig,
    pub samples: usize,
    pub p_mc: f64,
    pub n_mc: usize,
    pub placement: String,
    #[serde(serialize_with = "sorted_keys")]
    pub net: NetConfig,
    #[serde(serialize_with = "sorted_keys")]
    pub offline: Offline,
    pub sigma: SigmaProfile,
    pub latency: Latency,
    pub servo: Vec<ServoRun>,
    /// The open-loop slide, when the config asks for one.
    pub open_loop: Option<OpenLoopSlide>,
    /// The raw errors along the disk's no-filter lap (when the run has one).
    pub disk_lap: Option<LapErrors>,
    /// The simulator scenario the servo laps ran in (their `config.toml`'s `scenario`).
    pub scenario: Option<String>,
    /// What σ follows on the test split (when the dataset records the nuisances).
    pub sigma_drivers: Option<SigmaDrivers>,
    /// How well a σ that knew each test image's generative variables could rank the errors.
    pub sigma_ceiling: Option<super::sigma_ceiling::SigmaCeiling>,
    /// How the servo model was trained (model.json's `training`) and its best epoch.
    pub training: Option<estimator::TrainingSummary>,
    pub best_epoch: usize,
    pub stage_seconds: Vec<(String, f64)>,
    pub total_seconds: f64,
}

impl Summary {
    /// Gather the numbers from the stages' output folders.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn collect(
        config: &ReproduceConfig,
        model: &estimator::Model,
        offline_dir: &Path,
        data_dir: &Path,
        servo_dir: &Path,
        jobs: &[(String, String)],
        latency: Latency,
        stage_seconds: Vec<(String, f64)>,
        total_seconds: f64,
    ) -> Result<Self> {
        let mc = model.tuned_mc();
        let net = model.info().net.clone();
        let offline = read_json(&offline_dir.join("offline.json"))?;
        let sigma = SigmaProfile::from_predictions(&offline_dir.join("predictions.csv"))?;
        let servo = jobs
            .iter()
            .map(|(shape, filter)| {
                let dir = servo_dir.join(run_name(shape, filter));
                Ok(ServoRun {
                    shape: shape.clone(),
                    filter: filter.clone(),
                    metrics: read_json(&dir.join("metrics.json"))?,
                    dir: dir.display().to_string(),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let open_loop = config
            .open_loop
            .as_ref()
            .map(|o| OpenLoopSlide::read(o, &servo_dir.join(run_name(&o.shape, OPEN_LOOP_LABEL))))
            .transpose()?;
        let disk_lap = servo
            .iter()
            .find(|r| r.shape == "disk" && r.filter == "none")
            .map(LapErrors::read)
            .transpose()?;
        let scenario = servo
            .first()
            .map(|r| read::scenario_of(Path::new(&r.dir)))
            .transpose()?
            .flatten();
        let sigma_drivers = SigmaDrivers::read(
            &offline_dir.join("predictions.csv"),
            &data_dir.join("targets.csv"),
        )?;
        let sigma_ceiling = super::sigma_ceiling::SigmaCeiling::read(
            &offline_dir.join("predictions.csv"),
            &data_dir.join("targets.csv"),
        )?;
        Ok(Self {
            config: config.clone(),
            samples: config.generate.samples,
            p_mc: mc.p,
            n_mc: mc.samples,
            placement: format!("{:?}", mc.placement),
            net,
            offline,
            sigma,
            latency,
            servo,
            open_loop,
            disk_lap,
            scenario,
            sigma_drivers,
            sigma_ceiling,
            training: model.info().training.clone(),
            best_epoch: model.info().epoch,
            stage_seconds,
            total_seconds,
        })
    }

    /// The shapes of the servo runs, each once, in run order.
    fn shapes(&self) -> Vec<&str> {
        let mut seen: Vec<&str> = Vec::new();
        for r in &self.servo {
            if !seen.contains(&r.shape.as_str()) {
                seen.push(&r.shape);
            }
        }
        seen
    }
}

/// Overlay the unfiltered and filtered trajectories of each shape on its contour.
pub(crate) fn plot_servo_overlays(summary: &Summary, out: &Path) -> Result<()> {
    for shape in summary.shapes() {
        let contour = shapes::load_shape(shape)?;
        let mut traj = Vec::new();
        for run in summary.servo.iter().filter(|r| r.shape == shape) {
            let path = Path::new(&run.dir).join("trajectory.csv");
            let pts = shapes::read_trajectory_csv(&path)?;
            traj.push((
                format!(
                    "{} ({})",
                    run.filter,
                    fmt_opt(run.metrics.s100_percent, 1, " % S100")
                ),
                pts,
            ));
        }
        let runs: Vec<(&str, &[shapes::Point2<f64>])> = traj
            .iter()
            .map(|(l, p)| (l.as_str(), p.as_slice()))
            .collect();
        let name = run_name(shape, "trajectories");
        crate::plot::plot_trajectories(contour.as_ref(), &runs, &out.join(format!("{name}.png")))?;
    }
    Ok(())
}

/// `v` with `digits` decimals and `unit`; a dash when it is missing or not finite.
pub(super) fn fmt_opt(v: Option<f64>, digits: usize, unit: &str) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.digits$}{unit}"),
        _ => "—".into(),
    }
}
