//! A safety decorator for any [`Robot`]: a workspace box and a maximum step, checked before
//! the command reaches the robot (the one chokepoint before motion, style.md).

use crate::{ConfigError, Robot, RobotError};
use image::GrayImage;
use serde::{Deserialize, Serialize};
use shapes::{wrap_deg, EdgePose, Pose2};

/// Where the limiter lets the sensor go, and how far one command may move it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimiterConfig {
    /// Workspace box, work frame, mm (inclusive).
    pub x_min_mm: f64,
    pub x_max_mm: f64,
    pub y_min_mm: f64,
    pub y_max_mm: f64,
    /// Largest translation of one command, mm, measured from the last pose this limiter
    /// commanded. The first command (the approach) is checked against the box only.
    pub max_step_mm: f64,
    /// Largest rotation of one command, deg (same rule as `max_step_mm`).
    pub max_rotation_deg: f64,
}

impl LimiterConfig {
    /// A box around `[x_min, x_max] × [y_min, y_max]` grown by `margin_mm` on every side,
    /// with the given step limits.
    pub fn around(
        min: (f64, f64),
        max: (f64, f64),
        margin_mm: f64,
        max_step_mm: f64,
        max_rotation_deg: f64,
    ) -> Self {
        Self {
            x_min_mm: min.0 - margin_mm,
            x_max_mm: max.0 + margin_mm,
            y_min_mm: min.1 - margin_mm,
            y_max_mm: max.1 + margin_mm,
            max_step_mm,
            max_rotation_deg,
        }
    }

    /// Check the box is non-empty and the limits are positive and not NaN.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let finite = [self.x_min_mm, self.x_max_mm, self.y_min_mm, self.y_max_mm];
        if finite.iter().any(|v| !v.is_finite()) {
            return Err(ConfigError::BoxNotFinite(*self));
        }
        if self.x_min_mm > self.x_max_mm || self.y_min_mm > self.y_max_mm {
            return Err(ConfigError::BoxEmpty(*self));
        }
        for (field, value) in [
            ("limiter.max_step_mm", self.max_step_mm),
            ("limiter.max_rotation_deg", self.max_rotation_deg),
        ] {
            // +inf is allowed (no limit); NaN and non-positive are not.
            if value.is_nan() || value <= 0.0 {
                return Err(ConfigError::NotPositive { field, value });
            }
        }
        Ok(())
    }

    /// Why `pose` may not be commanded after `last` (`None` when it may).
    pub fn check(&self, last: Option<Pose2>, pose: Pose2) -> Option<String> {
        if !pose.is_finite() {
            return Some(format!("non-finite pose {pose:?}"));
        }
        if pose.x_mm < self.x_min_mm
            || pose.x_mm > self.x_max_mm
            || pose.y_mm < self.y_min_mm
            || pose.y_mm > self.y_max_mm
        {
            return Some(format!(
                "pose ({:.2}, {:.2}) mm outside the workspace box x [{:.1}, {:.1}] y [{:.1}, {:.1}] mm",
                pose.x_mm, pose.y_mm, self.x_min_mm, self.x_max_mm, self.y_min_mm, self.y_max_mm
            ));
        }
        if let Some(last) = last {
            let step = (pose.position() - last.position()).norm();
            if step > self.max_step_mm {
                return Some(format!(
                    "step of {step:.3} mm exceeds the limit of {} mm",
                    self.max_step_mm
                ));
            }
            let rot = wrap_deg(pose.yaw_deg - last.yaw_deg).abs();
            if rot > self.max_rotation_deg {
                return Some(format!(
                    "rotation of {rot:.3} deg exceeds the limit of {} deg",
                    self.max_rotation_deg
                ));
            }
        }
        None
    }
}

/// Wraps a robot; refuses out-of-box, too-large or non-finite commands with
/// [`RobotError::Refused`] before the inner robot sees them.
#[derive(Debug)]
pub struct Limiter<R: Robot> {
    inner: R,
    config: LimiterConfig,
    last: Option<Pose2>,
}

