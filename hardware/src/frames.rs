//! Planar sensor poses ↔ the arm's 6-DoF poses.
//!
//! The servo loop thinks in planar poses ([`Pose2`]: x, y in mm and yaw in degrees) in the
//! work frame. The arm takes a TCP position and orientation in the same work frame (the
//! work object set at start-up). The mapping, with `F` = [`FrameConfig`]:
//!
//! - position = (x_mm, y_mm, z), z = `F.contact_z_mm` in contact (or lifted above it);
//! - orientation q = Rz(yaw_deg − `F.yaw_offset_deg`) · `F.down` — a turn about the work
//!   frame's z axis applied to the sensor-down orientation.
//!
//! The inverse takes r = q · `F.down`⁻¹, which must be a turn about z alone (the tool level
//! within `F.level_tolerance_deg`), and reads yaw = angle(r) + `F.yaw_offset_deg`.

use super::protocol::ArmPose;
use nalgebra::{Quaternion, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use shapes::{wrap_deg, Pose2};
use thiserror::Error;

/// How planar sensor poses sit in the arm's work frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrameConfig {
    /// TCP height in the work frame while the sensor presses on the object (mm).
    /// Default 0: the work object's xy plane is the pressed sensor tip's plane.
    pub contact_z_mm: f64,
    /// The tool orientation in the work frame at planar yaw 0, [qw, qx, qy, qz].
    /// Default [0, 1, 0, 0]: a half turn about x, so the tool's z axis points down.
    pub down_quaternion: [f64; 4],
    /// Subtracted from the planar yaw before it becomes a turn about z (deg): where the
    /// camera image's +x axis sits on the tool. Default 0.
    pub yaw_offset_deg: f64,
    /// Largest tilt from level accepted when reading a pose back (deg). Default 1.
    pub level_tolerance_deg: f64,
}

impl Default for FrameConfig {
    fn default() -> Self {
        Self {
            contact_z_mm: 0.0,
            down_quaternion: [0.0, 1.0, 0.0, 0.0],
            yaw_offset_deg: 0.0,
            level_tolerance_deg: 1.0,
        }
    }
}

/// A pose the arm reported that is not a planar sensor pose.
#[derive(Debug, Error, PartialEq)]
pub enum FrameError {
    #[error("arm pose has a zero or non-finite quaternion {0:?}")]
    BadQuaternion([f64; 4]),
    #[error("arm pose is tilted {tilt_deg:.2}° from the sensor-down orientation (tolerance {tolerance_deg}°)")]
    NotLevel { tilt_deg: f64, tolerance_deg: f64 },
    #[error("non-finite planar pose")]
    NonFinite,
}

/// A unit quaternion from [qw, qx, qy, qz]; None if zero or non-finite.
pub fn unit_quaternion(q: [f64; 4]) -> Option<UnitQuaternion<f64>> {
    let raw = Quaternion::new(q[0], q[1], q[2], q[3]);
    let n = raw.norm();
    if !n.is_finite() || n < 1e-9 {
        return None;
    }
    Some(UnitQuaternion::new_normalize(raw))
}

