//! Property tests of the contours and metrics (issue 2). Case counts are kept modest so the
//! whole file runs in a few seconds.

use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use shapes::metrics::{
    closed_polygon_area, closed_polygon_perimeter, contour_distances, radial_errors, s100_percent,
};
use shapes::{
    builtin, Clover, Contour, Disk, Placed, Point2, Polygon, Teardrop, Vector2,
    DEFAULT_POLYLINE_POINTS,
};
use std::f64::consts::{PI, TAU};
use std::sync::Arc;

/// `cases` per property, unless `PROPTEST_CASES` asks for more (for a stress run).
fn config(cases: u32) -> ProptestConfig {
    let env = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok());
    ProptestConfig {
        cases: env.unwrap_or(cases),
        ..ProptestConfig::default()
    }
}

fn shape(i: usize) -> Arc<dyn Contour> {
    builtin(shapes::BUILTIN_NAMES[i % 3]).expect("builtin")
}

/// A star-shaped polygon with the given radii at equal angles, centred at the origin.
fn star(radii: &[f64]) -> Vec<Point2<f64>> {
    let n = radii.len();
    radii
        .iter()
        .enumerate()
        .map(|(k, r)| {
            let th = TAU * k as f64 / n as f64;
            Point2::new(r * th.cos(), r * th.sin())
        })
        .collect()
}

/// A noisy trace around `c`: `n` points at equal arc length, each pushed along the normal by
/// Gaussian noise of std `sigma` mm from `seed`.
fn noisy_trace(c: &dyn Contour, n: usize, sigma: f64, seed: u64) -> Vec<Point2<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let per = c.perimeter();
    (0..n)
        .map(|i| {
            let b = c.point_at(per * i as f64 / n as f64);
            let z: f64 = StandardNormal.sample(&mut rng);
            b.point + b.normal * (sigma * z)
        })
        .collect()
}

/// Independent inside tests: the exact definitions, and crossing number for polygons.
fn inside_by_definition(i: usize, p: Point2<f64>) -> bool {
    match i % 3 {
        0 => p.coords.norm() < Disk::DEFAULT_RADIUS_MM,
        1 => {
            let c = Clover::default();
            p.coords.norm() < c.radius_at(p.y.atan2(p.x))
        }
        _ => {
            let t = Teardrop::default();
            let (r, cc, apex) = (t.radius(), t.circle_centre(), t.corner());
            if (p - cc).norm() < r {
                return true;
            }
            let phi = (r / (apex - cc).norm()).acos();
            let up = cc + Vector2::new(phi.cos(), phi.sin()) * r;
            let lo = cc + Vector2::new(phi.cos(), -phi.sin()) * r;
            crossing_inside(&[apex, up, lo], p)
        }
    }
}

fn crossing_inside(poly: &[Point2<f64>], p: Point2<f64>) -> bool {
    let n = poly.len();
    let mut inside = false;
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        if (a.y > p.y) != (b.y > p.y) {
            let x = a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x);
            if x > p.x {
                inside = !inside;
            }
        }
    }
    inside
}

#[test]
fn own_dense_polyline_scores_s100_of_100() -> Result<(), shapes::ShapeError> {
    for name in shapes::BUILTIN_NAMES {
        let c = builtin(name).expect("builtin");
        for n in [4096, 6000] {
            let s = s100_percent(c.as_ref(), &c.polyline(n))?;
            assert!((s - 100.0).abs() < 1e-3, "{name} n={n}: S100 = {s}");
        }
    }
    // A coarse polygon's own polyline is its vertex list (equal-arc-length samples would
    // cut its sharp corners).
    let poly = Polygon::new(star(&[30.0, 12.0, 25.0, 40.0, 18.0, 33.0, 21.0]))?;
    let s = s100_percent(&poly, poly.vertices())?;
    assert!((s - 100.0).abs() < 1e-9, "polygon: S100 = {s}");
    // A smooth polygon (a dense wavy outline) also scores 100 on its resampled polyline.
    let wavy: Vec<f64> = (0..3000)
        .map(|k| 40.0 + 5.0 * (TAU * 3.0 * k as f64 / 3000.0).sin())
        .collect();
    let poly = Polygon::new(star(&wavy))?;
    let s = s100_percent(&poly, &poly.polyline(5000))?;
    assert!((s - 100.0).abs() < 1e-3, "wavy polygon: S100 = {s}");
    Ok(())
}

