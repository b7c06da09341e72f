//! Criterion benches of the two queries the simulator makes per pin and step:
//! `signed_distance` and `closest`, on each built-in shape, over points within ±20 mm of the
//! boundary (like the simulator's pins). `cargo bench -p shapes --bench queries`

use criterion::{criterion_group, criterion_main, Criterion};
use shapes::{builtin, Point2, BUILTIN_NAMES};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let n = 1000;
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
        c.bench_function(&format!("{name}: signed_distance × {n}"), |b| {
            b.iter(|| {
                pts.iter()
                    .map(|p| shape.signed_distance(black_box(*p)))
                    .sum::<f64>()
            })
        });
        c.bench_function(&format!("{name}: closest × {n}"), |b| {
            b.iter(|| {
                pts.iter()
                    .map(|p| shape.closest(black_box(*p)).s)
                    .sum::<f64>()
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
