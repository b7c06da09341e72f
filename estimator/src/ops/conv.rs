//! Convolutions as candle ops over [`kernels::conv`]. For training, `conv2d_channels_first`:
//! one custom op whose forward multiplies the weights by the column matrix of its input
//! without writing that matrix (the gemm reads it from a padded, phase-split copy of the
//! input), and whose backward reads the same copy for the weight gradient (`WeightGrad`) and
//! scatters the input gradient. candle 0.11's own CPU conv2d backward uses a naive transposed
//! convolution for the input gradient and a batch-as-channels convolution for the weight
//! gradient, which made a training step of the small ResNet ~10× slower than forward; here
//! both gradients are gemms plus a scatter-add. For inference, [`infer`] over a
//! [`InferConv`]: the same column-free gemm per image, bias and ReLU in the same pass.
//!
//! Shapes: `x [B, C, H, W]`, `w [C_out, C, k, k]` → `[B, C_out, H_o, W_o]`, with
//! `H_o = (H + 2·pad − k)/stride + 1`. The column matrix is `[C·k·k, B·H_o·W_o]`. Training
//! keeps `[C, B, H, W]` in and out (the column matrix is the same, read from the other
//! layout). `conv2d` (im2col, then candle's matmul, through candle's graph; tests only) is
//! the reference the tests hold the others to.

use super::contiguous_f32;
use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use kernels::conv::{grad, Geometry, InferConv};

/// The geometry of `x [B, C, H, W]` ∗ `w [C_out, C, k, k]`; an error when they do not fit.
fn geometry(x: &Tensor, w: &Tensor, stride: usize, pad: usize) -> Result<Geometry> {
    let (b, c, h, wd) = x.dims4()?;
    let (_, ci, k, k2) = w.dims4()?;
    if ci != c || k != k2 {
        candle_core::bail!(
            "conv2d: input {:?} does not fit kernel {:?}",
            x.dims(),
            w.dims()
        );
    }
    Ok(Geometry {
        b,
        c,
        h,
        w: wd,
        k,
        stride,
        pad,
        channels_first: false,
    })
}

/// [`geometry`] for `x [C, B, H, W]`, channels first.
fn geometry_channels_first(x: &Tensor, w: &Tensor, stride: usize, pad: usize) -> Result<Geometry> {
    let (c, b, h, wd) = x.dims4()?;
    let g = geometry(&x.reshape((b, c, h, wd))?, w, stride, pad)?;
    Ok(Geometry {
        channels_first: true,
        ..g
    })
}

/// `conv`'s output for `x [B, C_in, H, W]`, `[B, C_out, H_o, W_o]`, and `relu` of it when
/// `relu` (in one pass over the output).
pub(crate) fn infer(conv: &InferConv, x: &Tensor, relu: bool) -> Result<Tensor> {
    x.contiguous()?.apply_op1_no_bwd(&ConvOp { conv, relu })
}

/// `t [R, C]` transposed, `[C, R]`, contiguous, without a gradient: by tiles
/// ([`kernels::layout::transpose`]), where candle's strided copy of `.t()` walks the source a column at a
/// time.
pub(crate) fn transposed(t: &Tensor) -> Result<Tensor> {
    t.contiguous()?.apply_op1_no_bwd(&Transposed)
}

/// A contiguous matrix `[R, C]` → its transpose `[C, R]`, contiguous ([`kernels::layout::transpose`]).
struct Transposed;

impl CustomOp1 for Transposed {
    fn name(&self) -> &'static str {
        "tactile-transpose"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (rows, cols) = l.shape().dims2()?;
        let src = contiguous_f32(s, l, "transpose: input")?;
        Ok((
            CpuStorage::F32(kernels::layout::transpose(src, rows, cols)),
            Shape::from((cols, rows)),
        ))
    }
}

#[cfg(test)]
struct Im2Col(Geometry);

#[cfg(test)]
impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "tactile-im2col"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = self.0;
        let mut out = vec![0f32; g.rows() * g.cols()];
        kernels::conv::im2col_par_into(&g, contiguous_f32(s, l, "im2col: input")?, &mut out);
        Ok((CpuStorage::F32(out), Shape::from((g.rows(), g.cols()))))
    }
    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad.contiguous()?.apply_op1_no_bwd(&Col2Im(self.0))?))
    }
}