/// [qw, qx, qy, qz] of a unit quaternion.
pub fn quaternion_array(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

impl FrameConfig {
    fn down(&self) -> Result<UnitQuaternion<f64>, FrameError> {
        unit_quaternion(self.down_quaternion).ok_or(FrameError::BadQuaternion(self.down_quaternion))
    }

    /// The arm pose for planar `pose` at height `z_mm` (work frame).
    pub fn to_arm(&self, pose: &Pose2, z_mm: f64) -> Result<ArmPose, FrameError> {
        if !pose.is_finite() || !z_mm.is_finite() {
            return Err(FrameError::NonFinite);
        }
        let turn = UnitQuaternion::from_axis_angle(
            &Vector3::z_axis(),
            (pose.yaw_deg - self.yaw_offset_deg).to_radians(),
        );
        let mut q = turn * self.down()?;
        // One sign for each orientation (q and −q are the same turn): qw ≥ 0, so equal
        // poses give equal bytes.
        if q.w < 0.0 {
            q = Unit::new_unchecked(-q.into_inner());
        }
        Ok(ArmPose::new(
            [pose.x_mm, pose.y_mm, z_mm],
            quaternion_array(&q),
        ))
    }

    /// The arm pose for planar `pose` in contact.
    pub fn to_arm_contact(&self, pose: &Pose2) -> Result<ArmPose, FrameError> {
        self.to_arm(pose, self.contact_z_mm)
    }

    /// The planar pose of an arm pose (its height is dropped; see [`ArmPose::z_mm`]).
    pub fn to_planar(&self, arm: &ArmPose) -> Result<Pose2, FrameError> {
        let qa = [arm.qw, arm.qx, arm.qy, arm.qz];
        let q = unit_quaternion(qa).ok_or(FrameError::BadQuaternion(qa))?;
        let r = q * self.down()?.inverse();
        // r = (cos θ/2, sin θ/2 · axis); the part of the axis off z is the tilt.
        let tilt = 2.0
            * (r.i * r.i + r.j * r.j)
                .sqrt()
                .atan2((r.w * r.w + r.k * r.k).sqrt());
        let tilt_deg = tilt.to_degrees();
        if tilt_deg > self.level_tolerance_deg {
            return Err(FrameError::NotLevel {
                tilt_deg,
                tolerance_deg: self.level_tolerance_deg,
            });
        }
        let yaw = 2.0 * r.k.atan2(r.w);
        let pose = Pose2::new(
            arm.x_mm,
            arm.y_mm,
            wrap_deg(yaw.to_degrees() + self.yaw_offset_deg),
        );
        if !pose.is_finite() {
            return Err(FrameError::NonFinite);
        }
        Ok(pose)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_through_arm_pose() {
        let f = FrameConfig {
            yaw_offset_deg: 30.0,
            contact_z_mm: -4.0,
            ..FrameConfig::default()
        };
        for yaw in [-179.0, -90.0, -45.5, 0.0, 12.25, 90.0, 180.0] {
            let p = Pose2::new(12.5, -33.0, yaw);
            let a = f.to_arm_contact(&p).unwrap();
            assert_eq!(a.z_mm, -4.0);
            assert!(a.qw >= 0.0);
            let back = f.to_planar(&a).unwrap();
            assert!((back.x_mm - p.x_mm).abs() < 1e-12);
            assert!((back.y_mm - p.y_mm).abs() < 1e-12);
            assert!(
                wrap_deg(back.yaw_deg - p.yaw_deg).abs() < 1e-9,
                "{yaw} → {back:?}"
            );
        }
    }

    #[test]
    fn yaw_zero_is_the_down_orientation() {
        let f = FrameConfig::default();
        let a = f.to_arm_contact(&Pose2::new(0.0, 0.0, 0.0)).unwrap();
        assert_eq!([a.qw, a.qx, a.qy, a.qz], [0.0, 1.0, 0.0, 0.0]);
        // Yaw 90° about the work z of a tool pointing down: Rz(90°)·Rx(180°).
        let a = f.to_arm_contact(&Pose2::new(0.0, 0.0, 90.0)).unwrap();
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let got = [a.qw, a.qx, a.qy, a.qz];
        let want = [0.0, h, h, 0.0];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{got:?}");
        }
    }

    #[test]
    fn negated_quaternion_is_the_same_pose() {
        // RAPID may report q or −q; both are the same orientation.
        let f = FrameConfig::default();
        let p = Pose2::new(3.0, 4.0, 135.0);
        let a = f.to_arm_contact(&p).unwrap();
        let neg = ArmPose::new([a.x_mm, a.y_mm, a.z_mm], [-a.qw, -a.qx, -a.qy, -a.qz]);
        let back = f.to_planar(&neg).unwrap();
        assert!(wrap_deg(back.yaw_deg - p.yaw_deg).abs() < 1e-9, "{back:?}");
    }

    #[test]
    fn tilted_pose_is_refused() {
        let f = FrameConfig::default();
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 5f64.to_radians());
        let q = tilt * f.down().unwrap();
        let a = ArmPose::new([0.0, 0.0, 0.0], quaternion_array(&q));
        match f.to_planar(&a) {
            Err(FrameError::NotLevel { tilt_deg, .. }) => assert!((tilt_deg - 5.0).abs() < 1e-6),
            other => panic!("{other:?}"),
        }
        let zero = ArmPose::new([0.0; 3], [0.0; 4]);
        assert!(matches!(
            f.to_planar(&zero),
            Err(FrameError::BadQuaternion(_))
        ));
    }

    #[test]
    fn f32_round_trip_error_is_tiny() {
        let f = FrameConfig::default();
        let p = Pose2::new(-61.234, 47.987, -123.456);
        let a = f.to_arm_contact(&p).unwrap().to_wire_precision();
        let back = f.to_planar(&a).unwrap();
        assert!((back.x_mm - p.x_mm).abs() < 1e-5);
        assert!((back.y_mm - p.y_mm).abs() < 1e-5);
        assert!(wrap_deg(back.yaw_deg - p.yaw_deg).abs() < 1e-4);
    }
}
