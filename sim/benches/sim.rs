//! Criterion benches of the two hot paths: one dataset sample's physics (place, press,
//! slide in contact, settle) and the render + PNG encode of one image.
//! `cargo bench -p sim --bench sim`

use criterion::{criterion_group, criterion_main, Criterion};
use shapes::{Contour, Disk, EdgePose, Pose2};
use sim::{encode_png, SensorConfig, TactileSensor};
use std::hint::black_box;
use std::sync::Arc;

fn bench(c: &mut Criterion) {
    let disk: Arc<dyn Contour> = Arc::new(Disk::default());
    let mut s = TactileSensor::new(&SensorConfig::default(), disk.clone()).expect("default config");
    let target = Pose2::from_edge(&disk.point_at(0.0), EdgePose::new(-1.0, 20.0));
    let start = target.compose(&Pose2::new(3.0, -3.5, 4.0));
    c.bench_function(
        "press + slide 4.6 mm + settle (one sample's physics)",
        |b| {
            b.iter(|| {
                s.place(black_box(start));
                s.press().expect("press");
                s.slide_to(black_box(target)).expect("slide")
            })
        },
    );
    s.place(start);
    s.press().expect("press");
    s.slide_to(target).expect("slide");
    c.bench_function("press only (2 increments, settled)", |b| {
        b.iter(|| {
            s.place(black_box(target));
            s.press().expect("press")
        })
    });
    let mut seed = 0u64;
    c.bench_function("render with noise", |b| {
        b.iter(|| {
            seed += 1;
            s.render(Some(black_box(seed)))
        })
    });
    let img = s.render(Some(1));
    c.bench_function("PNG encode", |b| {
        b.iter(|| encode_png(black_box(&img)).expect("png"))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