impl<R: Robot> Limiter<R> {
    pub fn new(inner: R, config: LimiterConfig) -> Self {
        Self {
            inner,
            config,
            last: None,
        }
    }

    pub fn config(&self) -> &LimiterConfig {
        &self.config
    }

    pub fn inner(&self) -> &R {
        &self.inner
    }

    pub fn inner_mut(&mut self) -> &mut R {
        &mut self.inner
    }

    pub fn into_inner(self) -> R {
        self.inner
    }
}

impl<R: Robot> Robot for Limiter<R> {
    fn move_to(&mut self, pose: Pose2) -> Result<(), RobotError> {
        if let Some(why) = self.config.check(self.last, pose) {
            return Err(RobotError::Refused(why));
        }
        self.inner.move_to(pose)?;
        self.last = Some(pose);
        Ok(())
    }
    fn pose(&mut self) -> Result<Pose2, RobotError> {
        self.inner.pose()
    }
    fn read_image(&mut self) -> Result<GrayImage, RobotError> {
        self.inner.read_image()
    }
    fn true_edge_pose(&self) -> Option<EdgePose> {
        self.inner.true_edge_pose()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Counts the moves that reach it.
    #[derive(Debug, Default)]
    struct Recorder {
        moves: Vec<Pose2>,
    }

    impl Robot for Recorder {
        fn move_to(&mut self, pose: Pose2) -> Result<(), RobotError> {
            self.moves.push(pose);
            Ok(())
        }
        fn pose(&mut self) -> Result<Pose2, RobotError> {
            Ok(self
                .moves
                .last()
                .copied()
                .unwrap_or(Pose2::new(0.0, 0.0, 0.0)))
        }
        fn read_image(&mut self) -> Result<GrayImage, RobotError> {
            Ok(GrayImage::new(128, 128))
        }
    }

    fn limiter() -> Limiter<Recorder> {
        Limiter::new(
            Recorder::default(),
            LimiterConfig::around((-10.0, -10.0), (10.0, 10.0), 0.0, 2.0, 10.0),
        )
    }

    #[test]
    fn refuses_before_the_inner_robot_moves() {
        let mut l = limiter();
        assert!(matches!(
            l.move_to(Pose2::new(11.0, 0.0, 0.0)),
            Err(RobotError::Refused(_))
        ));
        assert!(matches!(
            l.move_to(Pose2::new(f64::NAN, 0.0, 0.0)),
            Err(RobotError::Refused(_))
        ));
        assert!(l.inner().moves.is_empty());
        // The approach may be long; later steps may not.
        l.move_to(Pose2::new(9.0, 9.0, 0.0)).unwrap();
        let e = l.move_to(Pose2::new(6.0, 9.0, 0.0)).unwrap_err();
        assert!(e.to_string().contains("step"), "{e}");
        let e = l.move_to(Pose2::new(9.0, 9.0, 20.0)).unwrap_err();
        assert!(e.to_string().contains("rotation"), "{e}");
        // Rotation is measured the short way round.
        l.move_to(Pose2::new(9.0, 8.0, -175.0)).unwrap_err();
        l.move_to(Pose2::new(8.0, 8.0, 5.0)).unwrap();
        assert_eq!(l.inner().moves.len(), 2);
    }

    #[test]
    fn wrap_round_rotation_is_small() {
        let mut l = limiter();
        l.move_to(Pose2::new(0.0, 0.0, 178.0)).unwrap();
        l.move_to(Pose2::new(0.0, 0.0, -178.0)).unwrap();
        assert_eq!(l.inner().moves.len(), 2);
    }

    #[test]
    fn validate_rejects_bad_configs() {
        let mut c = LimiterConfig::around((0.0, 0.0), (1.0, 1.0), 0.0, 1.0, 1.0);
        assert!(c.validate().is_ok());
        c.max_step_mm = 0.0;
        assert!(matches!(
            c.validate(),
            Err(ConfigError::NotPositive {
                field: "limiter.max_step_mm",
                ..
            })
        ));
        c.max_step_mm = 1.0;
        c.x_min_mm = 5.0;
        assert!(matches!(c.validate(), Err(ConfigError::BoxEmpty(_))));
    }
}
