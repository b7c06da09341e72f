//! Time `signed_distance` and `closest` on the built-in shapes over points near the boundary
//! (within ±20 mm, like the simulator's pins). `cargo run --release -p shapes --example query_speed`.

use shapes::{builtin, Point2, BUILTIN_NAMES};
use std::time::Instant;

fn main() {
    let n = 200_000;
    for name in BUILTIN_NAMES {
        let shape = builtin(name).expect("builtin");
        // Points at fixed offsets along the normal at evenly spaced arc lengths.
        let per = shape.perimeter();
        let pts: Vec<Point2<f64>> = (0..n)
            .map(|i| {
                let b = shape.point_at(per * (i as f64 * 0.618_034).fract());
                let off = -20.0 + 40.0 * ((i * 7919) % 1000) as f64 / 1000.0;
                b.point + b.normal * off
            })
            .collect();
        let t0 = Instant::now();
        let mut acc = 0.0;
        for p in &pts {
            acc += shape.signed_distance(*p);
        }
        let sd = t0.elapsed().as_secs_f64() / n as f64 * 1e6;
        let t0 = Instant::now();
        for p in &pts {
            acc += shape.closest(*p).s;
        }
        let cl = t0.elapsed().as_secs_f64() / n as f64 * 1e6;
        println!("{name:9} signed_distance {sd:.3} µs  closest {cl:.3} µs  (checksum {acc:.1})");
    }
}
