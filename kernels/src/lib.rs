//! The CPU kernels under the estimator's network, on plain `f32` slices (`&[f32]` in,
//! `&mut [f32]` out; no tensor library): the matrix product ([`gemm`]), convolutions as
//! gemms and their gradients ([`conv`]), and the layout helpers and scratch buffers they
//! share. The instruction set (AVX-512, AVX2 + FMA, or scalar) is chosen once at run time
//! ([`simd`]); every output element is one fused multiply-add chain in a fixed order, so
//! the instruction set, the blocking and the thread count change the speed, never the bits
//! (the tests check this bit for bit).
//!
//! The estimator's candle operations (`estimator/src/ops/`) are thin adapters over these.

pub mod adf_linear;
pub mod conv;
pub mod gemm;
pub mod layout;
pub mod masked;
mod scratch;
pub mod simd;

#[cfg(test)]
mod test_util;
#[cfg(test)]
mod tests;

pub use conv::{Geometry, InferConv};
pub use gemm::{first_half_rows, sgemm, PackedRows};
pub use simd::{Simd, SimdError};
