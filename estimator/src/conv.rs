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

    /// For output column index `ox` in `0..wo`, the range where the input column
    /// `ox·stride + kx − pad` lies inside `0..w`.
    #[inline]
    fn valid_ox(&self, kx: usize, wo: usize) -> (usize, usize) {
        let lo = if kx >= self.pad {
            0
        } else {
            (self.pad - kx).div_ceil(self.stride)
        };
        let hi = if self.w + self.pad <= kx {
            0
        } else {
            ((self.w - 1 + self.pad - kx) / self.stride + 1).min(wo)
        };
        (lo, hi.max(lo))
    }

    /// Walk the column matrix row by row; for every (row, image, output row) inside the
    /// image call `f(dst_offset, src_offset, ox_lo, ox_hi)`: destination entries
    /// `dst_offset + ox` map to source entries `src_offset + ox·stride` for ox in lo..hi
    /// (`src_offset` may be "negative" by up to `pad`, so it is returned as `isize`).
    #[inline]
    fn for_each_run(&self, mut f: impl FnMut(usize, isize, usize, usize)) {
        let (ho, wo) = self.out_hw();
        let l = ho * wo;
        let ncols = self.b * l;
        for ci in 0..self.c {
            for ky in 0..self.k {
                for kx in 0..self.k {
                    let row = (ci * self.k + ky) * self.k + kx;
                    let (lo, hi) = self.valid_ox(kx, wo);
                    if lo >= hi {
                        continue;
                    }
                    for b in 0..self.b {
                        let img = (b * self.c + ci) * self.h * self.w;
                        for oy in 0..ho {
                            let iy = (oy * self.stride + ky) as isize - self.pad as isize;
                            if iy < 0 || iy >= self.h as isize {
                                continue;
                            }
                            let src = img as isize + iy * self.w as isize + kx as isize
                                - self.pad as isize;
                            f(row * ncols + b * l + oy * wo, src, lo, hi);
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
        let st = g.stride;
        g.for_each_run(|d, s, lo, hi| {
            let s0 = (s + (lo * st) as isize) as usize;
            let dst = &mut out[d + lo..d + hi];
            if st == 1 {
                dst.copy_from_slice(&x[s0..s0 + (hi - lo)]);
            } else {
                for (o, v) in dst.iter_mut().zip(x[s0..].iter().step_by(st)) {
                    *o = *v;
                }
            }
        });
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
        let st = g.stride;
        g.for_each_run(|d, s, lo, hi| {
            let s0 = (s + (lo * st) as isize) as usize;
            let src = &cols[d + lo..d + hi];
            if st == 1 {
                for (o, v) in out[s0..s0 + (hi - lo)].iter_mut().zip(src) {
                    *o += *v;
                }
            } else {
                for (o, v) in out[s0..].iter_mut().step_by(st).zip(src) {
                    *o += *v;
                }
            }
        });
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