#[test]
fn s100_falls_as_radial_noise_grows() -> Result<(), shapes::ShapeError> {
    let disk = Disk::default();
    for seed in 0..5u64 {
        let mut last = f64::INFINITY;
        for sigma in [0.0, 0.05, 0.2, 0.5, 1.0, 2.0] {
            let s = s100_percent(&disk, &noisy_trace(&disk, 2000, sigma, seed))?;
            assert!(s < last, "seed {seed}: σ={sigma} gave {s} ≥ {last}");
            last = s;
        }
        assert!(last < 90.0, "2 mm noise should cost > 10 %: {last}");
    }
    Ok(())
}

proptest! {
    #![proptest_config(config(48))]

    #[test]
    fn s100_and_distances_invariant_under_rigid_motion(
        which in 0usize..3, dx in -200.0f64..200.0, dy in -200.0f64..200.0,
        rot in -360.0f64..360.0, sigma in 0.0f64..2.0, seed in 0u64..1000,
    ) {
        let c = shape(which);
        let trace = noisy_trace(c.as_ref(), 400, sigma, seed);
        let placed = Placed::new(Arc::clone(&c), Vector2::new(dx, dy), rot);
        let iso = nalgebra::Isometry2::new(Vector2::new(dx, dy), rot.to_radians());
        let moved: Vec<_> = trace.iter().map(|p| iso.transform_point(p)).collect();
        let s0 = s100_percent(c.as_ref(), &trace).unwrap();
        let s1 = s100_percent(&placed, &moved).unwrap();
        prop_assert!((s0 - s1).abs() < 1e-8 * s0, "{} vs {}", s0, s1);
        let (m0, x0) = contour_distances(c.as_ref(), &trace).unwrap();
        let (m1, x1) = contour_distances(&placed, &moved).unwrap();
        prop_assert!((m0 - m1).abs() < 1e-8 && (x0 - x1).abs() < 1e-8);
    }

    #[test]
    fn s100_invariant_under_uniform_scaling(
        which in 0usize..4, k in 0.05f64..20.0, sigma in 0.0f64..2.0, seed in 0u64..1000,
    ) {
        let (c, scaled): (Arc<dyn Contour>, Arc<dyn Contour>) = match which {
            0 => (Arc::new(Disk::default()), Arc::new(Disk::new(Point2::origin(), 50.0 * k).unwrap())),
            1 => (Arc::new(Clover::default()), Arc::new(Clover::new(46.5 * k, 8.5 * k).unwrap())),
            2 => (Arc::new(Teardrop::default()), Arc::new(Teardrop::new(35.0 * k, 120.0 * k).unwrap())),
            _ => {
                let pts = star(&[30.0, 12.0, 25.0, 40.0, 18.0]);
                let big: Vec<_> = pts.iter().map(|p| Point2::from(p.coords * k)).collect();
                (Arc::new(Polygon::new(pts).unwrap()), Arc::new(Polygon::new(big).unwrap()))
            }
        };
        let trace = noisy_trace(c.as_ref(), 300, sigma, seed);
        let big: Vec<_> = trace.iter().map(|p| Point2::from(p.coords * k)).collect();
        let s0 = s100_percent(c.as_ref(), &trace).unwrap();
        let s1 = s100_percent(scaled.as_ref(), &big).unwrap();
        prop_assert!((s0 - s1).abs() < 1e-7 * s0, "{} vs {}", s0, s1);
    }

    #[test]
    fn radial_errors_on_and_off_a_circle(
        a in -100.0f64..100.0, b in -100.0f64..100.0, r in 1.0f64..200.0,
        delta in -0.9f64..5.0, n in 3usize..500, phase in 0.0f64..TAU,
    ) {
        let pts = |radius: f64| -> Vec<Point2<f64>> {
            (0..n).map(|i| {
                let th = phase + TAU * i as f64 / n as f64;
                Point2::new(a + radius * th.cos(), b + radius * th.sin())
            }).collect()
        };
        let centre = Point2::new(a, b);
        let (mae, mse) = radial_errors(&pts(r), centre, r).unwrap();
        prop_assert!(mae < 1e-9 && mse < 1e-18);
        let (mae, mse) = radial_errors(&pts(r + delta), centre, r).unwrap();
        prop_assert!((mae - delta.abs()).abs() < 1e-9, "{} vs {}", mae, delta);
        prop_assert!((mse - delta * delta).abs() < 1e-7);
    }

    #[test]
    fn signed_distance_agrees_with_contains_and_the_definition(
        which in 0usize..3, x in -80.0f64..80.0, y in -80.0f64..80.0,
    ) {
        let c = shape(which);
        let p = Point2::new(x, y);
        let d = c.signed_distance(p);
        prop_assert_eq!(c.contains(p), d < 0.0);
        if d.abs() > 1e-5 {
            prop_assert_eq!(d < 0.0, inside_by_definition(which, p), "d = {}", d);
        }
    }

    #[test]
    fn polygon_signed_distance_agrees_with_crossing_number(
        radii in proptest::collection::vec(5.0f64..50.0, 3..40),
        x in -60.0f64..60.0, y in -60.0f64..60.0, cw in any::<bool>(),
    ) {
        let mut pts = star(&radii);
        if cw { pts.reverse(); }
        let poly = Polygon::new(pts.clone()).unwrap();
        let p = Point2::new(x, y);
        let d = poly.signed_distance(p);
        prop_assert_eq!(poly.contains(p), d < 0.0);
        if d.abs() > 1e-9 {
            prop_assert_eq!(d < 0.0, crossing_inside(&pts, p));
        }
        // Unsigned distance equals brute force over the segments.
        let n = pts.len();
        let brute = (0..n).map(|i| {
            let (a, b) = (pts[i], pts[(i + 1) % n]);
            let e = b - a;
            let t = ((p - a).dot(&e) / e.norm_squared()).clamp(0.0, 1.0);
            (p - (a + e * t)).norm()
        }).fold(f64::INFINITY, f64::min);
        prop_assert!((d.abs() - brute).abs() < 1e-9);
    }

    #[test]
    fn closest_point_projection_is_idempotent(
        which in 0usize..4, x in -90.0f64..90.0, y in -90.0f64..90.0,
    ) {
        let c: Arc<dyn Contour> = if which < 3 {
            shape(which)
        } else {
            Arc::new(Polygon::new(star(&[30.0, 12.0, 25.0, 40.0, 18.0, 33.0])).unwrap())
        };
        let b = c.closest(Point2::new(x, y));
        let again = c.closest(b.point);
        prop_assert!((again.point - b.point).norm() < 1e-9);
        prop_assert!(c.signed_distance(b.point).abs() < 1e-9);
        // Arc length is consistent both ways.
        let at = c.point_at(b.s);
        prop_assert!((at.point - b.point).norm() < 1e-6);
        prop_assert!(b.s >= 0.0 && b.s < c.perimeter());
        prop_assert!((b.normal.norm() - 1.0).abs() < 1e-12);
        prop_assert!((b.tangent - Vector2::new(-b.normal.y, b.normal.x)).norm() < 1e-12);
        // The combined query answers exactly what the two separate ones do.
        let (b2, d2) = c.closest_with_distance(Point2::new(x, y));
        prop_assert_eq!(b2, b);
        prop_assert_eq!(d2, c.signed_distance(Point2::new(x, y)));
    }

    #[test]
    fn disk_perimeter_and_area_at_default_resolution(
        r in 1.0f64..500.0, cx in -100.0f64..100.0, cy in -100.0f64..100.0,
    ) {
        let d = Disk::new(Point2::new(cx, cy), r).unwrap();
        prop_assert!((d.perimeter() - TAU * r).abs() / (TAU * r) < 1e-12);
        prop_assert!((d.area() - PI * r * r).abs() / (PI * r * r) < 1e-12);
        let poly = d.polyline(DEFAULT_POLYLINE_POINTS);
        let p = closed_polygon_perimeter(&poly);
        let a = closed_polygon_area(&poly);
        prop_assert!((p - TAU * r).abs() / (TAU * r) < 1e-4, "perimeter {} vs {}", p, TAU * r);
        prop_assert!((a - PI * r * r).abs() / (PI * r * r) < 1e-4, "area {} vs {}", a, PI * r * r);
    }
}
