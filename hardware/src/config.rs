//! The hardware backend's settings: `configs/hardware-abb.toml` (serde, unknown keys are
//! errors, every field has a documented default). Units: mm, degrees, mm/s, deg/s, ms;
//! quaternions `[qw, qx, qy, qz]`.

use super::client::Timeouts;
use super::frames::{unit_quaternion, FrameConfig};
use super::preprocess::PreprocessConfig;
use super::protocol::{ArmPose, Zone};
use controller::LimiterConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;
use thiserror::Error;

/// The whole file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HardwareConfig {
    pub connection: ConnectionConfig,
    pub arm: ArmConfig,
    pub frame: FrameConfig,
    pub sensor: SensorConfig,
    pub preprocess: PreprocessConfig,
    /// The arm's own safety limits (workspace box in the work frame, mm; largest step, mm;
    /// largest rotation, deg), enforced by `controller::Limiter` before any motion is sent.
    /// Default: none here (the servo command adds a box around the shape); a real arm's
    /// config should always set them.
    pub limits: Option<LimiterConfig>,
}

/// The highest TCP speed the config accepts (mm/s): tactile servoing runs at ~20 mm/s, so
/// anything above this is taken for a mistake.
pub const MAX_LINEAR_SPEED_MM_S: f64 = 100.0;
/// The highest reorientation speed the config accepts (deg/s).
pub const MAX_ANGULAR_SPEED_DEG_S: f64 = 90.0;

/// Timeouts of the TCP conversation with the RAPID server.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConnectionConfig {
    /// TCP connect timeout (ms). Default 2000.
    pub connect_timeout_ms: u64,
    /// Whole-reply timeout of non-motion commands (ms). Default 2000.
    pub read_timeout_ms: u64,
    /// Whole-reply timeout of motion commands, which reply when the arm arrives (ms).
    /// Default 30000.
    pub motion_timeout_ms: u64,
    /// Timeout writing one request (ms). Default 2000.
    pub write_timeout_ms: u64,
    /// `get_info` text ends after this long without a byte (ms). Default 100.
    pub info_idle_ms: u64,
}

impl Default for ConnectionConfig {
    fn default() -> Self {
        let t = Timeouts::default();
        let ms = |d: Duration| d.as_millis() as u64;
        Self {
            connect_timeout_ms: ms(t.connect),
            read_timeout_ms: ms(t.read),
            motion_timeout_ms: ms(t.motion),
            write_timeout_ms: ms(t.write),
            info_idle_ms: ms(t.info_idle),
        }
    }
}

impl ConnectionConfig {
    pub fn timeouts(&self) -> Timeouts {
        Timeouts {
            connect: Duration::from_millis(self.connect_timeout_ms),
            read: Duration::from_millis(self.read_timeout_ms),
            motion: Duration::from_millis(self.motion_timeout_ms),
            write: Duration::from_millis(self.write_timeout_ms),
            info_idle: Duration::from_millis(self.info_idle_ms),
        }
    }
}

/// What set-up sends to the arm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmConfig {
    /// Tool centre point in the flange frame (mm): the sensor tip's centre.
    /// Default [0, 0, 0] (the flange; set your sensor mount's length).
    pub tcp_position_mm: [f64; 3],
    /// TCP orientation in the flange frame. Default [1, 0, 0, 0].
    pub tcp_quaternion: [f64; 4],
    /// Work object (the work frame) in the robot base frame (mm). Default [0, 0, 0].
    pub work_object_position_mm: [f64; 3],
    /// Work object orientation. Default [1, 0, 0, 0].
    pub work_object_quaternion: [f64; 4],
    /// TCP speed (mm/s). Default 20.
    pub linear_speed_mm_s: f64,
    /// Reorientation speed (deg/s). Default 20.
    pub angular_speed_deg_s: f64,
    /// Stop exactly at each target before the server replies ("fine" point). Default true:
    /// the servo loop must read the sensor where the arm has stopped.
    pub point_motion: bool,
    /// Zone radii for non-point motion: TCP (mm), reorientation (mm), reorientation (deg).
    /// Default [0, 0, 0]; ignored by the server when `point_motion` is true.
    pub zone: [f64; 3],
    /// How `move_to` moves: "slide" (one linear move in contact, like the simulator) or
    /// "tap" (up by `tap_lift_mm`, across, down). Default "slide".
    pub motion: MotionMode,
    /// Lift height above contact for "tap" motion (mm). Default 5.
    pub tap_lift_mm: f64,
    /// The first move of a run (and the first after a failed move) approaches from above:
    /// up to this height above contact where the arm is, across, then down (mm).
    /// Default 20.
    pub approach_lift_mm: f64,
}