struct Col2Im(Geometry);

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "tactile-col2im"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = self.0;
        let cols = contiguous_f32(s, l, "col2im: input")?;
        let out = grad::col2im(&g, cols);
        let shape = if g.channels_first {
            (g.c, g.b, g.h, g.w)
        } else {
            (g.b, g.c, g.h, g.w)
        };
        Ok((CpuStorage::F32(out), Shape::from(shape)))
    }
}

/// `x [B,C,H,W]` ∗ `w [C_out,C,k,k]` (square kernel, zero padding) → `[B,C_out,H_o,W_o]`.
#[cfg(test)]
pub(crate) fn conv2d(x: &Tensor, w: &Tensor, stride: usize, pad: usize) -> Result<Tensor> {
    let g = geometry(x, w, stride, pad)?;
    let (co, b) = (w.dim(0)?, g.b);
    let (ho, wo) = g.out_hw();
    let cols = x.contiguous()?.apply_op1(Im2Col(g))?;
    let out = w.reshape((co, g.rows()))?.matmul(&cols)?;
    out.reshape((co, b, ho, wo))?.transpose(0, 1)
}

/// [`conv2d`] for eval mode: the training convolution's column-free product
/// (`ConvCols`, [`kernels::sgemm`]'s kernel) on `[B, C, H, W]`, instead of im2col and candle's
/// matmul, whose summation order depends on the CPU. Gradients flow as in training.
pub(crate) fn conv2d_eval(x: &Tensor, w: &Tensor, stride: usize, pad: usize) -> Result<Tensor> {
    let g = geometry(x, w, stride, pad)?;
    x.contiguous()?
        .apply_op2(&w.contiguous()?, ConvTrain(g))?
        .transpose(0, 1)
}

/// (a `[M, K]`, b `[K, N]`) → a·b ([`kernels::sgemm`]), both contiguous; no gradient.
struct MatMul;

impl candle_core::CustomOp2 for MatMul {
    fn name(&self) -> &'static str {
        "tactile-matmul"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (m, k) = l1.shape().dims2()?;
        let (k2, n) = l2.shape().dims2()?;
        if k != k2 {
            candle_core::bail!("matmul: [{m}, {k}] does not fit [{k2}, {n}]");
        }
        let a = contiguous_f32(s1, l1, "matmul: left")?;
        let b = contiguous_f32(s2, l2, "matmul: right")?;
        let mut out = vec![0f32; m * n];
        kernels::sgemm(a, b, &mut out, m, k, n);
        Ok((CpuStorage::F32(out), Shape::from((m, n))))
    }
}

/// `a [M, K] · b [K, N]` with [`kernels::sgemm`], no gradient (the backward passes' products).
pub(crate) fn matmul_no_bwd(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    a.contiguous()?.apply_op2_no_bwd(&b.contiguous()?, &MatMul)
}

/// [`conv2d`] with the input and the output channels first: `x [C, B, H, W]` →
/// `[C_out, B, H_o, W_o]`, contiguous (the layout training keeps its activations in: what
/// training-mode batch-norm reads, [`crate::bn`], and the next convolution's im2col, with no
/// transpose between), as one op whose backward does the two gemms and the col2im itself. Through candle's graph instead (im2col, reshape, matmul,
/// reshape), every edge's gradient, the column matrix's among them, is a zeroed tensor plus
/// an add in candle's gradient store; here only `x`'s and `w`'s are.
pub(crate) fn conv2d_channels_first(
    x: &Tensor,
    w: &Tensor,
    stride: usize,
    pad: usize,
) -> Result<Tensor> {
    let g = geometry_channels_first(x, w, stride, pad)?;
    x.contiguous()?.apply_op2(&w.contiguous()?, ConvTrain(g))
}

/// (x, w) → `[C_out, B, H_o, W_o]`; the gradient goes to x and w. The forward and the weight
/// gradient ([`WeightGrad`]) read the column matrix from x as they go (`ConvCols`): it is
/// never written whole.
struct ConvTrain(Geometry);

