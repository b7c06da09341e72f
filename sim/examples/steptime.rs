//! Time one physics step (forces + rapier integration) with everything pressed:
//! `cargo run --release -p sim --example steptime`.
use shapes::{Contour, Disk, EdgePose, Pose2};
use sim::{SensorConfig, SimWorld};
use std::sync::Arc;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let disk: Arc<dyn Contour> = Arc::new(Disk::default());
    let pose = Pose2::from_edge(&disk.point_at(0.0), EdgePose::new(-1.0, 0.0));
    let mut w = SimWorld::new(SensorConfig::default(), disk, pose);
    w.depth_mm = 3.0;
    sim::contact::update_contact(&mut w);
    let n = 20_000;
    let t0 = Instant::now();
    for _ in 0..n {
        sim::step(&mut w)?;
    }
    println!(
        "{:.2} µs per step",
        t0.elapsed().as_secs_f64() * 1e6 / n as f64
    );
    Ok(())
}
