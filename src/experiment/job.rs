//! The job schema: everything one servo run needs, as the run folder's `config.toml` and the
//! `servo --config` file hold it, with the checks serde cannot make.

use super::{toml_error, ExperimentError};
use crate::backend::SimMotion;
use crate::estimate::{outlier_scale, unit_interval};
use controller::ServoConfig;
use estimator::McConfig;
use serde::{Deserialize, Serialize};
use shapes::Contour;
use sim::SensorConfig;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Every filter of the servo loop (`none`, `kalman`, `kalman-constant-r`,
/// `kalman-compensated`, `robust`, `ukf`, `particle`): [`controller::FilterChoice`].
pub use controller::FilterChoice;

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
    /// Lag-1 autocorrelation of the errors from one step to the next, in [0, 1): 0 (the
    /// default) draws them i.i.d.; above 0 they follow a stationary AR(1) process with the
    /// same σ, as a real sensor's errors persist along a slide.
    pub correlation: f64,
    /// Fraction of frames that are outliers, in [0, 1): their error is drawn afresh with
    /// `outlier_scale` times the σ. Default 0 (none).
    pub outlier_rate: f64,
    /// σ of an outlier frame over the usual σ, ≥ 1. Default 4.
    pub outlier_scale: f64,
    /// Whether an outlier frame reports its own, larger variance (an estimator whose σ picks
    /// out its bad frames; the default) or every frame the mixture's one variance.
    pub outliers_flagged: bool,
}

impl Default for OracleConfig {
    fn default() -> Self {
        Self {
            sd_x_mm: 0.3,
            sd_yaw_deg: 3.0,
            correlation: 0.0,
            outlier_rate: 0.0,
            outlier_scale: 4.0,
            outliers_flagged: true,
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
    /// `kalman` (default), `none`, `kalman-constant-r`, `kalman-compensated`, `robust`,
    /// `ukf` or `particle`; their parameters are in `[servo]` (`kalman`, `robust`, `ukf`,
    /// `particle`).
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
    /// Noise of the oracle estimator (`estimator = "oracle"`).
    pub oracle: OracleConfig,
    #[serde(default)]
    /// Simulator-backend settings.
    pub sim: SimSettings,
    #[serde(default)]
    /// The safety limiter around the robot.
    pub limiter: LimiterSettings,
    /// Controller, filter noise, start pose and stop rules (`servo.use_filter` follows
    /// `filter`).
    #[serde(default)]
    pub servo: ServoConfig,
    /// The named scenario (`ideal`, `lab`; `configs/scenarios.toml`) laid under `[sensor]`:
    /// its friction and surface values unless `[sensor]` sets them. A config that names none
    /// is read as [`sim::Scenario::DEFAULT`] (`lab`); [`JobConfig::new`] sets `ideal` (the
    /// library's sensor defaults).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenario: Option<sim::Scenario>,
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
            // The library's sensor defaults are `ideal`'s values; say so, so that the job
            // reads back as itself (a config that names no scenario is read as `lab`).
            scenario: Some(sim::Scenario::Ideal),
            sensor: SensorConfig::default(),
        }
    }