/// How `move_to` takes the sensor from one pose to the next.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MotionMode {
    Slide,
    Tap,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            tcp_position_mm: [0.0; 3],
            tcp_quaternion: [1.0, 0.0, 0.0, 0.0],
            work_object_position_mm: [0.0; 3],
            work_object_quaternion: [1.0, 0.0, 0.0, 0.0],
            linear_speed_mm_s: 20.0,
            angular_speed_deg_s: 20.0,
            point_motion: true,
            zone: [0.0; 3],
            motion: MotionMode::Slide,
            tap_lift_mm: 5.0,
            approach_lift_mm: 20.0,
        }
    }
}

impl ArmConfig {
    pub fn tcp(&self) -> ArmPose {
        ArmPose::new(self.tcp_position_mm, normalized(self.tcp_quaternion))
    }
    pub fn work_object(&self) -> ArmPose {
        ArmPose::new(
            self.work_object_position_mm,
            normalized(self.work_object_quaternion),
        )
    }
    pub fn zone(&self) -> Zone {
        Zone {
            point_motion: self.point_motion,
            pzone_tcp_mm: self.zone[0],
            pzone_ori_mm: self.zone[1],
            zone_ori_deg: self.zone[2],
        }
    }
}

fn normalized(q: [f64; 4]) -> [f64; 4] {
    unit_quaternion(q).map_or(q, |u| [u.w, u.i, u.j, u.k])
}

/// Where tactile images come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// "emulator" (images rendered by `tactile-bench abb-emulator`, asked for over the arm's
    /// connection), "camera" (a V4L2 device, preprocessed), or "replay" (a dataset folder
    /// played in order). Default "emulator", so that a run without a config file talks to
    /// the loopback emulator; a real arm's config sets "camera".
    pub source: SensorSource,
    /// V4L2 device path for "camera". Default "/dev/video0".
    pub device: PathBuf,
    /// Requested capture size `[width, height]` (the driver may pick another). Default
    /// [640, 480].
    pub capture_size: [u32; 2],
    /// Frames dropped before each image, after the frames the driver already holds (which
    /// were taken during the motion and are always dropped): the frame being exposed when
    /// the image is asked for. Default 1.
    pub discard_frames: u32,
    /// Dataset folder for "replay" (`images/NNNNNN.png` + `targets.csv`). Default none.
    pub replay_dir: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SensorSource {
    Emulator,
    Camera,
    Replay,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            source: SensorSource::Emulator,
            device: PathBuf::from("/dev/video0"),
            capture_size: [640, 480],
            discard_frames: 1,
            replay_dir: None,
        }
    }
}

/// A config file that cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {detail}")]
    Parse { path: PathBuf, detail: String },
    #[error("{path}: {field}: {detail}")]
    Invalid {
        path: PathBuf,
        field: &'static str,
        detail: String,
    },
    /// The `[limits]` table, as the controller's limiter checks it.
    #[error("{path}: limits: {source}")]
    Limits {
        path: PathBuf,
        #[source]
        source: controller::ConfigError,
    },
    /// The `[preprocess]` table, as the preprocessing checks it.
    #[error("{path}: preprocess: {source}")]
    Preprocess {
        path: PathBuf,
        #[source]
        source: crate::preprocess::PreprocessError,
    },
}

