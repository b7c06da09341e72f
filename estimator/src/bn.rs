//! Batch-norm in training mode (batch statistics), optionally followed by a ReLU, as one
//! candle custom op with its own backward.
//!
//! candle-nn's `BatchNorm::forward_train` is a chain of a dozen tensor ops (transpose, mean,
//! centre, square, mean, add ε, square root, divide, multiply, add) and its backward is as
//! many again, each a full pass over the activations plus, in candle's gradient store, a
//! zeroed tensor and an add per edge. Here the forward is two passes (statistics, then
//! normalise) and the backward two (the two sums, then the input gradient), per channel.
//!
//! Layout: channels first, `[C, B, H, W]`, as the training convolution writes it
//! ([`crate::ops::conv::conv2d_channels_first`]); the statistics are over each channel's row.
//! The sums are in f64, one channel at a time, each by a fixed set of partial sums, so the
//! result does not depend on the thread count.

use crate::ops::contiguous_f32;
use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor, Var,
};
use candle_nn::BatchNorm;
use rayon::prelude::*;

/// Elements per rayon task at least: below this the hand-off costs more than it saves.
const MIN_ELEMS_PER_TASK: usize = 1 << 14;

/// Channels (rows of `n` elements) per rayon task at least.
fn rows_per_task(n: usize) -> usize {
    (MIN_ELEMS_PER_TASK / n.max(1)).max(1)
}

/// Partial sums per row: element i goes to lane `i % LANES`, and the lanes are added in
/// order at the end. Independent lanes vectorise (f64 × 4 per AVX2 register) and hide the
/// adder's latency; the order is fixed, so the sum does not depend on the thread count.
const LANES: usize = 8;

/// `Σᵢ f(i)` over `0..n` in f64, by [`LANES`] partial sums.
#[inline(always)]
fn lane_sum(n: usize, f: impl Fn(usize) -> f64) -> f64 {
    let mut acc = [0f64; LANES];
    let full = n - n % LANES;
    for i in (0..full).step_by(LANES) {
        for (l, a) in acc.iter_mut().enumerate() {
            *a += f(i + l);
        }
    }
    for (l, a) in acc.iter_mut().enumerate().take(n - full) {
        *a += f(full + l);
    }
    acc.iter().sum()
}

/// Per channel: the mean and the biased variance (mean of squared deviations), f64 sums.
#[inline(always)]
fn stats(row: &[f32]) -> (f32, f32) {
    let n = row.len();
    let nf = n as f64;
    let mean = lane_sum(n, |i| row[i] as f64) / nf;
    let var = lane_sum(n, |i| {
        let d = row[i] as f64 - mean;
        d * d
    }) / nf;
    (mean as f32, var as f32)
}

/// `[C, N]` → `[2, C]`: the rows' means, then their biased variances.
struct Stats {
    c: usize,
}

impl CustomOp1 for Stats {
    fn name(&self) -> &'static str {
        "tactile-bn-stats"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s, l, "batch-norm: input")?;
        let n = x.len() / self.c;
        let per = rows_per_task(n);
        let arch = kernels::simd::arch();
        let mv: Vec<(f32, f32)> = x
            .par_chunks(n)
            .with_min_len(per)
            .map(|row| arch.dispatch(|| stats(row)))
            .collect();
        let mut out: Vec<f32> = mv.iter().map(|p| p.0).collect();
        out.extend(mv.iter().map(|p| p.1));
        Ok((CpuStorage::F32(out), Shape::from((2, self.c))))
    }
}

/// `y = γ·(x − μ)·inv + β` (then ReLU when `relu`), rows `[C, N]`, with the statistics fixed.
struct Normalise {
    mean: Vec<f32>,
    inv: Vec<f32>,
    relu: bool,
}

/// One element before the ReLU, `γ·(v − μ)·inv + β`: the forward and the backward (for the
/// ReLU's mask) share it.
#[inline(always)]
fn affine(g: f32, b: f32, mean: f32, inv: f32, v: f32) -> f32 {
    g * ((v - mean) * inv) + b
}

