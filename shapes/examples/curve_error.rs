//! How far the polyline cores lie from the exact curves they sample (mm).
//! `cargo run -p shapes --example curve_error`.

use shapes::{Clover, Contour, Point2, Teardrop};
use std::f64::consts::TAU;

fn main() {
    let c = Clover::default();
    let n = 200_000;
    let worst = (0..n)
        .map(|k| {
            let th = TAU * (k as f64 + 0.5) / n as f64;
            let r = c.radius_at(th);
            c.signed_distance(Point2::new(r * th.cos(), r * th.sin()))
                .abs()
        })
        .fold(0.0, f64::max);
    println!("clover: max |distance| of exact-curve points to the polyline = {worst:.3e} mm");
    let t = Teardrop::default();
    let cc = t.circle_centre();
    let worst = (0..n)
        .map(|k| {
            let a = TAU * (k as f64 + 0.5) / n as f64;
            let p = cc + shapes::Vector2::new(a.cos(), a.sin()) * t.radius();
            // Only arc points that are on the boundary (outside the corner's wedge).
            let phi = (t.radius() / (t.corner() - cc).norm()).acos();
            if a.abs() < phi || (TAU - a) < phi {
                0.0
            } else {
                t.signed_distance(p).abs()
            }
        })
        .fold(0.0, f64::max);
    println!("teardrop arc: max |distance| = {worst:.3e} mm");
    println!(
        "perimeters: clover {:.6} mm, teardrop {:.6} mm",
        c.perimeter(),
        t.perimeter()
    );
}