    /// Parse a single job from TOML (no lists); `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ExperimentError> {
        let value: toml::Table = toml::from_str(text).map_err(|e| toml_error(origin, text, e))?;
        job_from_table(value, origin, Some(text))
    }

    /// [`Self::from_toml_str`] on a file.
    pub fn from_file(path: &Path) -> Result<Self, ExperimentError> {
        let text = std::fs::read_to_string(path).map_err(|e| super::io_err(path, e))?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// A job from an optional TOML file (`(text, origin)`; no lists) with keys replaced by
    /// `overrides` (command-line flags; `table.key` reaches into a table), checked like a
    /// file.
    pub fn from_toml_with_overrides(
        file: Option<(&str, &str)>,
        overrides: Vec<(&str, toml::Value)>,
    ) -> Result<Self, ExperimentError> {
        let (mut table, origin) = match file {
            Some((text, origin)) => (
                toml::from_str::<toml::Table>(text).map_err(|e| toml_error(origin, text, e))?,
                origin.to_string(),
            ),
            None => (toml::Table::new(), "command line".to_string()),
        };
        for (k, v) in overrides {
            let mut at = &mut table;
            let mut parts = k.split('.').peekable();
            while let Some(part) = parts.next() {
                if parts.peek().is_none() {
                    at.insert(part.to_string(), v);
                    break;
                }
                let entry = at
                    .entry(part.to_string())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                at = match entry {
                    toml::Value::Table(t) => t,
                    other => {
                        return Err(ExperimentError::Invalid {
                            field: part.to_string(),
                            message: format!("must be a table, got {}", other.type_str()),
                        })
                    }
                };
            }
        }
        let mut axes = Vec::new();
        super::plan::collect_axes("", &table, &mut axes)?;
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
        let job = job_from_table(table, &origin, file.map(|(text, _)| text))?;
        job.validate()?;
        Ok(job)
    }

    /// The servo config actually used: `use_filter` and `filter` set from `filter`, the
    /// particle filter's seed derived from the job seed (stream 4).
    pub fn servo_config(&self) -> ServoConfig {
        ServoConfig {
            use_filter: self.filter != FilterChoice::None,
            filter: self.filter,
            filter_seed: derive_seed(self.seed, 4),
            ..self.servo
        }
    }

    /// Check the values that serde cannot (one-line errors naming the field).
    pub fn validate(&self) -> Result<(), ExperimentError> {
        let bad = |field: &str, message: String| ExperimentError::Invalid {
            field: field.to_string(),
            message,
        };
        let part = |field: &'static str| {
            move |e: Box<dyn std::error::Error + Send + Sync>| ExperimentError::InvalidPart {
                field,
                source: e,
            }
        };
        self.servo_config()
            .validate()
            .map_err(|e| part("servo")(e.into()))?;
        self.sensor
            .validate()
            .map_err(|e| part("sensor")(e.into()))?;
        if let Some(mc) = &self.mc {
            mc.validate().map_err(|e| part("mc")(e.into()))?;
        }
        // As the render flags: an error past the ±20 mm / ±180° of an edge pose is no
        // estimate; a margin past 1 m is no workspace.
        for (f, v, hi) in [
            ("oracle.sd_x_mm", self.oracle.sd_x_mm, 20.0),
            ("oracle.sd_yaw_deg", self.oracle.sd_yaw_deg, 180.0),
            ("limiter.margin_mm", self.limiter.margin_mm, 1000.0),
        ] {
            if !(v.is_finite() && (0.0..=hi).contains(&v)) {
                return Err(bad(f, format!("must be in [0, {hi}], got {v}")));
            }
        }
        for (f, check) in [
            ("oracle.correlation", unit_interval(self.oracle.correlation)),
            (
                "oracle.outlier_rate",
                unit_interval(self.oracle.outlier_rate),
            ),
            (
                "oracle.outlier_scale",
                outlier_scale(self.oracle.outlier_scale),
            ),
        ] {
            check.map_err(|m| bad(f, m))?;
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
            // Not silently ignored: an address or a hardware config means an arm was meant.
            BackendChoice::Sim if self.robot.is_some() || self.hardware_config.is_some() => {
                let field = if self.robot.is_some() {
                    "robot"
                } else {
                    "hardware_config"
                };
                return Err(bad(
                    field,
                    "is set but the backend is the simulator: add --backend abb (`backend = \"abb\"`)"
                        .into(),
                ));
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

/// A job from a parsed table (no lists), with the `servo.use_filter` / `filter` check.
/// The job in `table`, read from `origin` (`text`: that file's text, to give an error's
/// line). A type error or an unknown key names its `table.key` and, where the file has
/// it, the line.
pub(super) fn job_from_table(
    table: toml::Table,
    origin: &str,
    text: Option<&str>,
) -> Result<JobConfig, ExperimentError> {
    let mut table = table;
    sim::scenario::resolve_in(&mut table).map_err(|e| ExperimentError::Invalid {
        field: "scenario".into(),
        message: e.to_string(),
    })?;
    let explicit_use_filter = table
        .get("servo")
        .and_then(|s| s.get("use_filter"))
        .and_then(|v| v.as_bool());
    let explicit_filter = table
        .get("servo")
        .and_then(|s| s.get("filter"))
        .and_then(|v| v.as_str())
        .map(str::to_string);
    let mut job: JobConfig =
        toml::Value::Table(table.clone())
            .try_into()
            .map_err(|e: toml::de::Error| {
                let message = crate::io::toml_message(&e);
                let (message, line) = match crate::io::locate_table_error::<JobConfig>(&table, text)
                {
                    Some((key, line)) => (format!("{key}: {message}"), line),
                    None => (message, None),
                };
                ExperimentError::Parse {
                    path: origin.to_string(),
                    line,
                    message,
                    source: Box::new(e),
                }
            })?;
    if job.estimator == EstimatorChoice::Net && job.model.is_none() {
        // No model named: the committed default (results/model).
        job.model = Some(crate::default_model::dir());
    }
    if let Some(f) = explicit_filter {
        if f != job.filter.as_str() {
            return Err(ExperimentError::Invalid {
                field: "servo.filter".into(),
                message: format!(
                    "\"{f}\" contradicts filter = \"{}\"; set `filter` only",
                    job.filter.as_str()
                ),
            });
        }
    }
    if job.filter == FilterChoice::KalmanConstantR && job.servo.kalman.constant_r.is_none() {
        // The typical R of the estimator: the model's validation mean (offline.json), or the
        // oracle's variance; without one, validation names `servo.kalman.constant_r`.
        if let Some(r) = super::diagnostics::typical_r(&job) {
            job.servo.kalman.constant_r = Some(controller::ConstantR {
                x_mm2: r.x_mm2,
                yaw_deg2: r.yaw_deg2,
            });
        }
    }
    if let Some(u) = explicit_use_filter {
        if u != (job.filter != FilterChoice::None) {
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

/// Derive a stream seed from a master seed (splitmix64 of seed ⊕ stream): a job's backend
/// (image noise) uses stream 1, its network (MC-dropout masks) 2, the oracle 3.
pub fn derive_seed(seed: u64, stream: u64) -> u64 {
    let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Load the job's shape.
pub fn load_job_shape(job: &JobConfig) -> Result<Arc<dyn Contour>, ExperimentError> {
    shapes::load_shape(&job.shape).map_err(|source| ExperimentError::Shape {
        spec: job.shape.clone(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn every_filter_parses_and_constant_r_comes_from_the_estimator() -> Result<(), ExperimentError>
    {
        let oracle = "shape = \"disk\"\nestimator = \"oracle\"\n";
        for f in FilterChoice::ALL {
            let text = format!("{oracle}filter = \"{}\"\n", f.as_str());
            let job = JobConfig::from_toml_str(&text, "t.toml")?;
            assert_eq!(job.filter, f);
            job.validate()?;
            assert_eq!(job.servo_config().resolved_filter(), f);
            let back = JobConfig::from_toml_str(&job.to_toml()?, "config.toml")?;
            assert_eq!(back.servo_config(), job.servo_config());
        }
        // kalman-constant-r takes the oracle's variance when no R is given.
        let text = format!("{oracle}filter = \"kalman-constant-r\"\n[oracle]\nsd_x_mm = 0.2\n");
        let r = JobConfig::from_toml_str(&text, "t.toml")?
            .servo
            .kalman
            .constant_r
            .unwrap();
        assert!((r.x_mm2 - 0.04).abs() < 1e-12 && (r.yaw_deg2 - 9.0).abs() < 1e-12);
        // A model without offline.json gives none: validation names the missing key.
        let text = "shape = \"disk\"\nmodel = \"no/such/model\"\nfilter = \"kalman-constant-r\"\n";
        let err = JobConfig::from_toml_str(text, "t.toml")?
            .validate()
            .unwrap_err();
        assert!(
            format!("{err} {:?}", err).contains("kalman.constant_r"),
            "{err}"
        );
        // `servo.filter` may not contradict `filter`; the old compensate flag still works.
        let text = format!("{oracle}filter = \"ukf\"\n[servo]\nfilter = \"particle\"\n");
        assert!(JobConfig::from_toml_str(&text, "t.toml").is_err());
        let text = format!("{oracle}[servo]\ncompensate_motion = true\n");
        let job = JobConfig::from_toml_str(&text, "t.toml")?;
        assert_eq!(
            job.servo_config().resolved_filter(),
            FilterChoice::KalmanCompensated
        );
        Ok(())
    }

    #[test]
    fn derived_seeds_differ_by_stream_and_by_seed() {
        // Streams 1..=3 are the image noise, the MC masks and the oracle noise of one run.
        let streams: std::collections::BTreeSet<u64> =
            (1..=3).map(|stream| derive_seed(5, stream)).collect();
        assert_eq!(streams.len(), 3);
        assert_ne!(derive_seed(1, 1), derive_seed(2, 1));
        // Pinned (computed independently in Python): changing the mix would silently change
        // every run's noise, and with it every committed result.
        assert_eq!(derive_seed(5, 3), 0x6b16_cc4c_eeed_15fa);
    }
}