impl CustomOp3 for Normalise {
    fn name(&self) -> &'static str {
        "tactile-bn-normalise"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s1, l1, "batch-norm: input")?;
        let gamma = contiguous_f32(s2, l2, "batch-norm: weight")?;
        let beta = contiguous_f32(s3, l3, "batch-norm: bias")?;
        let c = self.mean.len();
        let n = x.len() / c;
        let mut out = vec![0f32; x.len()];
        let per = rows_per_task(n);
        out.par_chunks_mut(n)
            .zip(x.par_chunks(n))
            .enumerate()
            .with_min_len(per)
            .for_each(|(ch, (o, xr))| {
                let (g, b) = (gamma[ch], beta[ch]);
                let (mean, inv) = (self.mean[ch], self.inv[ch]);
                kernels::simd::arch().dispatch(
                    #[inline(always)]
                    || {
                        if self.relu {
                            for (o, &v) in o.iter_mut().zip(xr) {
                                *o = affine(g, b, mean, inv, v).max(0.0);
                            }
                        } else {
                            for (o, &v) in o.iter_mut().zip(xr) {
                                *o = affine(g, b, mean, inv, v);
                            }
                        }
                    },
                )
            });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        beta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let c = self.mean.len();
        let out = x.contiguous()?.apply_op3_no_bwd(
            &grad.contiguous()?,
            &Tensor::cat(&[gamma, beta], 0)?,
            &Backward(self),
        )?;
        let n = x.elem_count();
        let dx = out.narrow(0, 0, n)?.reshape(x.shape())?;
        let dgamma = out.narrow(0, n, c)?;
        let dbeta = out.narrow(0, n + c, c)?;
        Ok((Some(dx), Some(dgamma), Some(dbeta)))
    }
}

/// (x, dy, [γ; β]) → `[dx (C·N) ; dγ (C) ; dβ (C)]`, flat.
struct Backward<'a>(&'a Normalise);

impl CustomOp3 for Backward<'_> {
    fn name(&self) -> &'static str {
        "tactile-bn-backward"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let op = self.0;
        let x = contiguous_f32(s1, l1, "batch-norm: input")?;
        let dy = contiguous_f32(s2, l2, "batch-norm: gradient")?;
        let gb = contiguous_f32(s3, l3, "batch-norm: weight and bias")?;
        let c = op.mean.len();
        let (gamma, beta) = gb.split_at(c);
        let n = x.len() / c;
        let mut out = vec![0f32; x.len() + 2 * c];
        let (dx, rest) = out.split_at_mut(x.len());
        let per = rows_per_task(n);
        let sums: Vec<(f32, f32)> = dx
            .par_chunks_mut(n)
            .zip(x.par_chunks(n).zip(dy.par_chunks(n)))
            .enumerate()
            .with_min_len(per)
            .map(|(ch, (dxr, (xr, dyr)))| {
                kernels::simd::arch().dispatch(
                    #[inline(always)]
                    || channel_backward(op, (gamma[ch], beta[ch]), ch, dxr, xr, dyr),
                )
            })
            .collect();
        let (dg, db) = rest.split_at_mut(c);
        for (ch, (g, b)) in sums.into_iter().enumerate() {
            dg[ch] = g;
            db[ch] = b;
        }
        Ok((CpuStorage::F32(out), Shape::from(x.len() + 2 * c)))
    }
}

/// One channel of [`Backward`]: its input gradient into `dxr`, and (Σ d·x̂, Σ d).
#[inline(always)]
fn channel_backward(
    op: &Normalise,
    (g, b): (f32, f32),
    ch: usize,
    dxr: &mut [f32],
    xr: &[f32],
    dyr: &[f32],
) -> (f32, f32) {
    let n = xr.len();
    let (mean, inv) = (op.mean[ch], op.inv[ch]);
    // The upstream gradient through the ReLU (zero where the output was clipped) into `dxr`.
    if op.relu {
        for (o, (&v, &d)) in dxr.iter_mut().zip(xr.iter().zip(dyr)) {
            *o = if affine(g, b, mean, inv, v) > 0.0 {
                d
            } else {
                0.0
            };
        }
    } else {
        dxr.copy_from_slice(dyr);
    }
    // Its two sums, Σ d and Σ d·x̂.
    let d: &[f32] = dxr;
    let sb = lane_sum(n, |i| d[i] as f64);
    let sg = lane_sum(n, |i| d[i] as f64 * ((xr[i] - mean) * inv) as f64);
    let nf = n as f64;
    let (mb, mg) = ((sb / nf) as f32, (sg / nf) as f32);
    let k = g * inv;
    for (o, &v) in dxr.iter_mut().zip(xr) {
        let xhat = (v - mean) * inv;
        *o = k * (*o - mb - xhat * mg);
    }
    (sg as f32, sb as f32)
}

