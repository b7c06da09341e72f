//! The candle custom operations: thin adapters that check their arguments' shapes and hand
//! the slices to the `kernels` crate (or, for the few element-wise ones still here, to the
//! kernel beside them).

pub(crate) mod conv;

use candle_core::{CpuStorage, Layout, Result};

/// The f32 values of a custom op's contiguous argument; `what` names it in the error
/// ("im2col: input").
pub(crate) fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("{what} must be contiguous"),
    }
}
