//! Helpers of the unit tests: seeded random data, every instruction set this CPU has.

use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

pub(crate) type R = std::result::Result<(), Box<dyn std::error::Error>>;

/// `n` draws of `scale`·N(0, 1), in the order the stream gives them.
pub(crate) fn randn(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> Vec<f32> {
    let z = StandardNormal.sample_iter(rng).take(n);
    z.map(|z: f64| (scale * z) as f32).collect()
}

pub(crate) use crate::simd::available as instruction_sets;

/// `f` on a rayon pool of `threads` threads.
pub(crate) fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool")
        .install(f)
}
