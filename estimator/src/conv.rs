//! A convolution for training: im2col (a candle custom op whose backward is col2im) followed
//! by one 2-D matmul. candle 0.11's own CPU conv2d backward uses a naive transposed
//! convolution for the input gradient and a batch-as-channels convolution for the weight
//! gradient, which made a training step of the small ResNet ~10× slower than forward; here
//! both gradients are gemms plus a scatter-add.
//!
//! Shapes: `x [B, C, H, W]`, `w [C_out, C, k, k]` → `[B, C_out, H_o, W_o]`, with
//! `H_o = (H + 2·pad − k)/stride + 1`. The column matrix is `[C·k·k, B·H_o·W_o]`.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

#[derive(Debug, Clone, Copy)]
struct Geometry {
    b: usize,
    c: usize,
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    pad: usize,
}

impl Geometry {
    fn out_hw(&self) -> (usize, usize) {
        (
            (self.h + 2 * self.pad - self.k) / self.stride + 1,
            (self.w + 2 * self.pad - self.k) / self.stride + 1,
        )
    }
    fn rows(&self) -> usize {
        self.c * self.k * self.k
    }
    fn cols(&self) -> usize {
        let (ho, wo) = self.out_hw();
        self.b * ho * wo
    }

    /// Visit every (column-matrix index, image index) pair that is inside the image.
    #[inline]
    fn for_each(&self, mut f: impl FnMut(usize, usize)) {
        let (ho, wo) = self.out_hw();
        let l = ho * wo;
        let ncols = self.b * l;
        for ci in 0..self.c {
            for ky in 0..self.k {
                for kx in 0..self.k {
                    let row = (ci * self.k + ky) * self.k + kx;
                    for b in 0..self.b {
                        let img = (b * self.c + ci) * self.h * self.w;
                        for oy in 0..ho {
                            let iy = (oy * self.stride + ky) as isize - self.pad as isize;
                            if iy < 0 || iy >= self.h as isize {
                                continue;
                            }
                            let src_row = img + iy as usize * self.w;
                            let dst_row = row * ncols + b * l + oy * wo;
                            for ox in 0..wo {
                                let ix = (ox * self.stride + kx) as isize - self.pad as isize;
                                if ix >= 0 && ix < self.w as isize {
                                    f(dst_row + ox, src_row + ix as usize);
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

fn slice<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("im2col: input must be contiguous"),
    }
}

struct Im2Col(Geometry);

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "tactile-im2col"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = self.0;
        let x = slice(s, l)?;
        let mut out = vec![0f32; g.rows() * g.cols()];
        g.for_each(|d, s| out[d] = x[s]);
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
        let cols = slice(s, l)?;
        let mut out = vec![0f32; g.b * g.c * g.h * g.w];
        g.for_each(|d, s| out[s] += cols[d]);
        Ok((CpuStorage::F32(out), Shape::from((g.b, g.c, g.h, g.w))))
    }
}

/// `x [B,C,H,W]` ∗ `w [C_out,C,k,k]` (square kernel, zero padding) → `[B,C_out,H_o,W_o]`.
pub fn conv2d(x: &Tensor, w: &Tensor, stride: usize, pad: usize) -> Result<Tensor> {
    let (b, c, h, wd) = x.dims4()?;
    let (co, ci, k, k2) = w.dims4()?;
    if ci != c || k != k2 {
        candle_core::bail!(
            "conv2d: input {:?} does not fit kernel {:?}",
            x.dims(),
            w.dims()
        );
    }
    let g = Geometry {
        b,
        c,
        h,
        w: wd,
        k,
        stride,
        pad,
    };
    let (ho, wo) = g.out_hw();
    let cols = x.contiguous()?.apply_op1(Im2Col(g))?;
    let out = w.reshape((co, g.rows()))?.matmul(&cols)?;
    out.reshape((co, b, ho, wo))?.transpose(0, 1)
}
