//! Criterion benches of the kernels on their own (no candle): a product of the default
//! network's shape and one of the paper width's, and a training convolution's forward and
//! weight gradient. `cargo bench -p kernels --bench gemm`

use criterion::{criterion_group, criterion_main, Criterion};
use kernels::conv::{self, grad, Geometry};
use std::hint::black_box;

/// `n` deterministic values in about [−1, 1].
fn values(n: usize, salt: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i * 7919 + salt * 104_729) % 2001) as f32 / 1000.0 - 1.0)
        .collect()
}

fn bench(c: &mut Criterion) {
    for (m, k, n) in [(16, 144, 1024), (64, 576, 1024)] {
        let (a, b) = (values(m * k, 1), values(k * n, 2));
        let mut out = vec![0f32; m * n];
        c.bench_function(&format!("sgemm {m}×{k}×{n}"), |bch| {
            bch.iter(|| kernels::sgemm(black_box(&a), black_box(&b), &mut out, m, k, n))
        });
    }
    // A 3×3 "same" layer of 16 channels on 32 × 32 maps, batch 8, channels first.
    let g = Geometry {
        b: 8,
        c: 16,
        h: 32,
        w: 32,
        k: 3,
        stride: 1,
        pad: 1,
        channels_first: true,
    };
    let co = 16;
    let x = values(g.b * g.c * g.h * g.w, 3);
    let w = values(co * g.rows(), 4);
    let dy = values(co * g.cols(), 5);
    c.bench_function("conv forward 16→16, 3×3, 32×32, batch 8", |bch| {
        bch.iter(|| conv::forward(black_box(&g), black_box(&x), black_box(&w), co))
    });
    c.bench_function(
        "conv weight gradient 16→16, 3×3, 32×32, batch 8",
        |bch| bch.iter(|| grad::weight_gradient(black_box(&g), black_box(&x), black_box(&dy), co)),
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
