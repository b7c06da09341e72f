//! Batch-1 latency loop for profiling: `latency det|head|every [iters]` on an untrained
//! default network (`perf record ./target/release/examples/latency head 500`).

use estimator::{AdfConfig, DropoutPlacement, McConfig, Model, NetConfig};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mode = std::env::args().nth(1).unwrap_or_else(|| "det".into());
    let iters: usize = std::env::args()
        .nth(2)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(200);
    let model = Model::untrained(&NetConfig::default(), AdfConfig::default(), 1)?;
    let img = image::GrayImage::from_fn(128, 128, |c, r| {
        image::Luma([if (c * 7 + r * 3) % 5 == 0 { 255 } else { 0 }])
    });
    let placement = if mode == "every" {
        DropoutPlacement::EveryBlock
    } else {
        DropoutPlacement::HeadOnly
    };
    let mut unc = model.uncertain(McConfig::new(13, 0.11, placement)?, 0);
    let t0 = Instant::now();
    for _ in 0..iters {
        if mode == "det" {
            model.predict(std::slice::from_ref(&img))?;
        } else {
            unc.predict(&img)?;
        }
    }
    println!(
        "{mode}: {:.3} ms/image",
        t0.elapsed().as_secs_f64() * 1e3 / iters as f64
    );
    Ok(())
}