impl candle_core::CustomOp2 for ConvTrain {
    fn name(&self) -> &'static str {
        "tactile-conv-train"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = self.0;
        let x = contiguous_f32(s1, l1, "conv: input")?;
        let w = contiguous_f32(s2, l2, "conv: weight")?;
        if x.len() != g.b * g.c * g.h * g.w || w.len() % g.rows() != 0 {
            candle_core::bail!("conv: input or weight does not fit the geometry {g:?}");
        }
        let co = w.len() / g.rows();
        let (ho, wo) = g.out_hw();
        let out = kernels::conv::forward(&g, x, w, co);
        Ok((CpuStorage::F32(out), Shape::from((co, g.b, ho, wo))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = self.0;
        let co = w.dim(0)?;
        let dy = grad.contiguous()?.reshape((co, g.cols()))?;
        let dw = x
            .contiguous()?
            .apply_op2_no_bwd(&dy, &WeightGrad(g))?
            .reshape(w.shape())?;
        // The input's gradient only where the input needs one (not the images into the
        // stem).
        let dx = if !x.track_op() {
            None
        } else {
            Some(if grad::input_grad_as_conv(&g) {
                input_grad_conv(g, w, &dy, co)?
            } else {
                // Wᵀ (2.4 M values for the paper width's last stage).
                let wt = transposed(&w.reshape((co, g.rows()))?)?;
                if co <= grad::INPUT_GRAD_MAX_C_OUT && g.channels_first {
                    wt.apply_op2_no_bwd(&dy, &InputGrad(g))?
                } else {
                    matmul_no_bwd(&wt, &dy)?.apply_op1_no_bwd(&Col2Im(g))?
                }
            })
        };
        Ok((dx, Some(dw)))
    }
}

/// `dx [C, B, H, W]` of a stride-1, "same"-padded training convolution (`w [C_out, C, k, k]`,
/// `dy [C_out, B·H·W]`) as the forward convolution of `dy` with the kernel flipped and its
/// channels swapped, `w'[c, o, ky, kx] = w[o, c, k−1−ky, k−1−kx]`: the same column-matrix
/// product as the forward pass (`ConvCols`, nothing written whole). Each element of dx is
/// one fused multiply-add chain over (o, ky, kx), so its bits differ from the col2im path's
/// (a chain over o per tap, the taps then added) by rounding only.
fn input_grad_conv(g: Geometry, w: &Tensor, dy: &Tensor, co: usize) -> Result<Tensor> {
    let (c, k) = (g.c, g.k);
    let w = w.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
    let wf = grad::flipped_kernel(&w, co, c, k);
    let wf = Tensor::from_vec(wf, (c, co, k, k), dy.device())?;
    let dy = dy.reshape((co, g.b, g.h, g.w))?;
    let gd = geometry_channels_first(&dy, &wf, 1, g.pad)?;
    dy.apply_op2_no_bwd(&wf, &ConvTrain(gd))
}

/// (`Wᵀ [C·k², C_out]`, `dy [C_out, B·H_o·W_o]`) → `dx [C, B, H, W]`: the training
/// convolution's input gradient, col2im of `Wᵀ·dy`, channels first, without that column
/// matrix ever whole. For each input channel and image, its k² rows over that image's
/// columns go into a small block reused from call to call (one sgemm), which is scattered
/// into dx at once while it is in cache. Each element of dx sums its kernel taps in the same
/// order however the channels are split between threads.
struct InputGrad(Geometry);

impl candle_core::CustomOp2 for InputGrad {
    fn name(&self) -> &'static str {
        "tactile-conv-input-grad"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = self.0;
        if !g.channels_first {
            candle_core::bail!("conv input gradient: the training layout is channels first");
        }
        let wt = contiguous_f32(s1, l1, "conv input gradient: weight")?;
        let dy = contiguous_f32(s2, l2, "conv input gradient: output gradient")?;
        let n = g.cols();
        let co = wt.len() / g.rows();
        if dy.len() != co * n {
            candle_core::bail!(
                "conv input gradient: {} values for {co} × {n} output gradients",
                dy.len()
            );
        }
        let dx = grad::input_grad_blocks(&g, wt, dy, co);
        Ok((CpuStorage::F32(dx), Shape::from((g.c, g.b, g.h, g.w))))
    }
}

/// (x `[C, B, H, W]`, dy `[C_out, B·H_o·W_o]`) → `dw [C_out, C·k²]`: the training
/// convolution's weight gradient, `dy · colsᵀ`, with the column matrix read from the
/// (padded, phase-split) input as the kernel goes instead of written whole. The kernel keeps
/// a block of `dwᵀ` (8 rows × 32 output channels on AVX-512, 6 × 16 on AVX2) in registers and
/// walks the output pixels in blocks, the block's partial sums stored and reloaded between
/// pixel blocks: every element is one fused multiply-add chain over the pixels in order, so
/// the result depends neither on the blocking, the split into two tasks (by rows of `dwᵀ`)
/// nor the instruction set (tested).
struct WeightGrad(Geometry);

