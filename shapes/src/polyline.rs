//! The dense-polyline core behind [`Clover`](crate::Clover), [`Teardrop`](crate::Teardrop) and
//! [`Polygon`](crate::Polygon).
//!
//! A closed counter-clockwise polyline with cumulative arc lengths, per-segment outward
//! normals, per-vertex normals and a bounding-volume hierarchy over the segments, so that the
//! closest-point query (the simulator asks it for every pin at every physics step) visits a
//! few dozen segments instead of thousands.
//!
//! Normals: a vertex is either *smooth* (it samples a smooth curve; it carries a normal, either
//! the curve's exact normal given by the shape or the bisector of its two segments) or a
//! *corner* (a real kink). Along a segment the normal is interpolated between the segment's
//! end normals, where a corner end contributes the segment's own normal; so the normal is
//! continuous along smooth stretches and constant along a straight side that ends in a corner.
//! Exactly at a corner vertex the normal is the bisector of the two adjacent segment normals.
//!
//! Sign of the distance: from the side of the closest segment, or, when the closest point is a
//! vertex, from the side of the vertex's pseudo-normal (the sum of its two segment normals),
//! which is exact for a simple polygon.

use crate::{Aabb, BoundaryPoint, ShapeError};
use nalgebra::{Point2, Vector2};

/// Turning angle (degrees) above which [`VertexNormals::Auto`] treats a vertex as a corner.
pub(crate) const CORNER_TURN_DEG: f64 = 10.0;

/// Segments per BVH leaf.
const LEAF_SIZE: usize = 4;

/// How vertex normals are chosen.
pub(crate) enum VertexNormals {
    /// Vertices turning by more than [`CORNER_TURN_DEG`] are corners; the others are smooth
    /// with the bisector normal.
    Auto,
    /// Per vertex: `Some(n)` = smooth with unit outward normal `n`, `None` = corner.
    Given(Vec<Option<Vector2<f64>>>),
}

#[derive(Debug, Clone, Copy)]
struct Node {
    min: [f64; 2],
    max: [f64; 2],
    /// Leaf: first index into `order`; inner node: index of the left child (right = left + 1).
    first: u32,
    /// Leaf: number of segments (> 0); inner node: 0.
    count: u32,
}

/// Closed CCW polyline with fast closest-point queries.
#[derive(Debug, Clone)]
pub(crate) struct PolylineCore {
    pts: Vec<Point2<f64>>,
    /// `cum[i]` = arc length at vertex `i`; `cum[n]` = perimeter.
    cum: Vec<f64>,
    seg_normal: Vec<Vector2<f64>>,
    /// Normal used at each vertex: the given/bisector normal (smooth) or the bisector (corner).
    vert_normal: Vec<Vector2<f64>>,
    /// Pseudo-normal (sum of the two adjacent segment normals) for the sign test at vertices.
    vert_pseudo: Vec<Vector2<f64>>,
    smooth: Vec<bool>,
    area: f64,
    bbox: Aabb,
    nodes: Vec<Node>,
    /// Segment data in BVH leaf order: start point, direction (end − start), original index.
    leaf_a: Vec<[f64; 2]>,
    leaf_d: Vec<[f64; 2]>,
    leaf_idx: Vec<u32>,
}

/// Signed area of a closed polygon (positive when counter-clockwise), mm².
pub(crate) fn signed_area(pts: &[Point2<f64>]) -> f64 {
    let n = pts.len();
    let mut a = 0.0;
    for i in 0..n {
        let p = pts[i];
        let q = pts[(i + 1) % n];
        a += p.x * q.y - q.x * p.y;
    }
    0.5 * a
}

/// Perimeter of a closed polygon, mm.
pub(crate) fn closed_perimeter(pts: &[Point2<f64>]) -> f64 {
    let n = pts.len();
    (0..n).map(|i| (pts[(i + 1) % n] - pts[i]).norm()).sum()
}

fn rot_cw(v: Vector2<f64>) -> Vector2<f64> {
    Vector2::new(v.y, -v.x)
}

