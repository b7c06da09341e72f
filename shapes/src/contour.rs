use nalgebra::{Point2, Vector2};

/// The closest point on a contour to a query point, with the local frame of the edge there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundaryPoint {
    /// The point on the boundary, mm.
    pub point: Point2<f64>,
    /// Unit outward normal (pointing off the object), at `point`.
    pub normal: Vector2<f64>,
    /// Unit tangent, counter-clockwise around the object: `normal` rotated by +90°.
    pub tangent: Vector2<f64>,
    /// Arc length of `point` from the contour's start, mm, in `[0, perimeter)`.
    pub s: f64,
}

/// Axis-aligned bounding box, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: Point2<f64>,
    pub max: Point2<f64>,
}

/// A closed, simple, counter-clockwise 2D boundary of an object region.
///
/// Conventions: signed distance is negative inside the object; arc length `s` runs
/// counter-clockwise from a shape-defined start point and wraps at [`Contour::perimeter`].
pub trait Contour: Send + Sync + std::fmt::Debug {
    /// Short name used in files and flags (`disk`, `clover`, `teardrop`, or a file stem).
    fn name(&self) -> &str;
    /// Signed distance of `p` to the boundary, mm; negative inside.
    fn signed_distance(&self, p: Point2<f64>) -> f64;
    /// Whether `p` lies inside the object region (boundary counts as outside).
    fn contains(&self, p: Point2<f64>) -> bool {
        self.signed_distance(p) < 0.0
    }
    /// Closest boundary point to `p` with its outward normal, tangent and arc length.
    fn closest(&self, p: Point2<f64>) -> BoundaryPoint;
    /// [`Contour::closest`] and [`Contour::signed_distance`] of `p` together; polyline shapes
    /// answer both from one search.
    fn closest_with_distance(&self, p: Point2<f64>) -> (BoundaryPoint, f64) {
        (self.closest(p), self.signed_distance(p))
    }
    /// Boundary point at arc length `s` (any real `s`; wrapped into `[0, perimeter)`).
    fn point_at(&self, s: f64) -> BoundaryPoint;
    /// Arc length of the boundary point closest to `p`.
    fn arc_length_of(&self, p: Point2<f64>) -> f64 {
        self.closest(p).s
    }
    /// Perimeter, mm.
    fn perimeter(&self) -> f64;
    /// Enclosed area, mm².
    fn area(&self) -> f64;
    /// A dense closed polyline of `n` points, counter-clockwise, equally spaced in arc length
    /// (the first point is not repeated at the end).
    fn polyline(&self, n: usize) -> Vec<Point2<f64>> {
        let p = self.perimeter();
        (0..n)
            .map(|i| self.point_at(p * i as f64 / n as f64).point)
            .collect()
    }
    /// Bounding box of the region.
    fn bounding_box(&self) -> Aabb;
    /// `Some((centre, radius))` when the contour is a circle (the radial MAE/MSE metrics
    /// need one); `None` otherwise.
    fn circle(&self) -> Option<(Point2<f64>, f64)> {
        None
    }
}