impl candle_core::CustomOp2 for WeightGrad {
    fn name(&self) -> &'static str {
        "tactile-conv-weight-grad"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = self.0;
        let x = contiguous_f32(s1, l1, "conv weight gradient: input")?;
        let dy = contiguous_f32(s2, l2, "conv weight gradient: output gradient")?;
        let n = g.cols();
        if x.len() != g.b * g.c * g.h * g.w || n == 0 || dy.len() % n != 0 {
            candle_core::bail!("conv weight gradient: input or gradient does not fit {g:?}");
        }
        let co = dy.len() / n;
        let dw = grad::weight_gradient(&g, x, dy, co);
        Ok((CpuStorage::F32(dw), Shape::from((co, g.rows()))))
    }
}

/// An [`InferConv`] as a candle op, with ReLU applied to the output or not.
struct ConvOp<'a> {
    conv: &'a InferConv,
    relu: bool,
}

impl CustomOp1 for ConvOp<'_> {
    fn name(&self) -> &'static str {
        "tactile-infer-conv"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let this = self.conv;
        let (b, c, h, w) = l.shape().dims4()?;
        if c != this.c_in {
            candle_core::bail!(
                "conv: input has {c} channels, the kernel expects {}",
                this.c_in
            );
        }
        let x = contiguous_f32(s, l, "conv: input")?;
        let (ho, wo) = this.out_hw(h, w);
        let out = this.forward_images(x, (b, h, w), self.relu);
        Ok((CpuStorage::F32(out), Shape::from((b, this.c_out, ho, wo))))
    }
}

