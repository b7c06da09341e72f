use crate::{Aabb, BoundaryPoint, Contour};
use nalgebra::{Isometry2, Point2, Vector2};
use std::sync::Arc;

/// Another contour moved rigidly: rotated by `rotation_deg` (counter-clockwise, about the
/// inner contour's own origin) and then translated by `offset` (mm). A world point `p`
/// corresponds to the inner point `R⁻¹·(p − offset)`.
///
/// Arc length, perimeter, area and the name are the inner contour's; points, normals and
/// tangents are carried into the world frame. The offset and rotation should be finite
/// (the CLI checks them); non-finite ones give non-finite answers.
#[derive(Debug, Clone)]
pub struct Placed {
    inner: Arc<dyn Contour>,
    offset: Vector2<f64>,
    rotation_deg: f64,
    iso: Isometry2<f64>,
}

impl Placed {
    pub fn new(inner: Arc<dyn Contour>, offset: Vector2<f64>, rotation_deg: f64) -> Self {
        Self {
            inner,
            offset,
            rotation_deg,
            iso: Isometry2::new(offset, rotation_deg.to_radians()),
        }
    }

    pub fn inner(&self) -> &Arc<dyn Contour> {
        &self.inner
    }

    pub fn offset(&self) -> Vector2<f64> {
        self.offset
    }

    pub fn rotation_deg(&self) -> f64 {
        self.rotation_deg
    }

    fn to_inner(&self, p: Point2<f64>) -> Point2<f64> {
        self.iso.inverse_transform_point(&p)
    }

    fn to_world(&self, b: BoundaryPoint) -> BoundaryPoint {
        BoundaryPoint {
            point: self.iso.transform_point(&b.point),
            normal: self.iso.transform_vector(&b.normal),
            tangent: self.iso.transform_vector(&b.tangent),
            s: b.s,
        }
    }
}

impl Contour for Placed {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn signed_distance(&self, p: Point2<f64>) -> f64 {
        self.inner.signed_distance(self.to_inner(p))
    }
    fn contains(&self, p: Point2<f64>) -> bool {
        self.inner.contains(self.to_inner(p))
    }
    fn closest(&self, p: Point2<f64>) -> BoundaryPoint {
        self.to_world(self.inner.closest(self.to_inner(p)))
    }
    fn closest_with_distance(&self, p: Point2<f64>) -> (BoundaryPoint, f64) {
        let (b, d) = self.inner.closest_with_distance(self.to_inner(p));
        (self.to_world(b), d)
    }
    fn point_at(&self, s: f64) -> BoundaryPoint {
        self.to_world(self.inner.point_at(s))
    }
    fn arc_length_of(&self, p: Point2<f64>) -> f64 {
        self.inner.arc_length_of(self.to_inner(p))
    }
    fn perimeter(&self) -> f64 {
        self.inner.perimeter()
    }
    fn area(&self) -> f64 {
        self.inner.area()
    }
    fn polyline(&self, n: usize) -> Vec<Point2<f64>> {
        self.inner
            .polyline(n)
            .into_iter()
            .map(|p| self.iso.transform_point(&p))
            .collect()
    }
    /// The box around the rotated inner box (conservative when rotated).
    fn bounding_box(&self) -> Aabb {
        let b = self.inner.bounding_box();
        let corners = [
            Point2::new(b.min.x, b.min.y),
            Point2::new(b.max.x, b.min.y),
            Point2::new(b.max.x, b.max.y),
            Point2::new(b.min.x, b.max.y),
        ]
        .map(|c| self.iso.transform_point(&c));
        let mut min = corners[0];
        let mut max = corners[0];
        for c in &corners[1..] {
            min = Point2::new(min.x.min(c.x), min.y.min(c.y));
            max = Point2::new(max.x.max(c.x), max.y.max(c.y));
        }
        Aabb { min, max }
    }
    fn circle(&self) -> Option<(Point2<f64>, f64)> {
        self.inner
            .circle()
            .map(|(c, r)| (self.iso.transform_point(&c), r))
    }
}