impl PolylineCore {
    /// Build from counter-clockwise vertices (not repeated at the end). The caller guarantees
    /// at least 3 finite vertices, no zero-length segments and positive area.
    pub(crate) fn new(pts: Vec<Point2<f64>>, normals: VertexNormals) -> Result<Self, ShapeError> {
        let n = pts.len();
        if n < 3 {
            return Err(ShapeError::TooFewPoints { needed: 3, got: n });
        }
        let mut cum = Vec::with_capacity(n + 1);
        let mut seg_normal = Vec::with_capacity(n);
        cum.push(0.0);
        for i in 0..n {
            let d = pts[(i + 1) % n] - pts[i];
            let len = d.norm();
            if len.is_nan() || len <= 0.0 {
                return Err(ShapeError::ZeroArea);
            }
            cum.push(cum[i] + len);
            seg_normal.push(rot_cw(d / len));
        }
        let area = signed_area(&pts);
        if area.is_nan() || area <= 0.0 {
            return Err(ShapeError::ZeroArea);
        }
        let given = match normals {
            VertexNormals::Auto => None,
            VertexNormals::Given(v) => {
                if v.len() != n {
                    return Err(ShapeError::TooFewPoints {
                        needed: n,
                        got: v.len(),
                    });
                }
                Some(v)
            }
        };
        let cos_corner = CORNER_TURN_DEG.to_radians().cos();
        let mut vert_normal = Vec::with_capacity(n);
        let mut vert_pseudo = Vec::with_capacity(n);
        let mut smooth = Vec::with_capacity(n);
        for i in 0..n {
            let prev = seg_normal[(i + n - 1) % n];
            let next = seg_normal[i];
            let pseudo = prev + next;
            let bis = if pseudo.norm() > 1e-12 {
                pseudo.normalize()
            } else {
                next
            };
            vert_pseudo.push(pseudo);
            match &given {
                None => {
                    let is_smooth = prev.dot(&next) >= cos_corner;
                    smooth.push(is_smooth);
                    vert_normal.push(bis);
                }
                Some(g) => match g[i] {
                    Some(nv) if nv.norm() > 0.0 && nv.iter().all(|c| c.is_finite()) => {
                        smooth.push(true);
                        vert_normal.push(nv.normalize());
                    }
                    _ => {
                        smooth.push(false);
                        vert_normal.push(bis);
                    }
                },
            }
        }
        let mut min = pts[0];
        let mut max = pts[0];
        for p in &pts {
            min = Point2::new(min.x.min(p.x), min.y.min(p.y));
            max = Point2::new(max.x.max(p.x), max.y.max(p.y));
        }
        let mut core = Self {
            pts,
            cum,
            seg_normal,
            vert_normal,
            vert_pseudo,
            smooth,
            area,
            bbox: Aabb { min, max },
            nodes: Vec::new(),
            leaf_a: Vec::new(),
            leaf_d: Vec::new(),
            leaf_idx: Vec::new(),
        };
        core.build_bvh();
        Ok(core)
    }

    fn seg(&self, i: usize) -> (Point2<f64>, Point2<f64>) {
        (self.pts[i], self.pts[(i + 1) % self.pts.len()])
    }

    fn build_bvh(&mut self) {
        let n = self.pts.len();
        let mut order: Vec<u32> = (0..n as u32).collect();
        let centres: Vec<Point2<f64>> = (0..n)
            .map(|i| {
                let (a, b) = self.seg(i);
                nalgebra::center(&a, &b)
            })
            .collect();
        let mut nodes = Vec::with_capacity(2 * n / LEAF_SIZE + 2);
        nodes.push(Node {
            min: [0.0; 2],
            max: [0.0; 2],
            first: 0,
            count: 0,
        });
        // Iterative build: (node index, range start, range end).
        let mut todo = vec![(0usize, 0usize, n)];
        while let Some((ni, lo, hi)) = todo.pop() {
            let mut mn = [f64::INFINITY; 2];
            let mut mx = [f64::NEG_INFINITY; 2];
            let mut cmn = [f64::INFINITY; 2];
            let mut cmx = [f64::NEG_INFINITY; 2];
            for &s in &order[lo..hi] {
                let (a, b) = self.seg(s as usize);
                for k in 0..2 {
                    mn[k] = mn[k].min(a[k]).min(b[k]);
                    mx[k] = mx[k].max(a[k]).max(b[k]);
                    let c = centres[s as usize][k];
                    cmn[k] = cmn[k].min(c);
                    cmx[k] = cmx[k].max(c);
                }
            }
            nodes[ni].min = mn;
            nodes[ni].max = mx;
            if hi - lo <= LEAF_SIZE {
                nodes[ni].first = lo as u32;
                nodes[ni].count = (hi - lo) as u32;
                continue;
            }
            let axis = if cmx[0] - cmn[0] >= cmx[1] - cmn[1] {
                0
            } else {
                1
            };
            let mid = (lo + hi) / 2;
            order[lo..hi].select_nth_unstable_by(mid - lo, |&p, &q| {
                centres[p as usize][axis].total_cmp(&centres[q as usize][axis])
            });
            let left = nodes.len();
            let blank = Node {
                min: [0.0; 2],
                max: [0.0; 2],
                first: 0,
                count: 0,
            };
            nodes.push(blank);
            nodes.push(blank);
            nodes[ni].first = left as u32;
            nodes[ni].count = 0;
            todo.push((left, lo, mid));
            todo.push((left + 1, mid, hi));
        }
        self.leaf_a = order
            .iter()
            .map(|&s| {
                let a = self.pts[s as usize];
                [a.x, a.y]
            })
            .collect();
        self.leaf_d = order
            .iter()
            .map(|&s| {
                let (a, b) = self.seg(s as usize);
                [b.x - a.x, b.y - a.y]
            })
            .collect();
        self.leaf_idx = order;
        self.nodes = nodes;
    }

