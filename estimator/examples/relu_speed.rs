//! Micro-benchmark of the ADF ReLU: `relu_speed [n] [saturated fraction] [threads]`.
use candle_core::{Device, Tensor};
use estimator::adf::{relu, Gaussian};
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let arg = |i: usize, d: f64| {
        std::env::args()
            .nth(i)
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let n = arg(1, 8192.0) as usize;
    let sat = arg(2, 0.6);
    let threads = arg(3, 1.0) as usize;
    // Means spread over ±3; variances small (saturated, |μ| > 9σ) or large, in the given mix.
    let m: Vec<f32> = (0..n)
        .map(|i| ((i * 7919) % 1000) as f32 / 166.0 - 3.0)
        .collect();
    let v: Vec<f32> = (0..n)
        .map(|i| {
            if ((i * 104729) % 1000) as f64 / 1000.0 < sat {
                1e-6
            } else {
                0.05
            }
        })
        .collect();
    let g = Gaussian {
        mean: Tensor::from_vec(m, n, &Device::Cpu)?,
        var: Tensor::from_vec(v, n, &Device::Cpu)?,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let iters = 20_000_000 / n;
    let ns = pool.install(|| -> estimator::Result<f64> {
        let t = std::time::Instant::now();
        for _ in 0..iters {
            relu(&g, 1e-6)?;
        }
        Ok(t.elapsed().as_secs_f64() * 1e9 / (iters * n) as f64)
    })?;
    println!("n {n}, saturated ~{sat}, {threads} thread(s): {ns:.2} ns/element");
    Ok(())
}
