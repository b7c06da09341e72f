//! The fraction of pressed pins against the labelled edge distance x over a small dataset
//! drawn exactly as `generate` draws it (default ranges, disk, master seed 1):
//! `cargo run --release -p sim --example pressed_fraction [-- N]`.
use sim::dataset::{plan_sample, simulate_sample};
use sim::{SimConfig, TactileSensor};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(1000);
    let cfg = SimConfig::default();
    let shape = shapes::builtin("disk").ok_or("no disk")?;
    let mut sensor = TactileSensor::new(&cfg.sensor, shape.clone())?;
    let pins = cfg.sensor.pin_count() as f64;
    let edges: Vec<f64> = (0..=10).map(|k| -5.0 + k as f64).collect();
    let mut sum = [0.0; 10];
    let mut sq = [0.0; 10];
    let mut count = [0usize; 10];
    let mut cap_hits = 0;
    for i in 0..n {
        let plan = plan_sample(shape.as_ref(), &cfg.dataset, 1, i);
        let (_, report) = simulate_sample(&mut sensor, &plan, true)?;
        cap_hits += report.hit_cap as usize;
        let f = sensor.pressed_pin_count() as f64 / pins;
        let b = (((plan.label.x_mm + 5.0).floor()) as usize).min(9);
        sum[b] += f;
        sq[b] += f * f;
        count[b] += 1;
    }
    println!("{n} samples (disk, seed 1), {cap_hits} hit the settle cap");
    println!(
        "{:>14} | {:>7} | {:>22} | {:>6}",
        "x bin, mm", "samples", "pressed fraction mean", "sd"
    );
    for b in 0..10 {
        let m = sum[b] / count[b].max(1) as f64;
        let sd = (sq[b] / count[b].max(1) as f64 - m * m).max(0.0).sqrt();
        println!(
            "{:>14} | {:>7} | {:>22.3} | {:>6.3}",
            format!("[{:+.0}, {:+.0})", edges[b], edges[b + 1]),
            count[b],
            m,
            sd
        );
    }
    Ok(())
}