impl HardwareConfig {
    /// Read and validate a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml(&text, path)
    }

    /// Parse and validate TOML text (`path` names it in errors).
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let cfg: HardwareConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            detail: e.message().to_string(),
        })?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// Check every field that can be wrong on its own.
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |field: &'static str, detail: String| ConfigError::Invalid {
            path: path.to_path_buf(),
            field,
            detail,
        };
        let c = &self.connection;
        for (field, v) in [
            ("connection.connect_timeout_ms", c.connect_timeout_ms),
            ("connection.read_timeout_ms", c.read_timeout_ms),
            ("connection.motion_timeout_ms", c.motion_timeout_ms),
            ("connection.write_timeout_ms", c.write_timeout_ms),
            ("connection.info_idle_ms", c.info_idle_ms),
        ] {
            if v == 0 {
                return Err(bad(field, "must be at least 1 ms".into()));
            }
        }
        let a = &self.arm;
        let finite = |field: &'static str, vals: &[f64]| {
            if vals.iter().all(|v| v.is_finite()) {
                Ok(())
            } else {
                Err(bad(field, format!("non-finite value in {vals:?}")))
            }
        };
        finite("arm.tcp_position_mm", &a.tcp_position_mm)?;
        finite("arm.work_object_position_mm", &a.work_object_position_mm)?;
        finite("arm.zone", &a.zone)?;
        for (field, q) in [
            ("arm.tcp_quaternion", a.tcp_quaternion),
            ("arm.work_object_quaternion", a.work_object_quaternion),
            ("frame.down_quaternion", self.frame.down_quaternion),
        ] {
            check_unit(q).map_err(|d| bad(field, d))?;
        }
        for (field, v) in [
            ("arm.linear_speed_mm_s", a.linear_speed_mm_s),
            ("arm.angular_speed_deg_s", a.angular_speed_deg_s),
            ("arm.tap_lift_mm", a.tap_lift_mm),
            ("arm.approach_lift_mm", a.approach_lift_mm),
            ("frame.level_tolerance_deg", self.frame.level_tolerance_deg),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, format!("must be positive, got {v}")));
            }
        }
        if a.linear_speed_mm_s > MAX_LINEAR_SPEED_MM_S {
            return Err(bad(
                "arm.linear_speed_mm_s",
                format!(
                    "{} mm/s is above the cap of {MAX_LINEAR_SPEED_MM_S} mm/s",
                    a.linear_speed_mm_s
                ),
            ));
        }
        if a.angular_speed_deg_s > MAX_ANGULAR_SPEED_DEG_S {
            return Err(bad(
                "arm.angular_speed_deg_s",
                format!(
                    "{} deg/s is above the cap of {MAX_ANGULAR_SPEED_DEG_S} deg/s",
                    a.angular_speed_deg_s
                ),
            ));
        }
        if let Some(l) = &self.limits {
            l.validate().map_err(|source| ConfigError::Limits {
                path: path.to_path_buf(),
                source,
            })?;
        }
        if a.zone.iter().any(|v| *v < 0.0) {
            return Err(bad("arm.zone", format!("must be ≥ 0, got {:?}", a.zone)));
        }
        finite(
            "frame",
            &[self.frame.contact_z_mm, self.frame.yaw_offset_deg],
        )?;
        if self.sensor.source == SensorSource::Replay && self.sensor.replay_dir.is_none() {
            return Err(bad(
                "sensor.replay_dir",
                "source = \"replay\" needs a dataset folder".into(),
            ));
        }
        if self.sensor.capture_size.contains(&0) {
            return Err(bad("sensor.capture_size", "must be at least 1×1".into()));
        }
        self.preprocess
            .validate()
            .map_err(|source| ConfigError::Preprocess {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(())
    }
}

/// A quaternion must be finite and of norm 1 within 1e-3 (it is normalised before use).
fn check_unit(q: [f64; 4]) -> Result<(), String> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !n.is_finite() || (n - 1.0).abs() > 1e-3 {
        return Err(format!("{q:?} is not a unit quaternion (norm {n})"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_gives_the_defaults() {
        let c = HardwareConfig::from_toml("", Path::new("x.toml")).unwrap();
        assert_eq!(c, HardwareConfig::default());
    }

    #[test]
    fn typo_and_bad_values_name_the_field() {
        let bad = |text: &str| HardwareConfig::from_toml(text, Path::new("h.toml")).unwrap_err();
        let e = bad("[arm]\nlinear_sped_mm_s = 3\n");
        assert!(
            matches!(&e, ConfigError::Parse { path, detail }
                if path == Path::new("h.toml") && detail.contains("linear_sped_mm_s")),
            "{e}"
        );
        let invalid = |e: &ConfigError| match e {
            ConfigError::Invalid { field, .. } => Some(*field),
            _ => None,
        };
        let e = bad("[arm]\ntcp_quaternion = [2, 0, 0, 0]\n");
        assert_eq!(invalid(&e), Some("arm.tcp_quaternion"), "{e}");
        let e = bad("[sensor]\nsource = \"replay\"\n");
        assert_eq!(invalid(&e), Some("sensor.replay_dir"), "{e}");
        let e = bad("[arm]\nlinear_speed_mm_s = 250\n");
        assert_eq!(invalid(&e), Some("arm.linear_speed_mm_s"), "{e}");
        let e = bad("[preprocess]\nthreshold = { block = 60, offset = 5 }\n");
        assert!(matches!(e, ConfigError::Preprocess { .. }), "{e}");
        assert!(e.to_string().contains("block 60"), "{e}");
        let e = bad(
            "[limits]\nx_min_mm = 5\nx_max_mm = -5\ny_min_mm = 0\ny_max_mm = 1\nmax_step_mm = 1\nmax_rotation_deg = 1\n",
        );
        assert!(
            matches!(
                e,
                ConfigError::Limits {
                    source: controller::ConfigError::BoxEmpty(_),
                    ..
                }
            ),
            "{e}"
        );
    }
}

#[cfg(test)]
mod file_tests {
    use super::*;

    #[test]
    fn the_shipped_config_loads() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/hardware-abb.toml");
        let c = HardwareConfig::load(&path).unwrap();
        assert_eq!(c.sensor.source, SensorSource::Camera);
        assert_eq!(c.preprocess.threshold.map(|t| t.block), Some(61));
        assert_eq!(c.arm.motion, MotionMode::Slide);
        assert!(c.limits.is_some());
    }
}
