//! Training throughput (images/s) for a few widths and stems, to choose the default network
//! for the 2-core time budget. `cargo run --release -p estimator --example arch_timing -- [W:S:POOL ...]`
//! (e.g. `16:2:1` = width 16, stem stride 2 with 2×2 pool).

use estimator::{train::training_throughput, NetConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let specs = if args.is_empty() {
        vec![
            "8:4:0".to_string(),
            "16:4:0".into(),
            "8:2:1".into(),
            "16:2:1".into(),
        ]
    } else {
        args
    };
    println!("width stem_stride pool  train_img/s  s/epoch@8k");
    for s in specs {
        let f: Vec<usize> = s.split(':').map(|v| v.parse()).collect::<Result<_, _>>()?;
        let c = NetConfig {
            width: f[0],
            stem_stride: f[1],
            stem_pool: f.get(2).copied().unwrap_or(0) == 1,
            ..Default::default()
        };
        let steps = if c.width >= 32 { 3 } else { 10 };
        let ips = training_throughput(&c, 32, steps)?;
        println!(
            "{:5} {:11} {:4}  {:11.1}  {:10.1}",
            c.width,
            c.stem_stride,
            c.stem_pool,
            ips,
            8000.0 / ips
        );
    }
    Ok(())
}