/// Training-mode batch-norm of `x`, channels first (`[C, B, H, W]`, as
/// [`crate::ops::conv::conv2d_channels_first`] gives), with `bn`'s weight and bias (then a ReLU
/// when `relu`), updating `bn`'s running mean and variance as candle-nn does (momentum
/// `bn.momentum()`, the variance's average unbiased by `N/(N−1)`). Returns `[C, B, H, W]`.
/// Gradients flow to `x`, the weight and the bias.
pub(crate) fn batch_norm_train(x: &Tensor, bn: &BatchNorm, relu: bool) -> Result<Tensor> {
    let (c, b, h, w) = x.dims4()?;
    let Some((gamma, beta)) = bn.weight_and_bias() else {
        candle_core::bail!("batch-norm: the training op needs a weight and a bias");
    };
    let x = x.contiguous()?;
    let st = x.apply_op1_no_bwd(&Stats { c })?.to_vec2::<f32>()?;
    let (mean, var) = (&st[0], &st[1]);
    let eps = bn.eps();
    let inv: Vec<f32> = var
        .iter()
        .map(|&v| (1.0 / (v as f64 + eps).sqrt()) as f32)
        .collect();

    let n = (b * h * w) as f64;
    let m = bn.momentum();
    let dev = x.device();
    let rm = bn.running_mean().to_vec1::<f32>()?;
    let rv = bn.running_var().to_vec1::<f32>()?;
    let rm: Vec<f32> = rm
        .iter()
        .zip(mean)
        .map(|(&r, &u)| ((r as f64) * (1.0 - m) + (u as f64) * m) as f32)
        .collect();
    let rv: Vec<f32> = rv
        .iter()
        .zip(var)
        .map(|(&r, &v)| ((r as f64) * (1.0 - m) + (v as f64) * m * n / (n - 1.0)) as f32)
        .collect();
    Var::from_tensor(bn.running_mean())?.set(&Tensor::from_vec(rm, c, dev)?)?;
    Var::from_tensor(bn.running_var())?.set(&Tensor::from_vec(rv, c, dev)?)?;

    let op = Normalise {
        mean: mean.clone(),
        inv,
        relu,
    };
    x.apply_op3(gamma, beta, op)
}

/// `relu(y + s)` of two tensors of one shape, contiguous (a residual block's output in
/// training): one pass, where candle's add then relu are two, and a backward of one pass that
/// hands the same gradient to both, where candle's is a mask, a product and two adds in its
/// gradient store. The gradient passes where `y + s ≥ 0`, as candle's relu's does.
pub(crate) fn add_relu(y: &Tensor, s: &Tensor) -> Result<Tensor> {
    y.contiguous()?.apply_op2(&s.contiguous()?, AddRelu)
}

struct AddRelu;

impl CustomOp2 for AddRelu {
    fn name(&self) -> &'static str {
        "tactile-add-relu"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let y = contiguous_f32(s1, l1, "add-relu: input")?;
        let s = contiguous_f32(s2, l2, "add-relu: skip")?;
        if l1.shape() != l2.shape() {
            candle_core::bail!("add-relu: {:?} and {:?} differ", l1.shape(), l2.shape());
        }
        let mut out = vec![0f32; y.len()];
        out.par_chunks_mut(MIN_ELEMS_PER_TASK)
            .zip(
                y.par_chunks(MIN_ELEMS_PER_TASK)
                    .zip(s.par_chunks(MIN_ELEMS_PER_TASK)),
            )
            .for_each(|(o, (y, s))| {
                for (o, (&a, &b)) in o.iter_mut().zip(y.iter().zip(s)) {
                    *o = (a + b).max(0.0);
                }
            });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
    fn bwd(
        &self,
        y: &Tensor,
        s: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = y.apply_op3_no_bwd(s, &grad.contiguous()?, &AddReluBackward)?;
        Ok((Some(g.clone()), Some(g)))
    }
}

