//! The built-in shapes match their documented definitions.

use shapes::{
    builtin, load_shape, Clover, Contour, Disk, Placed, Point2, ShapeError, Teardrop, Vector2,
};
use std::f64::consts::{PI, TAU};
use std::sync::Arc;

type R = Result<(), Box<dyn std::error::Error>>;

#[test]
fn clover_matches_its_polar_definition() -> R {
    let c = Clover::default();
    let b = c.bounding_box();
    assert!((b.max.x - 55.0).abs() < 1e-9 && (b.min.x + 55.0).abs() < 1e-9);
    assert!((b.max.y - 55.0).abs() < 1e-6 && (b.min.y + 55.0).abs() < 1e-6);
    // Points on the exact curve are within 1 µm of the polyline; inside/outside agree with
    // r < r(θ) away from the boundary.
    for k in 0..997 {
        let th = TAU * k as f64 / 997.0;
        let r = c.radius_at(th);
        let u = Vector2::new(th.cos(), th.sin());
        let on = Point2::origin() + u * r;
        assert!(c.signed_distance(on).abs() < 1e-3, "θ={th}");
        assert!(c.contains(Point2::origin() + u * (r - 0.5)));
        assert!(!c.contains(Point2::origin() + u * (r + 0.5)));
    }
    // The neck is concave: the midpoint of the chord between two points either side of the
    // neck at θ = 45° lies outside.
    let p = |th: f64| Point2::new(c.radius_at(th) * th.cos(), c.radius_at(th) * th.sin());
    let q = nalgebra::center(&p(40f64.to_radians()), &p(50f64.to_radians()));
    assert!(!c.contains(q));
    // Arc length starts at the +x lobe tip and runs counter-clockwise.
    let s0 = c.point_at(0.0);
    assert!((s0.point - Point2::new(55.0, 0.0)).norm() < 1e-9);
    assert!((s0.normal - Vector2::new(1.0, 0.0)).norm() < 1e-9);
    assert!(c.point_at(1.0).point.y > 0.0);
    Ok(())
}

#[test]
fn teardrop_matches_its_definition() -> R {
    let t = Teardrop::default();
    let b = t.bounding_box();
    assert!((b.max.x - 60.0).abs() < 1e-9 && (b.min.x + 60.0).abs() < 1e-6);
    assert!((b.max.y - 35.0).abs() < 1e-4);
    let (r, d) = (35.0f64, 85.0f64);
    let side = (d * d - r * r).sqrt();
    let phi = (r / d).acos();
    let exact_p = 2.0 * side + r * (TAU - 2.0 * phi);
    let exact_a = PI * r * r * (TAU - 2.0 * phi) / TAU + side * r;
    assert!((t.perimeter() - exact_p).abs() / exact_p < 1e-6);
    assert!((t.area() - exact_a).abs() / exact_a < 1e-6);
    // The corner starts arc length; its normal is the bisector (+x).
    let c = t.point_at(0.0);
    assert!((c.point - t.corner()).norm() < 1e-12);
    assert!((c.normal - Vector2::new(1.0, 0.0)).norm() < 1e-12);
    let beyond = t.closest(Point2::new(70.0, 0.5));
    assert!((beyond.point - t.corner()).norm() < 1e-12);
    assert!((beyond.normal - Vector2::new(1.0, 0.0)).norm() < 1e-12);
    // Mid-side: constant side normal, CCW tangent pointing from the corner to the arc.
    let mid = t.point_at(side / 2.0);
    let alpha = (r / d).asin();
    let n_side = Vector2::new(alpha.sin(), alpha.cos());
    assert!((mid.normal - n_side).norm() < 1e-9, "{:?}", mid.normal);
    assert!(mid.tangent.x < 0.0 && mid.tangent.y > 0.0);
    // The far end of the arc: the point (−60, 0) with normal −x.
    let far = t.closest(Point2::new(-80.0, 0.0));
    assert!((far.point - Point2::new(-60.0, 0.0)).norm() < 1e-9);
    assert!((far.normal - Vector2::new(-1.0, 0.0)).norm() < 1e-6);
    Ok(())
}

#[test]
fn builtins_and_load_shape() -> R {
    for name in shapes::BUILTIN_NAMES {
        let s = builtin(name).ok_or("missing builtin")?;
        assert_eq!(s.name(), name);
        assert!(s.contains(Point2::origin()));
    }
    assert!(builtin("square").is_none());
    assert!(matches!(
        load_shape("square"),
        Err(ShapeError::UnknownShape { .. })
    ));
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("tri.csv");
    std::fs::write(&path, "x_mm,y_mm\n0,0\n0,10\n10,0\n")?;
    let tri = load_shape(path.to_str().ok_or("path")?)?;
    assert_eq!(tri.name(), "tri");
    assert!((tri.area() - 50.0).abs() < 1e-12);
    std::fs::write(&path, "x_mm,y_mm\n0,0\n0,10\n")?;
    let e = load_shape(path.to_str().ok_or("path")?).unwrap_err();
    assert!(
        e.to_string().contains("tri.csv") && e.to_string().contains("at least 3"),
        "{e}"
    );
    std::fs::write(&path, "x_mm,y_mm\n0,0\n0,nan\n1,1\n")?;
    let e = load_shape(path.to_str().ok_or("path")?).unwrap_err();
    assert!(e.to_string().contains("line 3, column y_mm"), "{e}");
    let missing = dir.path().join("nope.csv");
    assert!(matches!(
        load_shape(missing.to_str().ok_or("path")?),
        Err(ShapeError::Io { .. })
    ));
    Ok(())
}

#[test]
fn placed_moves_everything_and_keeps_the_circle() -> R {
    let disk: Arc<dyn Contour> = Arc::new(Disk::default());
    let p = Placed::new(disk, Vector2::new(10.0, -5.0), 90.0);
    let (c, r) = p.circle().ok_or("no circle")?;
    assert!((c - Point2::new(10.0, -5.0)).norm() < 1e-12 && r == 50.0);
    // s = 0 was (50, 0); rotated by 90° it is (0, 50) + offset.
    let b = p.point_at(0.0);
    assert!((b.point - Point2::new(10.0, 45.0)).norm() < 1e-9);
    assert!((b.normal - Vector2::new(0.0, 1.0)).norm() < 1e-12);
    assert!((p.signed_distance(Point2::new(10.0, -5.0)) + 50.0).abs() < 1e-12);
    let bb = p.bounding_box();
    assert!((bb.min.x + 40.0).abs() < 1e-9 && (bb.max.y - 45.0).abs() < 1e-9);
    Ok(())
}
