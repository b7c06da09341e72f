use crate::polyline::{PolylineCore, VertexNormals};
use crate::ShapeError;
use nalgebra::{Point2, Vector2};
use std::f64::consts::TAU;

/// A teardrop: the convex hull of a circle of radius `r` and a point (the corner).
///
/// With length `L` (from the far side of the circle to the corner) the circle is centred at
/// `(r − L/2, 0)` and the corner is at `(L/2, 0)`, so the shape spans x ∈ [−L/2, L/2] and is
/// symmetric about the x axis. Defaults: r = 35 mm, L = 120 mm. The two straight sides are
/// tangent to the circle at polar angles ±φ about its centre, `φ = acos(r / (L − r))`
/// (65.7° by default), and meet at the corner with an interior angle of `2·asin(r / (L − r))`
/// (48.6° by default); each side is `sqrt((L − r)² − r²)` long (77.5 mm).
///
/// Representation: the corner, then [`Teardrop::ARC_SEGMENTS`] + 1 vertices on the circular
/// arc from +φ through 180° to −φ, with the circle's exact radial normals at the arc vertices;
/// the sides are exact straight segments. Distances are exact to that polyline (the arc is
/// within 0.1 µm of the circle). Perimeter and area are the polyline's.
///
/// The corner: exactly at the corner the normal is the bisector of the two sides' normals,
/// i.e. +x (pointing out of the tip); along each side the normal is that side's normal.
/// Arc length starts at the corner (the boundary point on the +x axis, as for
/// [`crate::Disk`]) and runs counter-clockwise: up the upper side, around the arc, back down
/// the lower side.
#[derive(Debug, Clone)]
pub struct Teardrop {
    radius: f64,
    length: f64,
    core: PolylineCore,
}

impl Teardrop {
    /// Default radius of the round end, mm.
    pub const DEFAULT_RADIUS_MM: f64 = 35.0;
    /// Default overall length, mm.
    pub const DEFAULT_LENGTH_MM: f64 = 120.0;
    /// Segments on the circular arc.
    pub const ARC_SEGMENTS: usize = 1536;

    /// A teardrop with round-end radius `radius_mm` and overall length `length_mm`; needs
    /// `length_mm > 2·radius_mm > 0`.
    pub fn new(radius_mm: f64, length_mm: f64) -> Result<Self, ShapeError> {
        if !(radius_mm.is_finite() && radius_mm > 0.0) {
            return Err(ShapeError::NonPositive {
                name: "teardrop radius",
                value: radius_mm,
            });
        }
        if !(length_mm.is_finite() && length_mm > 2.0 * radius_mm) {
            return Err(ShapeError::OutOfRange {
                name: "teardrop length",
                value: length_mm,
                range: format!("> {} (twice the radius)", 2.0 * radius_mm),
            });
        }
        let centre = Point2::new(radius_mm - length_mm / 2.0, 0.0);
        let apex = Point2::new(length_mm / 2.0, 0.0);
        let phi = (radius_mm / (length_mm - radius_mm)).acos();
        let m = Self::ARC_SEGMENTS;
        let mut pts = Vec::with_capacity(m + 2);
        let mut normals = Vec::with_capacity(m + 2);
        pts.push(apex);
        normals.push(None);
        for k in 0..=m {
            let a = phi + (TAU - 2.0 * phi) * k as f64 / m as f64;
            let nrm = Vector2::new(a.cos(), a.sin());
            pts.push(centre + nrm * radius_mm);
            normals.push(Some(nrm));
        }
        let core = PolylineCore::new(pts, VertexNormals::Given(normals))?;
        Ok(Self {
            radius: radius_mm,
            length: length_mm,
            core,
        })
    }

    /// Radius of the round end, mm.
    pub fn radius(&self) -> f64 {
        self.radius
    }

    /// Overall length, mm.
    pub fn length(&self) -> f64 {
        self.length
    }

    /// The sharp corner, mm.
    pub fn corner(&self) -> Point2<f64> {
        Point2::new(self.length / 2.0, 0.0)
    }

    /// Centre of the round end, mm.
    pub fn circle_centre(&self) -> Point2<f64> {
        Point2::new(self.radius - self.length / 2.0, 0.0)
    }
}

impl Default for Teardrop {
    fn default() -> Self {
        Self::new(Self::DEFAULT_RADIUS_MM, Self::DEFAULT_LENGTH_MM)
            .expect("the default teardrop parameters are valid")
    }
}

crate::polyline::contour_via_core!(Teardrop, |_s| "teardrop");
