use crate::polyline::{signed_area, PolylineCore, VertexNormals, CORNER_TURN_DEG};
use crate::ShapeError;
use nalgebra::Point2;
use std::path::Path;

/// A user polygon: a closed, simple outline given as points.
///
/// Definition: the points are joined in order and the last is joined back to the first
/// (implicitly closed; a repeated first point at the end is dropped, as are consecutive
/// duplicates). Either winding is accepted and normalised to counter-clockwise. The outline
/// must have at least 3 distinct points, finite coordinates, non-zero area and no crossing
/// or touching segments.
///
/// Arc length starts at the rightmost vertex (largest x; among equals, the one whose y is
/// closest to the area centroid's, then the first) and runs counter-clockwise, matching
/// [`crate::Disk`] whose start is its rightmost point.
///
/// Normals: a vertex where the outline turns by more than 10° is a corner (the normal exactly
/// there is the bisector of its two sides; each side keeps its own normal); at gentler
/// vertices, taken to sample a smooth curve, the normal is interpolated along the segments.
#[derive(Debug, Clone)]
pub struct Polygon {
    name: String,
    core: PolylineCore,
}

impl Polygon {
    /// Corner threshold: vertices turning by more than this many degrees are corners.
    pub const CORNER_TURN_DEG: f64 = CORNER_TURN_DEG;

    /// A polygon named `polygon` from its outline points, mm.
    pub fn new(points: Vec<Point2<f64>>) -> Result<Self, ShapeError> {
        Self::with_name("polygon", points)
    }

    /// A polygon with the given name (used in file names and reports).
    pub fn with_name(name: &str, points: Vec<Point2<f64>>) -> Result<Self, ShapeError> {
        for (index, p) in points.iter().enumerate() {
            if !(p.x.is_finite() && p.y.is_finite()) {
                return Err(ShapeError::NonFinite {
                    index,
                    x: p.x,
                    y: p.y,
                });
            }
        }
        let mut pts: Vec<Point2<f64>> = Vec::with_capacity(points.len());
        for p in points {
            if pts.last() != Some(&p) {
                pts.push(p);
            }
        }
        while pts.len() > 1 && pts.first() == pts.last() {
            pts.pop();
        }
        if pts.len() < 3 {
            return Err(ShapeError::TooFewPoints {
                needed: 3,
                got: pts.len(),
            });
        }
        let area = signed_area(&pts);
        let scale = {
            let (mut lo, mut hi) = (pts[0], pts[0]);
            for p in &pts {
                lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
                hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
            }
            (hi - lo).norm_squared()
        };
        if area.is_nan() || area.abs() <= 1e-12 * scale {
            return Err(ShapeError::ZeroArea);
        }
        if area < 0.0 {
            pts.reverse();
        }
        let centroid_y = {
            let n = pts.len();
            let mut cy = 0.0;
            let mut a2 = 0.0;
            for i in 0..n {
                let (p, q) = (pts[i], pts[(i + 1) % n]);
                let c = p.x * q.y - q.x * p.y;
                cy += (p.y + q.y) * c;
                a2 += c;
            }
            cy / (3.0 * a2)
        };
        let start = (0..pts.len())
            .min_by(|&i, &j| {
                pts[j]
                    .x
                    .total_cmp(&pts[i].x)
                    .then(
                        (pts[i].y - centroid_y)
                            .abs()
                            .total_cmp(&(pts[j].y - centroid_y).abs()),
                    )
                    .then(i.cmp(&j))
            })
            .unwrap_or(0);
        pts.rotate_left(start);
        let core = PolylineCore::new(pts, VertexNormals::Auto)?;
        if let Some((first, second)) = core.find_self_intersection() {
            return Err(ShapeError::SelfIntersecting { first, second });
        }
        Ok(Self {
            name: name.to_string(),
            core,
        })
    }

    /// Load a polygon from a CSV file with a header row containing `x_mm,y_mm` (other columns
    /// ignored). The polygon is named after the file stem. Errors name the file, and for a bad
    /// cell its line and column.
    pub fn from_csv(path: &Path) -> Result<Self, ShapeError> {
        let pts = crate::csvio::read_points_csv(path)?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "polygon".to_string());
        Self::with_name(&name, pts).map_err(|e| ShapeError::InFile {
            path: path.display().to_string(),
            source: Box::new(e),
        })
    }

    /// The normalised vertices (counter-clockwise, starting at the arc-length origin), mm.
    pub fn vertices(&self) -> &[Point2<f64>] {
        self.core.vertices()
    }
}

crate::polyline::contour_via_core!(Polygon, |s| &s.name);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Contour;

    fn sq(cw: bool) -> Vec<Point2<f64>> {
        let mut v = vec![
            Point2::new(0.0, 0.0),
            Point2::new(10.0, 0.0),
            Point2::new(10.0, 10.0),
            Point2::new(0.0, 10.0),
        ];
        if cw {
            v.reverse();
        }
        v
    }

    #[test]
    fn either_winding_gives_the_same_ccw_polygon() -> Result<(), ShapeError> {
        let a = Polygon::new(sq(false))?;
        let b = Polygon::new(sq(true))?;
        assert_eq!(a.vertices(), b.vertices());
        assert!((a.area() - 100.0).abs() < 1e-12);
        // Start: rightmost vertices are (10,0) and (10,10), equally far from centroid y = 5:
        // the first in CCW order after normalisation wins; the tangent at s = 0.5 points +y
        // on the right side or +x on the bottom.
        assert!(a.contains(Point2::new(5.0, 5.0)));
        assert!(!a.contains(Point2::new(15.0, 5.0)));
        Ok(())
    }

    #[test]
    fn rejects_degenerate_outlines() {
        assert!(matches!(
            Polygon::new(vec![Point2::new(0.0, 0.0), Point2::new(1.0, 0.0)]),
            Err(ShapeError::TooFewPoints { got: 2, .. })
        ));
        assert!(matches!(
            Polygon::new(vec![
                Point2::new(0.0, 0.0),
                Point2::new(1.0, 1.0),
                Point2::new(2.0, 2.0)
            ]),
            Err(ShapeError::ZeroArea)
        ));
        assert!(matches!(
            Polygon::new(vec![
                Point2::new(0.0, 0.0),
                Point2::new(f64::NAN, 1.0),
                Point2::new(2.0, 0.0)
            ]),
            Err(ShapeError::NonFinite { index: 1, .. })
        ));
        let bow = vec![
            Point2::new(0.0, 0.0),
            Point2::new(10.0, 10.0),
            Point2::new(10.0, 0.0),
            Point2::new(0.0, 10.0),
            Point2::new(-5.0, 5.0),
        ];
        assert!(matches!(
            Polygon::new(bow),
            Err(ShapeError::SelfIntersecting { .. })
        ));
    }

    #[test]
    fn closing_duplicate_is_dropped() -> Result<(), ShapeError> {
        let mut v = sq(false);
        v.push(v[0]);
        assert_eq!(Polygon::new(v)?.vertices().len(), 4);
        Ok(())
    }
}
