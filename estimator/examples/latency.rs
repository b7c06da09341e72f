//! Batch-1 latency loop for profiling: `latency det|head|every [iters] [MODEL_DIR IMAGE.png]`,
//! by default on an untrained default network and a synthetic pattern
//! (`perf record ./target/release/examples/latency head 500`).

use estimator::{AdfConfig, DropoutPlacement, McConfig, Model, NetConfig};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mode = std::env::args().nth(1).unwrap_or_else(|| "det".into());
    let iters: usize = std::env::args()
        .nth(2)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(200);
    let (model, img) = match (std::env::args().nth(3), std::env::args().nth(4)) {
        (Some(dir), Some(png)) => (
            Model::load(std::path::Path::new(&dir))?,
            image::open(png)?.to_luma8(),
        ),
        _ => (
            Model::untrained(&NetConfig::default(), AdfConfig::default(), 1)?,
            image::GrayImage::from_fn(128, 128, |c, r| {
                image::Luma([if (c * 7 + r * 3) % 5 == 0 { 255 } else { 0 }])
            }),
        ),
    };
    let placement = if mode == "every" {
        DropoutPlacement::EveryBlock
    } else {
        DropoutPlacement::HeadOnly
    };
    let mut unc = model.uncertain(McConfig::new(13, 0.11, placement)?, 0);
    // From the main thread (the predictors move their work onto the global pool), or with
    // `LATENCY_IN_POOL=1` from a thread of a pool, as `bench estimator` does.
    let pool = rayon::ThreadPoolBuilder::new().build()?;
    let in_pool = std::env::var("LATENCY_IN_POOL").is_ok();
    let t0 = Instant::now();
    let mut run = || -> estimator::Result<()> {
        for _ in 0..iters {
            if mode == "det" {
                model.predict(std::slice::from_ref(&img))?;
            } else {
                unc.predict(&img)?;
            }
        }
        Ok(())
    };
    if in_pool {
        pool.install(run)?;
    } else {
        run()?;
    }
    println!(
        "{mode}: {:.3} ms/image",
        t0.elapsed().as_secs_f64() * 1e3 / iters as f64
    );
    Ok(())
}
