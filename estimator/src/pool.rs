//! 2×2 max-pooling with stride 2 over the last two dimensions of a 4-D tensor (odd trailing
//! rows and columns dropped, as candle's `max_pool2d(2)`), forward and backward in one pass
//! each.
//!
//! The gradient goes to the first maximum of each window, in the order (0, 0), (0, 1),
//! (1, 0), (1, 1), as PyTorch's `max_pool2d` routes it. candle's own backward instead scales
//! the window's gradient by (number of maxima) / 4 and gives it to every maximum: a unique
//! maximum gets a quarter of its gradient, a window of four equal values (zeros after a
//! ReLU) four times it.

use crate::error::Result;
use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};
use rayon::prelude::*;

/// Index (0..4, in the order above) and value of the first maximum of the window whose top
/// row starts at `r0[x]` and bottom row at `r1[x]`: the comparisons candle's forward makes.
#[inline(always)]
fn window_max(r0: &[f32], r1: &[f32], x: usize) -> (usize, f32) {
    let mut best = (0, r0[x]);
    for (i, v) in [(1, r0[x + 1]), (2, r1[x]), (3, r1[x + 1])] {
        if best.1 < v {
            best = (i, v);
        }
    }
    best
}

/// The pooled `[ho, wo]` plane of one `[h, w]` input plane.
fn pool_plane(plane: &[f32], w: usize, out: &mut [f32], wo: usize) {
    for (oy, row) in out.chunks_exact_mut(wo).enumerate() {
        let (r0, r1) = (&plane[2 * oy * w..], &plane[(2 * oy + 1) * w..]);
        for (ox, o) in row.iter_mut().enumerate() {
            *o = window_max(r0, r1, 2 * ox).1;
        }
    }
}

/// One input plane's gradient `dx [h, w]` (zeroed) from the pooled plane's `dy [ho, wo]`.
fn unpool_plane(plane: &[f32], w: usize, dy: &[f32], wo: usize, dx: &mut [f32]) {
    for (oy, g) in dy.chunks_exact(wo).enumerate() {
        let (r0, r1) = (&plane[2 * oy * w..], &plane[(2 * oy + 1) * w..]);
        for (ox, &g) in g.iter().enumerate() {
            let (i, _) = window_max(r0, r1, 2 * ox);
            dx[(2 * oy + i / 2) * w + 2 * ox + i % 2] = g;
        }
    }
}

/// The 2×2, stride-2 max-pool of `x` (4-D, f32), read in place, with a gradient where `x`
/// has one ([module docs](self)): training's and inference's.
pub(crate) fn max_pool2x2(x: &Tensor) -> Result<Tensor> {
    Ok(x.contiguous()?.apply_op1(MaxPool)?)
}

struct MaxPool;

impl CustomOp1 for MaxPool {
    fn name(&self) -> &'static str {
        "tactile-max-pool-2x2"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = l.shape().dims4()?;
        let x = crate::ops::contiguous_f32(s, l, "max-pool: input")?;
        let (ho, wo) = (h / 2, w / 2);
        let mut out = vec![0f32; b * c * ho * wo];
        if ho * wo > 0 {
            out.par_chunks_mut(ho * wo)
                .zip(x.par_chunks(h * w))
                .for_each(|(o, p)| pool_plane(p, w, o, wo));
        }
        Ok((CpuStorage::F32(out), Shape::from((b, c, ho, wo))))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(
            arg.contiguous()?
                .apply_op2_no_bwd(&grad.contiguous()?, &MaxPoolGrad)?,
        ))
    }
}

/// (x, dy) → dx of [`MaxPool`].
struct MaxPoolGrad;

