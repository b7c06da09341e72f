use crate::{BoundaryPoint, Contour};
use nalgebra::{Isometry2, Point2, Vector2};
use serde::{Deserialize, Serialize};

/// Wrap an angle in degrees to (−180, 180].
pub fn wrap_deg(a: f64) -> f64 {
    let w = (a + 180.0).rem_euclid(360.0) - 180.0;
    if w <= -180.0 {
        w + 360.0
    } else {
        w
    }
}

/// A planar pose of the sensor in the world (work) frame: centre position in mm and heading
/// in degrees. The sensor's local +x axis points along `yaw_deg`; at edge yaw 0 that axis is
/// the edge's outward normal and the local +y axis is the counter-clockwise tangent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    pub x_mm: f64,
    pub y_mm: f64,
    pub yaw_deg: f64,
}

impl Pose2 {
    pub fn new(x_mm: f64, y_mm: f64, yaw_deg: f64) -> Self {
        Self {
            x_mm,
            y_mm,
            yaw_deg,
        }
    }

    pub fn position(&self) -> Point2<f64> {
        Point2::new(self.x_mm, self.y_mm)
    }

    /// The pose as a nalgebra isometry (sensor frame → world frame).
    pub fn isometry(&self) -> Isometry2<f64> {
        Isometry2::new(
            Vector2::new(self.x_mm, self.y_mm),
            self.yaw_deg.to_radians(),
        )
    }

    pub fn from_isometry(iso: &Isometry2<f64>) -> Self {
        Self {
            x_mm: iso.translation.x,
            y_mm: iso.translation.y,
            yaw_deg: wrap_deg(iso.rotation.angle().to_degrees()),
        }
    }

    /// Apply a motion expressed in the sensor's own frame: `self ∘ delta`.
    pub fn compose(&self, delta: &Pose2) -> Pose2 {
        Self::from_isometry(&(self.isometry() * delta.isometry()))
    }

    /// The motion `delta` with `self ∘ delta = other`, in this pose's frame.
    pub fn between(&self, other: &Pose2) -> Pose2 {
        Self::from_isometry(&(self.isometry().inverse() * other.isometry()))
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.x_mm.is_finite() && self.y_mm.is_finite() && self.yaw_deg.is_finite()
    }

    /// The sensor pose that has edge-relative pose `edge` at boundary point `b`.
    pub fn from_edge(b: &BoundaryPoint, edge: EdgePose) -> Pose2 {
        let c = b.point + b.normal * edge.x_mm;
        let normal_deg = b.normal.y.atan2(b.normal.x).to_degrees();
        Pose2::new(c.x, c.y, wrap_deg(normal_deg + edge.yaw_deg))
    }
}

/// The sensor's pose relative to the edge at the closest boundary point (the label the
/// estimator learns; the conventions are in `docs/conventions.md`):
/// `x_mm` is the signed distance of the sensor centre from the edge along the outward normal
/// (positive off the object), `yaw_deg` the sensor heading minus the normal's direction,
/// wrapped to (−180, 180].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EdgePose {
    pub x_mm: f64,
    pub yaw_deg: f64,
}

impl EdgePose {
    pub fn new(x_mm: f64, yaw_deg: f64) -> Self {
        Self { x_mm, yaw_deg }
    }

    /// The edge-relative pose of `sensor` against `contour`.
    pub fn of(contour: &dyn Contour, sensor: &Pose2) -> EdgePose {
        let (b, x_mm) = contour.closest_with_distance(sensor.position());
        let normal_deg = b.normal.y.atan2(b.normal.x).to_degrees();
        EdgePose {
            x_mm,
            yaw_deg: wrap_deg(sensor.yaw_deg - normal_deg),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Disk;

    #[test]
    fn wrap_is_half_open() {
        assert_eq!(wrap_deg(180.0), 180.0);
        assert_eq!(wrap_deg(-180.0), 180.0);
        assert!((wrap_deg(190.0) + 170.0).abs() < 1e-12);
        assert!((wrap_deg(-725.0) + 5.0).abs() < 1e-9);
    }

    #[test]
    fn edge_pose_round_trips_through_from_edge() {
        let disk = Disk::default();
        let b = disk.point_at(40.0);
        let e = EdgePose::new(-2.5, 30.0);
        let p = Pose2::from_edge(&b, e);
        let back = EdgePose::of(&disk, &p);
        assert!((back.x_mm - e.x_mm).abs() < 1e-9);
        assert!((back.yaw_deg - e.yaw_deg).abs() < 1e-9);
    }

    #[test]
    fn compose_then_between_is_identity() {
        let a = Pose2::new(3.0, -4.0, 70.0);
        let d = Pose2::new(0.5, 1.0, -10.0);
        let b = a.compose(&d);
        let back = a.between(&b);
        assert!((back.x_mm - d.x_mm).abs() < 1e-9);
        assert!((back.y_mm - d.y_mm).abs() < 1e-9);
        assert!((back.yaw_deg - d.yaw_deg).abs() < 1e-9);
    }
}
