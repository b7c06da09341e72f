//! Criterion bench of the ADF ReLU (moment matching of a Gaussian through max(0, x)), the
//! hot element-wise step of every probabilistic prediction: 8192 elements (the head's hidden
//! layer), 60 % of them saturated (|μ| > 9σ, the fast path). `cargo bench -p estimator --bench adf`

use candle_core::{Device, Tensor};
use criterion::{criterion_group, criterion_main, Criterion};
use estimator::adf::{relu, Gaussian};
use std::hint::black_box;

fn gaussian(n: usize, saturated: f64) -> Gaussian {
    // Means spread over ±3; variances small (saturated) or large, in the given mix.
    let m: Vec<f32> = (0..n)
        .map(|i| ((i * 7919) % 1000) as f32 / 166.0 - 3.0)
        .collect();
    let v: Vec<f32> = (0..n)
        .map(|i| {
            if ((i * 104729) % 1000) as f64 / 1000.0 < saturated {
                1e-6
            } else {
                0.05
            }
        })
        .collect();
    Gaussian {
        mean: Tensor::from_vec(m, n, &Device::Cpu).expect("mean tensor"),
        var: Tensor::from_vec(v, n, &Device::Cpu).expect("var tensor"),
    }
}

fn bench(c: &mut Criterion) {
    let g = gaussian(8192, 0.6);
    c.bench_function("adf relu, 8192 elements, 60 % saturated", |b| {
        b.iter(|| relu(black_box(&g), 1e-6).expect("relu"))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