    /// Nearest segment to `p`: (segment index, parameter t in [0, 1], squared distance).
    fn nearest(&self, p: Point2<f64>) -> (usize, f64, f64) {
        let (px, py) = (p.x, p.y);
        let box_d2 = |nd: &Node| {
            let dx = (nd.min[0] - px).max(px - nd.max[0]).max(0.0);
            let dy = (nd.min[1] - py).max(py - nd.max[1]).max(0.0);
            dx * dx + dy * dy
        };
        let mut best = (0usize, 0.0f64, f64::INFINITY);
        let mut stack: [(u32, f64); 64] = [(0, 0.0); 64];
        let mut sp = 1usize;
        stack[0] = (0, box_d2(&self.nodes[0]));
        while sp > 0 {
            sp -= 1;
            let (ni, d2) = stack[sp];
            if d2 >= best.2 {
                continue;
            }
            let nd = &self.nodes[ni as usize];
            if nd.count > 0 {
                let start = nd.first as usize;
                for k in start..start + nd.count as usize {
                    let a = self.leaf_a[k];
                    let d = self.leaf_d[k];
                    let wx = px - a[0];
                    let wy = py - a[1];
                    let dd = d[0] * d[0] + d[1] * d[1];
                    let t = ((wx * d[0] + wy * d[1]) / dd).clamp(0.0, 1.0);
                    let ex = wx - t * d[0];
                    let ey = wy - t * d[1];
                    let e2 = ex * ex + ey * ey;
                    if e2 < best.2 {
                        best = (self.leaf_idx[k] as usize, t, e2);
                    }
                }
            } else {
                let l = nd.first;
                let dl = box_d2(&self.nodes[l as usize]);
                let dr = box_d2(&self.nodes[l as usize + 1]);
                // Push the farther child first so the nearer one is popped first.
                let (first, second) = if dl <= dr {
                    ((l + 1, dr), (l, dl))
                } else {
                    ((l, dl), (l + 1, dr))
                };
                if first.1 < best.2 && sp < 64 {
                    stack[sp] = first;
                    sp += 1;
                }
                if second.1 < best.2 && sp < 64 {
                    stack[sp] = second;
                    sp += 1;
                }
            }
        }
        best
    }

    /// Signed distance, negative inside.
    pub(crate) fn signed_distance(&self, p: Point2<f64>) -> f64 {
        let (i, t, d2) = self.nearest(p);
        self.sign(p, i, t) * d2.sqrt()
    }

    fn sign(&self, p: Point2<f64>, i: usize, t: f64) -> f64 {
        let n = self.pts.len();
        let side = if t <= 0.0 {
            (p - self.pts[i]).dot(&self.vert_pseudo[i])
        } else if t >= 1.0 {
            let j = (i + 1) % n;
            (p - self.pts[j]).dot(&self.vert_pseudo[j])
        } else {
            (p - self.pts[i]).dot(&self.seg_normal[i])
        };
        if side < 0.0 {
            -1.0
        } else {
            1.0
        }
    }

