//! Helpers of the unit tests: seeded random data, every instruction set this CPU has.

use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

pub(crate) type R = std::result::Result<(), Box<dyn std::error::Error>>;

pub(crate) fn randn(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let z: f64 = StandardNormal.sample(rng);
            (scale * z) as f32
        })
        .collect()
}

/// Every instruction set this CPU has, scalar first.
pub(crate) fn instruction_sets() -> Vec<pulp::Arch> {
    let mut arches = vec![pulp::Arch::Scalar];
    #[cfg(target_arch = "x86_64")]
    {
        if let Some(s) = pulp::x86::V3::try_new() {
            arches.push(pulp::Arch::V3(s));
        }
        if let Some(s) = pulp::x86::V4::try_new() {
            arches.push(pulp::Arch::V4(s));
        }
    }
    arches
}

/// `f` on a rayon pool of `threads` threads.
pub(crate) fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool")
        .install(f)
}
