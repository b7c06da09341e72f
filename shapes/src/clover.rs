use crate::polyline::{PolylineCore, VertexNormals};
use crate::ShapeError;
use nalgebra::{Point2, Vector2};
use std::f64::consts::TAU;

/// A four-lobed clover: the polar curve
///
/// `r(θ) = R̄ + a·cos(4θ)`, centred at the origin,
///
/// with mean radius `R̄` = 46.5 mm and lobe amplitude `a` = 8.5 mm by default: lobe tips at
/// r = 55 mm on the ±x and ±y axes (110 mm across), necks at r = 38 mm on the diagonals. The
/// necks are concave whenever `a > R̄/17`; at the defaults the boundary's radius of curvature
/// is about 15.8 mm at a lobe tip and −14.7 mm (concave) at a neck.
///
/// Representation: a dense polyline of [`Clover::VERTICES`] vertices at equal steps of θ,
/// with the curve's exact normals at the vertices (interpolated along each segment);
/// distances are exact to that polyline, which lies within 0.3 µm of the curve. Perimeter
/// and area are the polyline's. Arc length starts at θ = 0, the lobe tip on the +x axis,
/// and runs counter-clockwise, as for [`crate::Disk`].
#[derive(Debug, Clone)]
pub struct Clover {
    mean_radius: f64,
    amplitude: f64,
    core: PolylineCore,
}

impl Clover {
    /// Default mean radius R̄, mm.
    pub const DEFAULT_MEAN_RADIUS_MM: f64 = 46.5;
    /// Default lobe amplitude a, mm.
    pub const DEFAULT_AMPLITUDE_MM: f64 = 8.5;
    /// Number of lobes (fixed).
    pub const LOBES: u32 = 4;
    /// Polyline vertices.
    pub const VERTICES: usize = 2048;

    /// A clover `r(θ) = mean_radius_mm + amplitude_mm·cos(4θ)`; needs
    /// `0 < amplitude_mm < mean_radius_mm`, both finite.
    pub fn new(mean_radius_mm: f64, amplitude_mm: f64) -> Result<Self, ShapeError> {
        if !(mean_radius_mm.is_finite() && mean_radius_mm > 0.0) {
            return Err(ShapeError::NonPositive {
                name: "clover mean radius",
                value: mean_radius_mm,
            });
        }
        if !(amplitude_mm.is_finite() && amplitude_mm > 0.0 && amplitude_mm < mean_radius_mm) {
            return Err(ShapeError::OutOfRange {
                name: "clover amplitude",
                value: amplitude_mm,
                range: format!("(0, {mean_radius_mm}) (below the mean radius)"),
            });
        }
        let k = Self::LOBES as f64;
        let n = Self::VERTICES;
        let mut pts = Vec::with_capacity(n);
        let mut normals = Vec::with_capacity(n);
        for i in 0..n {
            let th = TAU * i as f64 / n as f64;
            let (s, c) = th.sin_cos();
            let r = mean_radius_mm + amplitude_mm * (k * th).cos();
            let dr = -amplitude_mm * k * (k * th).sin();
            pts.push(Point2::new(r * c, r * s));
            // Tangent dC/dθ; the outward normal of a CCW curve is the tangent turned clockwise.
            let t = Vector2::new(dr * c - r * s, dr * s + r * c);
            normals.push(Some(Vector2::new(t.y, -t.x).normalize()));
        }
        let core = PolylineCore::new(pts, VertexNormals::Given(normals))?;
        Ok(Self {
            mean_radius: mean_radius_mm,
            amplitude: amplitude_mm,
            core,
        })
    }

    /// Mean radius R̄, mm.
    pub fn mean_radius(&self) -> f64 {
        self.mean_radius
    }

    /// Lobe amplitude a, mm.
    pub fn amplitude(&self) -> f64 {
        self.amplitude
    }

    /// The exact curve's radius at polar angle `theta_rad`.
    pub fn radius_at(&self, theta_rad: f64) -> f64 {
        self.mean_radius + self.amplitude * (Self::LOBES as f64 * theta_rad).cos()
    }
}

impl Default for Clover {
    fn default() -> Self {
        Self::new(Self::DEFAULT_MEAN_RADIUS_MM, Self::DEFAULT_AMPLITUDE_MM)
            .expect("the default clover parameters are valid")
    }
}

crate::polyline::contour_via_core!(Clover, |_s| "clover");