    /// The boundary point at parameter `t` of segment `i`.
    fn boundary_point(&self, i: usize, t: f64) -> BoundaryPoint {
        let n = self.pts.len();
        let j = (i + 1) % n;
        let (a, b) = self.seg(i);
        let point = a + (b - a) * t;
        let normal = if t <= 0.0 && !self.smooth[i] {
            self.vert_normal[i]
        } else if t >= 1.0 && !self.smooth[j] {
            self.vert_normal[j]
        } else {
            let n0 = if self.smooth[i] {
                self.vert_normal[i]
            } else {
                self.seg_normal[i]
            };
            let n1 = if self.smooth[j] {
                self.vert_normal[j]
            } else {
                self.seg_normal[i]
            };
            let m = n0 * (1.0 - t) + n1 * t;
            let len = m.norm();
            if len > 1e-12 {
                m / len
            } else {
                self.seg_normal[i]
            }
        };
        let per = self.perimeter();
        let mut s = self.cum[i] + t * (self.cum[i + 1] - self.cum[i]);
        if s >= per {
            s -= per;
        }
        BoundaryPoint {
            point,
            normal,
            tangent: Vector2::new(-normal.y, normal.x),
            s: s.max(0.0),
        }
    }

    pub(crate) fn closest(&self, p: Point2<f64>) -> BoundaryPoint {
        let (i, t, _) = self.nearest(p);
        self.boundary_point(i, t)
    }

    pub(crate) fn closest_with_distance(&self, p: Point2<f64>) -> (BoundaryPoint, f64) {
        let (i, t, d2) = self.nearest(p);
        (self.boundary_point(i, t), self.sign(p, i, t) * d2.sqrt())
    }

    pub(crate) fn point_at(&self, s: f64) -> BoundaryPoint {
        let per = self.perimeter();
        let s = if s.is_finite() {
            s.rem_euclid(per)
        } else {
            0.0
        };
        // Last i with cum[i] <= s.
        let i = match self.cum.binary_search_by(|c| c.total_cmp(&s)) {
            Ok(i) => i,
            Err(i) => i - 1,
        }
        .min(self.pts.len() - 1);
        let len = self.cum[i + 1] - self.cum[i];
        let t = ((s - self.cum[i]) / len).clamp(0.0, 1.0);
        self.boundary_point(i, t)
    }

    pub(crate) fn perimeter(&self) -> f64 {
        self.cum[self.pts.len()]
    }

    pub(crate) fn area(&self) -> f64 {
        self.area
    }

    pub(crate) fn bounding_box(&self) -> Aabb {
        self.bbox
    }

    pub(crate) fn vertices(&self) -> &[Point2<f64>] {
        &self.pts
    }

    /// Whether any two non-adjacent segments touch or cross: `Some((i, j))` for the first pair.
    pub(crate) fn find_self_intersection(&self) -> Option<(usize, usize)> {
        let n = self.pts.len();
        let mut stack = Vec::with_capacity(64);
        for i in 0..n {
            let (a, b) = self.seg(i);
            let mn = [a.x.min(b.x), a.y.min(b.y)];
            let mx = [a.x.max(b.x), a.y.max(b.y)];
            stack.clear();
            stack.push(0u32);
            while let Some(ni) = stack.pop() {
                let nd = &self.nodes[ni as usize];
                if nd.min[0] > mx[0] || nd.max[0] < mn[0] || nd.min[1] > mx[1] || nd.max[1] < mn[1]
                {
                    continue;
                }
                if nd.count == 0 {
                    stack.push(nd.first);
                    stack.push(nd.first + 1);
                    continue;
                }
                let start = nd.first as usize;
                for k in start..start + nd.count as usize {
                    let j = self.leaf_idx[k] as usize;
                    if j <= i || j == (i + 1) % n || i == (j + 1) % n {
                        continue;
                    }
                    let (c, d) = self.seg(j);
                    if segments_touch(a, b, c, d) {
                        return Some((i, j));
                    }
                }
            }
        }
        None
    }
}

fn orient(a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) -> f64 {
    (b - a).perp(&(c - a))
}

fn on_segment(a: Point2<f64>, b: Point2<f64>, p: Point2<f64>) -> bool {
    p.x >= a.x.min(b.x) && p.x <= a.x.max(b.x) && p.y >= a.y.min(b.y) && p.y <= a.y.max(b.y)
}

/// Whether closed segments ab and cd share a point.
fn segments_touch(a: Point2<f64>, b: Point2<f64>, c: Point2<f64>, d: Point2<f64>) -> bool {
    let d1 = orient(c, d, a);
    let d2 = orient(c, d, b);
    let d3 = orient(a, b, c);
    let d4 = orient(a, b, d);
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    (d1 == 0.0 && on_segment(c, d, a))
        || (d2 == 0.0 && on_segment(c, d, b))
        || (d3 == 0.0 && on_segment(a, b, c))
        || (d4 == 0.0 && on_segment(a, b, d))
}

