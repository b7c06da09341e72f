use crate::{Aabb, BoundaryPoint, Contour, ShapeError};
use nalgebra::{Point2, Vector2};
use std::f64::consts::TAU;

/// A disk of radius `radius` mm centred at `centre`. Arc length starts at angle 0 (the +x
/// side) and runs counter-clockwise.
#[derive(Debug, Clone, PartialEq)]
pub struct Disk {
    centre: Point2<f64>,
    radius: f64,
}

impl Disk {
    /// The paper's disk: radius 50 mm, at the origin.
    pub const DEFAULT_RADIUS_MM: f64 = 50.0;

    /// A disk of the given radius at `centre`.
    pub fn new(centre: Point2<f64>, radius: f64) -> Result<Self, ShapeError> {
        if !(radius.is_finite() && radius > 0.0) {
            return Err(ShapeError::NonPositive {
                name: "radius",
                value: radius,
            });
        }
        if !(centre.x.is_finite() && centre.y.is_finite()) {
            return Err(ShapeError::NonFinite {
                index: 0,
                x: centre.x,
                y: centre.y,
            });
        }
        Ok(Self { centre, radius })
    }

    pub fn centre(&self) -> Point2<f64> {
        self.centre
    }

    pub fn radius(&self) -> f64 {
        self.radius
    }

    fn at_angle(&self, theta: f64) -> BoundaryPoint {
        let normal = Vector2::new(theta.cos(), theta.sin());
        BoundaryPoint {
            point: self.centre + normal * self.radius,
            normal,
            tangent: Vector2::new(-normal.y, normal.x),
            s: theta.rem_euclid(TAU) * self.radius,
        }
    }
}

impl Default for Disk {
    fn default() -> Self {
        Self {
            centre: Point2::origin(),
            radius: Self::DEFAULT_RADIUS_MM,
        }
    }
}

impl Contour for Disk {
    fn name(&self) -> &str {
        "disk"
    }

    fn signed_distance(&self, p: Point2<f64>) -> f64 {
        (p - self.centre).norm() - self.radius
    }

    fn closest(&self, p: Point2<f64>) -> BoundaryPoint {
        let d = p - self.centre;
        // The centre itself is equidistant from every boundary point: pick angle 0.
        let theta = if d.norm() > 0.0 { d.y.atan2(d.x) } else { 0.0 };
        self.at_angle(theta)
    }

    fn point_at(&self, s: f64) -> BoundaryPoint {
        self.at_angle(s / self.radius)
    }

    fn perimeter(&self) -> f64 {
        TAU * self.radius
    }

    fn area(&self) -> f64 {
        std::f64::consts::PI * self.radius * self.radius
    }

    fn bounding_box(&self) -> Aabb {
        let r = Vector2::new(self.radius, self.radius);
        Aabb {
            min: self.centre - r,
            max: self.centre + r,
        }
    }

    fn circle(&self) -> Option<(Point2<f64>, f64)> {
        Some((self.centre, self.radius))
    }
}