#[cfg(test)]
mod tests {
    use crate::test_util::{bits, randn, R};
    use candle_core::{Device, Tensor};
    use kernels::conv::{grad, Geometry};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn im2col_conv_matches_candle_forward_and_gradients() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let x = candle_core::Var::from_tensor(&Tensor::from_vec(
            randn(&mut rng, 2 * 3 * 13 * 13, 1.0),
            (2, 3, 13, 13),
            &Device::Cpu,
        )?)?;
        for (k, stride, pad) in [
            (3, 1, 1),
            (3, 2, 1),
            (3, 2, 0),
            (1, 2, 0),
            (7, 4, 3),
            (5, 3, 2),
        ] {
            // Output channels on both sides of `INPUT_GRAD_MAX_C_OUT`.
            let co = if k == 3 { 4 } else { 20 };
            let w = candle_core::Var::from_tensor(&Tensor::from_vec(
                randn(&mut rng, co * 3 * k * k, 0.5),
                (co, 3, k, k),
                &Device::Cpu,
            )?)?;
            let theirs = x.as_tensor().conv2d(w.as_tensor(), pad, stride, 1, 1)?;
            let gt = theirs.sqr()?.sum_all()?.backward()?;
            // The graph of im2col + matmul, and the one-op training convolution.
            for one_op in [false, true] {
                let ours = if one_op {
                    let x_cbhw = x.as_tensor().transpose(0, 1)?;
                    super::conv2d_channels_first(&x_cbhw, w.as_tensor(), stride, pad)?
                        .transpose(0, 1)?
                } else {
                    super::conv2d(x.as_tensor(), w.as_tensor(), stride, pad)?
                };
                assert_eq!(ours.dims(), theirs.dims());
                let d = (&ours - &theirs)?.abs()?.max_all()?.to_scalar::<f32>()?;
                assert!(
                    d < 1e-4,
                    "forward differs by {d} (k {k}, stride {stride}, pad {pad}, one op {one_op})"
                );
                let go = ours.sqr()?.sum_all()?.backward()?;
                for v in [&x, &w] {
                    let a = go.get(v.as_tensor()).unwrap();
                    let b = gt.get(v.as_tensor()).unwrap();
                    let d = (a - b)?.abs()?.max_all()?.to_scalar::<f32>()?;
                    assert!(
                        d < 2e-3,
                        "gradient differs by {d} (k {k}, stride {stride}, pad {pad}, one op {one_op})"
                    );
                }
            }
        }
        Ok(())
    }

    /// The training convolution's input gradient: col2im of Wᵀ·dy (within rounding), and
    /// the same bits on one thread and on two.
    #[test]
    fn input_gradient_is_col2im_of_the_column_gradient_on_any_thread_count() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(28);
        for (b, c, h, co, k, stride) in [
            (4, 8, 32, 16, 3, 1),
            (3, 5, 17, 6, 3, 2),
            (2, 3, 9, 4, 1, 2),
        ] {
            let g = Geometry {
                b,
                c,
                h,
                w: h,
                k,
                stride,
                pad: k / 2,
                channels_first: true,
            };
            let wt = Tensor::from_vec(
                randn(&mut rng, g.rows() * co, 1.0),
                (g.rows(), co),
                &Device::Cpu,
            )?;
            let dy = Tensor::from_vec(
                randn(&mut rng, co * g.cols(), 1.0),
                (co, g.cols()),
                &Device::Cpu,
            )?;
            let run = |threads| {
                crate::test_util::on_threads(threads, || {
                    wt.apply_op2_no_bwd(&dy, &super::InputGrad(g))
                })
            };
            let (one, two) = (run(1)?, run(2)?);
            assert!(bits(&one)? == bits(&two)?, "b {b}, c {c}, k {k}/{stride}");
            // The reference: the whole column gradient, col2im'd.
            let want = wt.matmul(&dy)?.apply_op1_no_bwd(&super::Col2Im(g))?;
            assert_eq!(one.dims(), want.dims());
            let d = (&one - &want)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(d < 1e-4, "b {b}, c {c}, k {k}/{stride}: {d}");
        }
        Ok(())
    }

    /// The input gradient of a stride-1, "same"-padded layer as a convolution of the output
    /// gradient equals col2im of the column gradient (to rounding), non-square maps and both
    /// kernel sizes, and gives the same bits on one thread and two.
    #[test]
    fn input_gradient_as_a_convolution_matches_col2im() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(29);
        for (b, c, h, w, co, k) in [
            (3, 5, 9, 11, 7, 3),
            (2, 4, 8, 8, 3, 5),
            (1, 16, 12, 8, 24, 3),
        ] {
            let g = Geometry {
                b,
                c,
                h,
                w,
                k,
                stride: 1,
                pad: k / 2,
                channels_first: true,
            };
            assert!(grad::input_grad_as_conv(&g));
            let wt = Tensor::from_vec(
                randn(&mut rng, co * c * k * k, 1.0),
                (co, c, k, k),
                &Device::Cpu,
            )?;
            let dy = Tensor::from_vec(
                randn(&mut rng, co * g.cols(), 1.0),
                (co, g.cols()),
                &Device::Cpu,
            )?;
            let run = |threads| {
                crate::test_util::on_threads(threads, || super::input_grad_conv(g, &wt, &dy, co))
            };
            let (one, two) = (run(1)?, run(2)?);
            assert!(bits(&one)? == bits(&two)?, "{g:?}");
            let cols = wt.reshape((co, g.rows()))?.t()?.contiguous()?.matmul(&dy)?;
            let want = cols.apply_op1_no_bwd(&super::Col2Im(g))?;
            assert_eq!(one.dims(), want.dims());
            let d = (&one - &want)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(d < 1e-4, "{g:?}: {d}");
        }
        // Strided layers and 4 × 4 maps keep the column path.
        let g = Geometry {
            b: 2,
            c: 8,
            h: 4,
            w: 4,
            k: 3,
            stride: 1,
            pad: 1,
            channels_first: true,
        };
        assert!(!grad::input_grad_as_conv(&g));
        assert!(!grad::input_grad_as_conv(&Geometry {
            h: 16,
            w: 16,
            stride: 2,
            ..g
        }));
        Ok(())
    }

    /// col2im split by image (by channel, channels first) on two threads gives the bits of
    /// one thread, and it is the adjoint of im2col: ⟨im2col(x), c⟩ = ⟨x, col2im(c)⟩.
    #[test]
    fn split_col2im_equals_the_serial_one_and_is_im2cols_adjoint() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(26);
        for ((b, c, h, k, stride), channels_first) in
            [(4, 8, 32, 3, 1), (5, 3, 65, 3, 2), (3, 1, 128, 7, 4)]
                .into_iter()
                .flat_map(|s| [(s, false), (s, true)])
        {
            let g = Geometry {
                b,
                c,
                h,
                w: h,
                k,
                stride,
                pad: k / 2,
                channels_first,
            };
            assert!(g.rows() * g.cols() >= 1 << 17, "the split must be reached");
            let cols = Tensor::from_vec(
                randn(&mut rng, g.rows() * g.cols(), 1.0),
                (g.rows(), g.cols()),
                &Device::Cpu,
            )?;
            let run = |threads: usize| -> candle_core::Result<Vec<f32>> {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map_err(candle_core::Error::wrap)?
                    .install(|| {
                        cols.apply_op1_no_bwd(&super::Col2Im(g))?
                            .flatten_all()?
                            .to_vec1::<f32>()
                    })
            };
            let (one, two) = (run(1)?, run(2)?);
            assert!(
                one == two,
                "b {b}, c {c}, h {h}, k {k}/{stride}, channels first {channels_first}"
            );
            let x = randn(&mut rng, b * c * h * h, 1.0);
            let mut x_cols = vec![0f32; g.rows() * g.cols()];
            kernels::conv::im2col_par_into(&g, &x, &mut x_cols);
            let lhs: f64 = x_cols
                .iter()
                .zip(cols.flatten_all()?.to_vec1::<f32>()?)
                .map(|(&a, b)| a as f64 * b as f64)
                .sum();
            let rhs: f64 = x.iter().zip(&one).map(|(&a, &b)| a as f64 * b as f64).sum();
            assert!(
                (lhs - rhs).abs() < 1e-3 * lhs.abs().max(1.0),
                "{lhs} vs {rhs}"
            );
        }
        Ok(())
    }

    #[test]
    fn inference_conv_matches_candle_conv2d() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        // (batch, c_in, h, w, c_out, k, stride)
        for &(b, c, h, w, co, k, stride) in &[
            (2, 3, 9, 11, 5, 3, 1),
            (1, 4, 8, 8, 6, 3, 2),
            (3, 2, 16, 12, 4, 1, 2),
            (1, 1, 32, 32, 8, 7, 4),
            // Large enough for the split im2col, with an odd channel count.
            (1, 7, 64, 64, 3, 3, 1),
            // Large enough to split by output rows (an odd number of them), and by weights.
            (1, 12, 45, 45, 24, 3, 1),
            (1, 64, 8, 8, 128, 3, 1),
        ] {
            let pad = k / 2;
            let x = Tensor::from_vec(
                randn(&mut rng, b * c * h * w, 1.0),
                (b, c, h, w),
                &Device::Cpu,
            )?;
            let wv = randn(&mut rng, co * c * k * k, 0.5);
            let bias = randn(&mut rng, co, 0.5);
            let conv =
                kernels::InferConv::new(wv.clone(), Some(bias.clone()), (co, c, k), stride, pad);
            let got = super::infer(&conv, &x, false)?;
            // Every split gives the same bits as one thread.
            let serial = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()?
                .install(|| super::infer(&conv, &x, false))?;
            assert!(bits(&got)? == bits(&serial)?, "split conv {b}×{c}×{h}×{w}");
            let fused = super::infer(&conv, &x, true)?;
            assert!(
                bits(&fused)? == bits(&got.relu()?)?,
                "conv + relu {b}×{c}×{h}×{w}"
            );
            let wt = Tensor::from_vec(wv, (co, c, k, k), &Device::Cpu)?;
            let bt = Tensor::from_vec(bias, co, &Device::Cpu)?.reshape((1, co, 1, 1))?;
            let want = x.conv2d(&wt, pad, stride, 1, 1)?.broadcast_add(&bt)?;
            assert_eq!(got.dims(), want.dims());
            let diff = (got - want)?
                .abs()?
                .flatten_all()?
                .max(0)?
                .to_scalar::<f32>()?;
            assert!(
                diff < 1e-4,
                "conv {b}×{c}×{h}×{w} k{k}/{stride}: max diff {diff}"
            );
        }
        // A channel mismatch is an error, not a panic.
        let conv = kernels::InferConv::new(vec![0.0; 9], None, (1, 1, 3), 1, 1);
        let x = Tensor::zeros((1, 2, 4, 4), candle_core::DType::F32, &Device::Cpu)?;
        assert!(super::infer(&conv, &x, false).is_err());
        Ok(())
    }
}