impl candle_core::CustomOp2 for MaxPoolGrad {
    fn name(&self) -> &'static str {
        "tactile-max-pool-2x2-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = l1.shape().dims4()?;
        let (ho, wo) = (h / 2, w / 2);
        if l2.shape().dims() != [b, c, ho, wo] {
            candle_core::bail!(
                "max-pool gradient: {:?} does not fit the input {:?}",
                l2.shape(),
                l1.shape()
            );
        }
        let x = crate::ops::contiguous_f32(s1, l1, "max-pool gradient: input")?;
        let dy = crate::ops::contiguous_f32(s2, l2, "max-pool gradient: output gradient")?;
        let mut dx = vec![0f32; x.len()];
        if ho * wo > 0 {
            dx.par_chunks_mut(h * w)
                .zip(x.par_chunks(h * w))
                .zip(dy.par_chunks(ho * wo))
                .for_each(|((dx, x), dy)| unpool_plane(x, w, dy, wo, dx));
        }
        Ok((CpuStorage::F32(dx), l1.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::R;
    use candle_core::{Device, Var};

    /// The pool (training's and inference's) is candle's forward, odd edges included.
    #[test]
    fn forward_is_candles_max_pool() -> R {
        let dev = Device::Cpu;
        for (h, w) in [(8, 8), (7, 9), (2, 2), (3, 2)] {
            let x = Tensor::randn(0f32, 1.0, (2, 3, h, w), &dev)?;
            let theirs = x.max_pool2d(2)?.flatten_all()?.to_vec1::<f32>()?;
            let ours = max_pool2x2(&x)?.flatten_all()?.to_vec1::<f32>()?;
            assert_eq!(ours, theirs, "{h}×{w}");
            // A strided view is pooled as what it shows.
            let xt = x.transpose(2, 3)?;
            let ours = max_pool2x2(&xt)?.flatten_all()?.to_vec1::<f32>()?;
            let theirs = xt.max_pool2d(2)?.flatten_all()?.to_vec1::<f32>()?;
            assert_eq!(ours, theirs, "{h}×{w} transposed");
        }
        Ok(())
    }

    /// Each window's gradient reaches its first maximum whole, every other input gets zero:
    /// with unique maxima, `dx · x` summed is `dy · pooled` summed, and each pooled value's
    /// gradient is found at the input that holds it.
    #[test]
    fn gradient_goes_to_the_first_maximum() -> R {
        let dev = Device::Cpu;
        // Ties: a window of four zeros and one with two equal maxima.
        #[rustfmt::skip]
        let x: Vec<f32> = vec![
            0.0, 0.0, 1.0, 5.0, 9.0,
            0.0, 0.0, 5.0, 2.0, 9.0,
            3.0, -1.0, -2.0, -4.0, 9.0,
        ];
        let xv = Var::from_vec(x, (1, 1, 3, 5), &dev)?;
        let y = max_pool2x2(xv.as_tensor())?;
        assert_eq!(y.flatten_all()?.to_vec1::<f32>()?, vec![0.0, 5.0]);
        let dy = Tensor::new(&[[[[2.0f32, 3.0]]]], &dev)?;
        let grads = (y * dy)?.sum_all()?.backward()?;
        let dx = grads
            .get(xv.as_tensor())
            .unwrap()
            .flatten_all()?
            .to_vec1::<f32>()?;
        #[rustfmt::skip]
        let want: Vec<f32> = vec![
            2.0, 0.0, 0.0, 3.0, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0,
        ];
        assert_eq!(dx, want);

        // Random maxima (almost surely unique), larger planes on the thread pool.
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (3, 4, 10, 12), &dev)?)?;
        let y = max_pool2x2(x.as_tensor())?;
        let dy = Tensor::randn(0f32, 1.0, y.shape(), &dev)?;
        let grads = (&y * &dy)?.sum_all()?.backward()?;
        let dx = grads.get(x.as_tensor()).unwrap();
        let xs = x.as_tensor().flatten_all()?.to_vec1::<f32>()?;
        let dxs = dx.flatten_all()?.to_vec1::<f32>()?;
        let (ys, dys) = (
            y.flatten_all()?.to_vec1::<f32>()?,
            dy.flatten_all()?.to_vec1::<f32>()?,
        );
        assert_eq!(dxs.iter().filter(|&&g| g != 0.0).count(), dys.len());
        for (p, (yv, g)) in ys.iter().zip(&dys).enumerate() {
            let (plane, oy, ox) = (p / 30, p % 30 / 6, p % 6);
            let at = plane * 120 + 2 * oy * 12 + 2 * ox;
            let hits: Vec<usize> = [at, at + 1, at + 12, at + 13]
                .into_iter()
                .filter(|&i| xs[i] == *yv)
                .collect();
            assert_eq!(hits.len(), 1);
            assert_eq!(dxs[hits[0]], *g);
        }
        Ok(())
    }

    #[test]
    fn a_gradient_of_the_wrong_shape_is_an_error() -> R {
        let dev = Device::Cpu;
        let x = Tensor::zeros((1, 1, 4, 4), candle_core::DType::F32, &dev)?;
        let dy = Tensor::zeros((1, 1, 3, 2), candle_core::DType::F32, &dev)?;
        assert!(x.apply_op2_no_bwd(&dy, &MaxPoolGrad).is_err());
        Ok(())
    }
}