/// `impl Contour` for a shape whose geometry is the `PolylineCore` in its `core` field:
/// every query goes to the core; only the name differs (`|s| expr` with `s: &Self`).
macro_rules! contour_via_core {
    ($ty:ty, |$s:ident| $name:expr) => {
        impl $crate::Contour for $ty {
            fn name(&self) -> &str {
                let $s = self;
                $name
            }
            fn signed_distance(&self, p: nalgebra::Point2<f64>) -> f64 {
                self.core.signed_distance(p)
            }
            fn closest(&self, p: nalgebra::Point2<f64>) -> $crate::BoundaryPoint {
                self.core.closest(p)
            }
            fn closest_with_distance(
                &self,
                p: nalgebra::Point2<f64>,
            ) -> ($crate::BoundaryPoint, f64) {
                self.core.closest_with_distance(p)
            }
            fn point_at(&self, s: f64) -> $crate::BoundaryPoint {
                self.core.point_at(s)
            }
            fn perimeter(&self) -> f64 {
                self.core.perimeter()
            }
            fn area(&self) -> f64 {
                self.core.area()
            }
            fn bounding_box(&self) -> $crate::Aabb {
                self.core.bounding_box()
            }
        }
    };
}
pub(crate) use contour_via_core;

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> PolylineCore {
        let pts = vec![
            Point2::new(0.0, 0.0),
            Point2::new(10.0, 0.0),
            Point2::new(10.0, 10.0),
            Point2::new(0.0, 10.0),
        ];
        PolylineCore::new(pts, VertexNormals::Auto).unwrap()
    }

    #[test]
    fn square_distances_and_normals() {
        let sq = square();
        assert!((sq.signed_distance(Point2::new(5.0, 5.0)) + 5.0).abs() < 1e-12);
        assert!((sq.signed_distance(Point2::new(5.0, -2.0)) - 2.0).abs() < 1e-12);
        // Outside a corner: distance to the vertex.
        let d = sq.signed_distance(Point2::new(13.0, 14.0));
        assert!((d - 5.0).abs() < 1e-12);
        // Just inside near a corner.
        assert!(sq.signed_distance(Point2::new(9.9, 9.8)) < 0.0);
        let b = sq.closest(Point2::new(5.0, -2.0));
        assert!((b.normal - Vector2::new(0.0, -1.0)).norm() < 1e-12);
        assert!((b.s - 5.0).abs() < 1e-12);
        // At the corner the normal is the bisector.
        let c = sq.closest(Point2::new(12.0, 12.0));
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((c.normal - Vector2::new(h, h)).norm() < 1e-12);
        assert!((sq.perimeter() - 40.0).abs() < 1e-12);
        assert!((sq.area() - 100.0).abs() < 1e-12);
    }

    #[test]
    fn bvh_agrees_with_brute_force() {
        // A wobbly 500-gon.
        let n = 500;
        let pts: Vec<_> = (0..n)
            .map(|k| {
                let th = std::f64::consts::TAU * k as f64 / n as f64;
                let r = 40.0 + 6.0 * (5.0 * th).cos();
                Point2::new(r * th.cos(), r * th.sin())
            })
            .collect();
        let core = PolylineCore::new(pts.clone(), VertexNormals::Auto).unwrap();
        for gx in -12..=12 {
            for gy in -12..=12 {
                let p = Point2::new(gx as f64 * 5.3, gy as f64 * 4.9);
                let brute = (0..n)
                    .map(|i| {
                        let a = pts[i];
                        let b = pts[(i + 1) % n];
                        let d = b - a;
                        let t = ((p - a).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
                        (p - (a + d * t)).norm()
                    })
                    .fold(f64::INFINITY, f64::min);
                let got = core.signed_distance(p).abs();
                assert!((got - brute).abs() < 1e-9, "{p:?}: {got} vs {brute}");
            }
        }
    }

    #[test]
    fn detects_a_bow_tie() {
        let pts = vec![
            Point2::new(0.0, 0.0),
            Point2::new(10.0, 0.0),
            Point2::new(0.0, 10.0),
            Point2::new(10.0, 10.0),
            Point2::new(5.0, 20.0),
        ];
        // Signed area may be positive or not; build with the positive orientation.
        let mut p = pts.clone();
        if signed_area(&p) < 0.0 {
            p.reverse();
        }
        let core = PolylineCore::new(p, VertexNormals::Auto).unwrap();
        assert!(core.find_self_intersection().is_some());
        assert!(square().find_self_intersection().is_none());
    }
}