/// (y, s, dy) → `dy` where `y + s ≥ 0`, else 0.
struct AddReluBackward;

impl CustomOp3 for AddReluBackward {
    fn name(&self) -> &'static str {
        "tactile-add-relu-backward"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let y = contiguous_f32(s1, l1, "add-relu: input")?;
        let s = contiguous_f32(s2, l2, "add-relu: skip")?;
        let dy = contiguous_f32(s3, l3, "add-relu: gradient")?;
        let mut out = vec![0f32; y.len()];
        out.par_chunks_mut(MIN_ELEMS_PER_TASK)
            .zip(
                y.par_chunks(MIN_ELEMS_PER_TASK)
                    .zip(s.par_chunks(MIN_ELEMS_PER_TASK))
                    .zip(dy.par_chunks(MIN_ELEMS_PER_TASK)),
            )
            .for_each(|(o, ((y, s), dy))| {
                for (o, ((&a, &b), &d)) in o.iter_mut().zip(y.iter().zip(s).zip(dy)) {
                    *o = if a + b >= 0.0 { d } else { 0.0 };
                }
            });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::{VarBuilder, VarMap};

    type R = std::result::Result<(), Box<dyn std::error::Error>>;

    fn max_diff(a: &Tensor, b: &Tensor) -> Result<f32> {
        (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
    }

    /// Against candle-nn's BatchNorm (+ relu) in training mode: the output, the three
    /// gradients of a weighted sum of the output, and the running statistics.
    #[test]
    fn matches_candle_batch_norm_forward_backward_and_running_stats() -> R {
        let dev = Device::Cpu;
        for relu in [false, true] {
            let (b, c, h, w) = (3, 5, 4, 6);
            let map = VarMap::new();
            let vb = VarBuilder::from_varmap(&map, DType::F32, &dev);
            let bn = candle_nn::batch_norm(c, 1e-5, vb.pp("bn"))?;
            // A non-trivial weight and bias.
            for (name, t) in map.data().lock().unwrap().iter() {
                if name.ends_with("weight") || name.ends_with("bias") {
                    t.set(&((Tensor::randn(0f32, 1.0, c, &dev)? * 0.5)? + 1.0)?)?;
                }
            }
            let conv_like =
                Var::from_tensor(&(Tensor::randn(0f32, 2.0, (c, b, h, w), &dev)? + 0.7)?)?;
            let x = conv_like.as_tensor().transpose(0, 1)?;
            let weights = Tensor::randn(0f32, 1.0, (b, c, h, w), &dev)?;
            let (gamma, beta) = bn.weight_and_bias().unwrap();

            let theirs = {
                let y = bn.forward_train(&x)?;
                if relu {
                    y.relu()?
                } else {
                    y
                }
            };
            let (trm, trv) = (bn.running_mean().copy()?, bn.running_var().copy()?);
            let gt = (&theirs * &weights)?.sum_all()?.backward()?;
            // Reset the running statistics and run ours.
            Var::from_tensor(bn.running_mean())?.set(&Tensor::zeros(c, DType::F32, &dev)?)?;
            Var::from_tensor(bn.running_var())?.set(&Tensor::ones(c, DType::F32, &dev)?)?;
            let ours = batch_norm_train(conv_like.as_tensor(), &bn, relu)?.transpose(0, 1)?;
            let go = (&ours * &weights)?.sum_all()?.backward()?;

            assert!(max_diff(&ours, &theirs)? < 1e-5, "forward, relu {relu}");
            assert!(max_diff(bn.running_mean(), &trm)? < 1e-6);
            assert!(max_diff(bn.running_var(), &trv)? < 1e-5);
            for (what, t) in [
                ("x", conv_like.as_tensor()),
                ("weight", gamma),
                ("bias", beta),
            ] {
                let (a, b) = (go.get(t).unwrap(), gt.get(t).unwrap());
                let d = max_diff(a, b)?;
                assert!(d < 1e-4, "grad {what}, relu {relu}: {d}");
            }
        }
        Ok(())
    }

    /// `add_relu` against candle's add then relu: the same bits forward, and the same
    /// gradients of both inputs (zeros of the sum included, where candle's relu passes the
    /// gradient).
    #[test]
    fn add_relu_matches_candle_add_then_relu() -> R {
        let dev = Device::Cpu;
        let n = 3 * MIN_ELEMS_PER_TASK + 17;
        let y = Var::from_tensor(&Tensor::randn(0f32, 1.0, n, &dev)?)?;
        // Some exact zeros of the sum: s = −y there.
        let s0 = Tensor::randn(0f32, 1.0, n, &dev)?.to_vec1::<f32>()?;
        let yv = y.as_tensor().to_vec1::<f32>()?;
        let s0: Vec<f32> = s0
            .iter()
            .zip(&yv)
            .enumerate()
            .map(|(i, (&a, &b))| if i % 7 == 0 { -b } else { a })
            .collect();
        let s = Var::from_vec(s0, n, &dev)?;
        let w = Tensor::randn(0f32, 1.0, n, &dev)?;
        let theirs = (y.as_tensor() + s.as_tensor())?.relu()?;
        let ours = add_relu(y.as_tensor(), s.as_tensor())?;
        assert!(crate::test_util::bits(&ours)? == crate::test_util::bits(&theirs)?);
        let gt = (&theirs * &w)?.sum_all()?.backward()?;
        let go = (&ours * &w)?.sum_all()?.backward()?;
        for v in [&y, &s] {
            let (a, b) = (
                go.get(v.as_tensor()).unwrap(),
                gt.get(v.as_tensor()).unwrap(),
            );
            assert_eq!(max_diff(a, b)?, 0.0);
        }
        Ok(())
    }

    /// The gradient of x against central finite differences in f64 of the op's own forward.
    #[test]
    fn input_gradient_matches_finite_differences() -> R {
        let dev = Device::Cpu;
        let (b, c, h, w) = (2, 2, 3, 3);
        let map = VarMap::new();
        let vb = VarBuilder::from_varmap(&map, DType::F32, &dev);
        let bn = candle_nn::batch_norm(c, 1e-5, vb.pp("bn"))?;
        let x0: Vec<f32> = (0..b * c * h * w)
            .map(|i| ((i * 37 % 17) as f32 - 8.0) * 0.25)
            .collect();
        let weights = Tensor::randn(0f32, 1.0, (c, b, h, w), &dev)?;
        let f = |xs: &[f32]| -> Result<f64> {
            let x = Tensor::from_slice(xs, (c, b, h, w), &dev)?;
            let y = batch_norm_train(&x, &bn, false)?;
            (y * &weights)?
                .sum_all()?
                .to_dtype(DType::F64)?
                .to_scalar::<f64>()
        };
        let xv = Var::from_slice(&x0, (c, b, h, w), &dev)?;
        let y = batch_norm_train(xv.as_tensor(), &bn, false)?;
        let g = (y * &weights)?.sum_all()?.backward()?;
        let g = g
            .get(xv.as_tensor())
            .unwrap()
            .flatten_all()?
            .to_vec1::<f32>()?;
        let eps = 1e-2f32;
        for i in [0, 5, 11, 20, 35] {
            let mut p = x0.clone();
            p[i] += eps;
            let mut m = x0.clone();
            m[i] -= eps;
            let fd = (f(&p)? - f(&m)?) / (2.0 * eps as f64);
            assert!(
                (fd - g[i] as f64).abs() < 2e-2,
                "x[{i}]: fd {fd} vs {}",
                g[i]
            );
        }
        Ok(())
    }
}
