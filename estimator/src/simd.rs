//! The instruction set the kernels run on ([`kernels::simd`]): the best one the CPU has, or
//! the one `TACTILE_BENCH_SIMD` names (`auto`, `avx512`, `avx2`, `scalar`). The instruction
//! set changes the speed, not the bits (`tests/simd_independence.rs`).

pub use kernels::simd::{active, Simd, ENV};

/// The instruction set `TACTILE_BENCH_SIMD` asks for (unset: [`Simd::Auto`]), checked
/// against the CPU: the binary calls this first, so a bad value is an error with its name
/// before any work starts.
pub fn from_env() -> crate::Result<Simd> {
    Ok(kernels::simd::from_env()?)
}
