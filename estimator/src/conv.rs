//! Convolutions as gemms. For training, `conv2d_channels_first`: one candle custom op whose
//! forward multiplies the weights by the column matrix of its input without writing that
//! matrix (`ConvCols`: the gemm reads it from a padded, phase-split copy of the input), and
//! whose backward reads the same copy for the weight gradient (`WeightGrad`) and scatters the
//! input gradient. candle 0.11's own CPU conv2d backward uses a naive transposed convolution for
//! the input gradient and a batch-as-channels convolution for the weight gradient, which made
//! a training step of the small ResNet ~10× slower than forward; here both gradients are
//! gemms plus a scatter-add. For inference, [`InferConv`]: the same column-free gemm per
//! image, bias and ReLU in the same pass.
//!
//! Shapes: `x [B, C, H, W]`, `w [C_out, C, k, k]` → `[B, C_out, H_o, W_o]`, with
//! `H_o = (H + 2·pad − k)/stride + 1`. The column matrix is `[C·k·k, B·H_o·W_o]`. Training
//! keeps `[C, B, H, W]` in and out (the column matrix is the same, read from the other
//! layout). `conv2d` (im2col, then candle's matmul, through candle's graph) is the reference
//! the tests hold the others to.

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
    /// Whether the input is laid out `[C, B, H, W]` (the training layout) rather than
    /// `[B, C, H, W]`. The column matrix is the same either way.
    channels_first: bool,
}

impl Geometry {
    /// The geometry of `x [B, C, H, W]` ∗ `w [C_out, C, k, k]`; an error when they do not fit.
    fn of(x: &Tensor, w: &Tensor, stride: usize, pad: usize) -> Result<Self> {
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

    /// [`Self::of`] for `x [C, B, H, W]`, channels first.
    fn of_channels_first(x: &Tensor, w: &Tensor, stride: usize, pad: usize) -> Result<Self> {
        let (c, b, h, wd) = x.dims4()?;
        let g = Self::of(&x.reshape((b, c, h, wd))?, w, stride, pad)?;
        Ok(Geometry {
            channels_first: true,
            ..g
        })
    }

    /// Where the plane of image `b`, input channel `ci` starts in the input.
    #[inline]
    fn plane(&self, b: usize, ci: usize) -> usize {
        let i = if self.channels_first {
            ci * self.b + b
        } else {
            b * self.c + ci
        };
        i * self.h * self.w
    }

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
    /// image call `f(row, col, src_offset, ox_lo, ox_hi)`: the entries `col + ox` of column
    /// matrix row `row` map to input entries `src_offset + ox·stride` for ox in lo..hi
    /// (`src_offset` may be "negative" by up to `pad`, so it is returned as `isize`). Only
    /// the input channels `chans` (their rows of the column matrix are
    /// `chans.start·k²..chans.end·k²`), the output rows `oys` and the images `imgs`; `col`
    /// counts the columns of that window, `B·|oys|·W_o` of them (image `b`'s start at
    /// `b·|oys|·W_o`).
    #[inline(always)]
    fn runs(
        &self,
        chans: std::ops::Range<usize>,
        oys: std::ops::Range<usize>,
        imgs: std::ops::Range<usize>,
        mut f: impl FnMut(usize, usize, isize, usize, usize),
    ) {
        let (_, wo) = self.out_hw();
        let l = oys.len() * wo;
        for ci in chans {
            for ky in 0..self.k {
                for kx in 0..self.k {
                    let row = (ci * self.k + ky) * self.k + kx;
                    let (lo, hi) = self.valid_ox(kx, wo);
                    if lo >= hi {
                        continue;
                    }
                    for b in imgs.clone() {
                        let img = self.plane(b, ci);
                        for oy in oys.clone() {
                            let iy = (oy * self.stride + ky) as isize - self.pad as isize;
                            if iy < 0 || iy >= self.h as isize {
                                continue;
                            }
                            let src = img as isize + iy * self.w as isize + kx as isize
                                - self.pad as isize;
                            f(row, b * l + (oy - oys.start) * wo, src, lo, hi);
                        }
                    }
                }
            }
        }
    }
}

/// The f32 values of a custom op's contiguous argument; `what` names it in the error
/// ("im2col: input").
pub(crate) fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("{what} must be contiguous"),
    }
}

/// `x [B, C, P]` (P values per image and channel: a plane, or 1) rearranged channels first,
/// `[C, B, P]`: the training layout.
pub(crate) fn to_channels_first(x: &[f32], b: usize, c: usize, plane: usize) -> Vec<f32> {
    let mut t = vec![0f32; x.len()];
    for (i, src) in x.chunks_exact(plane).enumerate() {
        let (bi, ci) = (i / c, i % c);
        let dst = (ci * b + bi) * plane;
        t[dst..dst + plane].copy_from_slice(src);
    }
    t
}

/// `src [rows, cols]` (row-major) transposed, `[cols, rows]`.
pub(crate) fn transpose(src: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    transpose_cols(src, rows, cols, cols)
}

/// The first `cols` columns of `src [rows, ld]` (row-major, `ld ≥ cols`) transposed,
/// `[cols, rows]`, in 16 × 16 tiles through a local buffer, so that every cache line of a
/// tile, read or written, is touched once: with power-of-two strides (a 4608 × 512 weight
/// gradient's rows are 2 KiB apart, its columns 18 KiB) the lines of a tile fall in one or
/// two L1 sets, and a walk that came back to them found them evicted (4608 × 512: 8.6 ms
/// element by element, 5.8 ms in 32 × 32 tiles, one thread, AVX2 EPYC). Bands of 16
/// output rows run in parallel on the rayon pool for large matrices.
fn transpose_cols(src: &[f32], rows: usize, ld: usize, cols: usize) -> Vec<f32> {
    const T: usize = 16;
    let mut dst = vec![0f32; rows * cols];
    if rows == 0 || cols == 0 {
        return dst;
    }
    let band = |(b, out): (usize, &mut [f32])| {
        let c0 = b * T;
        let cw = out.len() / rows;
        let mut tile = [[0f32; T]; T];
        for r0 in (0..rows).step_by(T) {
            let rh = T.min(rows - r0);
            for (r, t) in tile.iter_mut().enumerate().take(rh) {
                let at = (r0 + r) * ld + c0;
                t[..cw].copy_from_slice(&src[at..at + cw]);
            }
            for (c, d) in out.chunks_exact_mut(rows).enumerate() {
                for (r, d) in d[r0..r0 + rh].iter_mut().enumerate() {
                    *d = tile[r][c];
                }
            }
        }
    };
    use rayon::prelude::*;
    if rows * cols >= 1 << 16 {
        dst.par_chunks_mut(T * rows).enumerate().for_each(band);
    } else {
        dst.chunks_mut(T * rows).enumerate().for_each(band);
    }
    dst
}

/// `t [R, C]` transposed, `[C, R]`, contiguous, without a gradient: by tiles
/// ([`transpose`]), where candle's strided copy of `.t()` walks the source a column at a
/// time.
pub(crate) fn transposed(t: &Tensor) -> Result<Tensor> {
    t.contiguous()?.apply_op1_no_bwd(&Transposed)
}

/// A contiguous matrix `[R, C]` → its transpose `[C, R]`, contiguous ([`transpose`]).
struct Transposed;

impl CustomOp1 for Transposed {
    fn name(&self) -> &'static str {
        "tactile-transpose"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (rows, cols) = l.shape().dims2()?;
        let src = contiguous_f32(s, l, "transpose: input")?;
        Ok((
            CpuStorage::F32(transpose(src, rows, cols)),
            Shape::from((cols, rows)),
        ))
    }
}

/// `out[start + i·stride] += src[i]` for every i: one run of col2im's scatter-add.
#[inline(always)]
fn add_run(out: &mut [f32], start: usize, stride: usize, src: &[f32]) {
    if stride == 1 {
        for (o, v) in out[start..start + src.len()].iter_mut().zip(src) {
            *o += *v;
        }
    } else {
        for (o, v) in out[start..].iter_mut().step_by(stride).zip(src) {
            *o += *v;
        }
    }
}

/// The column matrix `[C·k·k, B·H_o·W_o]` of `x` (zero where the kernel overhangs).
#[cfg(test)]
fn im2col(g: &Geometry, x: &[f32]) -> Vec<f32> {
    let mut out = vec![0f32; g.rows() * g.cols()];
    im2col_into(g, x, 0..g.c, 0..g.out_hw().0, &mut out);
    out
}

/// [`im2col`] into a zeroed `out`, split by input channel between two tasks on the rayon
/// pool when the column matrix is large (the paper-width network's reach 2.4 MB): the same
/// values.
fn im2col_par_into(g: &Geometry, x: &[f32], out: &mut [f32]) {
    let ho = g.out_hw().0;
    if g.rows() * g.cols() < 1 << 17 || g.c < 2 || rayon::current_num_threads() < 2 {
        return im2col_into(g, x, 0..g.c, 0..ho, out);
    }
    let c1 = g.c / 2;
    let (o1, o2) = out.split_at_mut(c1 * g.k * g.k * g.cols());
    rayon::join(
        || im2col_into(g, x, 0..c1, 0..ho, o1),
        || im2col_into(g, x, c1..g.c, 0..ho, o2),
    );
}

/// A thread's reusable buffer of floats.
type Scratch = std::thread::LocalKey<std::cell::RefCell<Vec<f32>>>;

/// Run `f` on `n` floats of this thread's buffer `key`, reused from call to call: a fresh
/// allocation (up to 1.2 MB for a column matrix) comes from `mmap`, and its pages fault in
/// on every call. Zeroed when `zeroed`; otherwise it holds whatever the last call left, for
/// an `f` that writes all of it.
fn with_buffer<T>(
    key: &'static Scratch,
    n: usize,
    zeroed: bool,
    f: impl FnOnce(&mut [f32]) -> T,
) -> T {
    let mut buf = key.with(|s| std::mem::take(&mut *s.borrow_mut()));
    if zeroed {
        buf.clear();
    } else {
        buf.truncate(n);
    }
    buf.resize(n, 0.0);
    let out = f(&mut buf);
    key.with(|s| *s.borrow_mut() = buf);
    out
}

/// [`with_buffer`] on this thread's first buffer (the phase split of a convolution's
/// input, every value finite).
fn with_scratch<T>(n: usize, zeroed: bool, f: impl FnOnce(&mut [f32]) -> T) -> T {
    thread_local! {
        static SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    with_buffer(&SCRATCH, n, zeroed, f)
}

/// [`with_buffer`] on this thread's second buffer, not zeroed: the wide output of a
/// [`WideGemm`], written whole before it is read, while the first holds its input.
fn with_wide_scratch<T>(n: usize, f: impl FnOnce(&mut [f32]) -> T) -> T {
    thread_local! {
        static WIDE: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    with_buffer(&WIDE, n, false, f)
}

/// Whether `g` is a 1×1 convolution with a stride above 1 and no padding (a downsample),
/// whose column matrix [`conv_product`] gathers ([`subsample_into`]).
fn strided_1x1(g: &Geometry) -> bool {
    g.k == 1 && g.pad == 0 && g.stride > 1
}

/// The product of the weights `a` (`m` rows of `C·k·k`, `pre`: packed ahead, as rows
/// `row0..` of a [`PackedRows`]) with the column matrix of output rows `oys` of `x`
/// (geometry `g`) into `out [m, B·|oys|·W_o]`; `split`: a large product may run as two
/// tasks. The column matrix is read from the input's phase split ([`ConvCols`]), except
/// for a strided 1×1 convolution, which reads one pixel in `stride²`: its column matrix is
/// those pixels, gathered first, rather than all the phases of which it would read one:
/// the default network's three downsamples at batch 1 took 8.4, 6.0 and 4.7 µs through
/// the phases (4.0 for the 8 × 8 one through [`WideGemm`]) and 3.8, 2.9 and 2.5 µs
/// gathered; at 13 copies 140, 136 and 47 → 68, 59 and 24 µs (one thread, AVX2 EPYC). The
/// same chains, so the same bits, either way (tested).
#[allow(clippy::too_many_arguments)]
fn conv_product(
    arch: pulp::Arch,
    g: Geometry,
    x: &[f32],
    oys: std::ops::Range<usize>,
    (a, pre): (&[f32], Option<(&PackedRows, usize)>),
    out: &mut [f32],
    m: usize,
    split: bool,
) {
    if !strided_1x1(&g) {
        return ConvCols::with(g, x, oys, |cols| {
            sgemm_cols(arch, a, pre, cols, out, m, split)
        });
    }
    let n = g.b * oys.len() * g.out_hw().1;
    if n == 0 {
        // No output (an empty batch or no rows): nothing to gather.
        return;
    }
    with_scratch(g.c * n, false, |cols| {
        subsample_into(&g, x, oys, cols);
        let b = Rhs::Matrix { b: cols, ldb: n };
        sgemm_on(arch, a, pre, b, out, m, g.c, n, split)
    })
}

/// The column matrix `[C, B·|oys|·W_o]` of a 1×1 convolution without padding (geometry
/// `g`, any stride) for the output rows `oys`: row `c` holds pixel `(oy·stride,
/// ox·stride)` of each image's plane `c`, images in order, into `out`.
fn subsample_into(g: &Geometry, x: &[f32], oys: std::ops::Range<usize>, out: &mut [f32]) {
    debug_assert!(g.k == 1 && g.pad == 0);
    let (st, wo) = (g.stride, g.out_hw().1);
    let per_img = oys.len() * wo;
    for (ci, row) in out.chunks_exact_mut(g.b * per_img).take(g.c).enumerate() {
        for (b, img) in row.chunks_exact_mut(per_img).enumerate() {
            let plane = &x[g.plane(b, ci)..][..g.h * g.w];
            for (oy, d) in oys.clone().zip(img.chunks_exact_mut(wo)) {
                every_step(st, d, &plane[oy * st * g.w..]);
            }
        }
    }
}

/// The rows of input channels `chans` of the column matrix of output rows `oys` into `out`
/// (which starts at the first of those rows).
fn im2col_into(
    g: &Geometry,
    x: &[f32],
    chans: std::ops::Range<usize>,
    oys: std::ops::Range<usize>,
    out: &mut [f32],
) {
    let st = g.stride;
    let (row0, ncols) = (chans.start * g.k * g.k, g.b * oys.len() * g.out_hw().1);
    g.runs(chans, oys, 0..g.b, |row, col, s, lo, hi| {
        let s0 = (s + (lo * st) as isize) as usize;
        let d = (row - row0) * ncols + col;
        let dst = &mut out[d + lo..d + hi];
        if st == 1 {
            dst.copy_from_slice(&x[s0..s0 + (hi - lo)]);
        } else {
            for (o, v) in dst.iter_mut().zip(x[s0..].iter().step_by(st)) {
                *o = *v;
            }
        }
    });
}

struct Im2Col(Geometry);

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "tactile-im2col"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = self.0;
        let mut out = vec![0f32; g.rows() * g.cols()];
        im2col_par_into(&g, contiguous_f32(s, l, "im2col: input")?, &mut out);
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
        let plane = g.h * g.w;
        let mut out = vec![0f32; g.b * g.c * plane];
        let (st, ho, ncols) = (g.stride, g.out_hw().0, g.cols());
        // The images `imgs` and the channels `chans` into `out`, which starts at plane
        // `start` of the output. Each element sums its kernel taps in the same order however
        // the work is split, so the values do not depend on the thread count.
        let scatter = |imgs: std::ops::Range<usize>,
                       chans: std::ops::Range<usize>,
                       start: usize,
                       out: &mut [f32]| {
            let base = start * plane;
            // Inside pulp's dispatch, so the adds are compiled for the CPU's vectors.
            crate::simd::arch().dispatch(
                #[inline(always)]
                || {
                    g.runs(chans, 0..ho, imgs, |row, col, s, lo, hi| {
                        let d = row * ncols + col;
                        let s0 = (s + (lo * st) as isize) as usize - base;
                        add_run(out, s0, st, &cols[d + lo..d + hi]);
                    })
                },
            )
        };
        let large = cols.len() >= 1 << 17 && rayon::current_num_threads() >= 2;
        if g.channels_first && g.c >= 2 && large {
            // Halves of the channels, each a contiguous block of planes.
            let c1 = g.c / 2;
            let (o1, o2) = out.split_at_mut(c1 * g.b * plane);
            rayon::join(
                || scatter(0..g.b, 0..c1, 0, o1),
                || scatter(0..g.b, c1..g.c, c1 * g.b, o2),
            );
        } else if !g.channels_first && g.b >= 2 && large {
            // Halves of the images.
            let b1 = g.b / 2;
            let (o1, o2) = out.split_at_mut(b1 * g.c * plane);
            rayon::join(
                || scatter(0..b1, 0..g.c, 0, o1),
                || scatter(b1..g.b, 0..g.c, b1 * g.c, o2),
            );
        } else {
            scatter(0..g.b, 0..g.c, 0, &mut out);
        }
        let shape = if g.channels_first {
            (g.c, g.b, g.h, g.w)
        } else {
            (g.b, g.c, g.h, g.w)
        };
        Ok((CpuStorage::F32(out), Shape::from(shape)))
    }
}

/// `x [B,C,H,W]` ∗ `w [C_out,C,k,k]` (square kernel, zero padding) → `[B,C_out,H_o,W_o]`.
pub fn conv2d(x: &Tensor, w: &Tensor, stride: usize, pad: usize) -> Result<Tensor> {
    let g = Geometry::of(x, w, stride, pad)?;
    let (co, b) = (w.dim(0)?, g.b);
    let (ho, wo) = g.out_hw();
    let cols = x.contiguous()?.apply_op1(Im2Col(g))?;
    let out = w.reshape((co, g.rows()))?.matmul(&cols)?;
    out.reshape((co, b, ho, wo))?.transpose(0, 1)
}

/// [`conv2d`] for eval mode: the training convolution's column-free product
/// ([`ConvCols`], [`sgemm`]'s kernel) on `[B, C, H, W]`, instead of im2col and candle's
/// matmul, whose summation order depends on the CPU. Gradients flow as in training.
pub(crate) fn conv2d_eval(x: &Tensor, w: &Tensor, stride: usize, pad: usize) -> Result<Tensor> {
    let g = Geometry::of(x, w, stride, pad)?;
    x.contiguous()?
        .apply_op2(&w.contiguous()?, ConvTrain(g))?
        .transpose(0, 1)
}

/// (a `[M, K]`, b `[K, N]`) → a·b ([`sgemm`]), both contiguous; no gradient.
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
        sgemm(a, b, &mut out, m, k, n);
        Ok((CpuStorage::F32(out), Shape::from((m, n))))
    }
}

/// `a [M, K] · b [K, N]` with [`sgemm`], no gradient (the backward passes' products).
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
    let g = Geometry::of_channels_first(x, w, stride, pad)?;
    x.contiguous()?.apply_op2(&w.contiguous()?, ConvTrain(g))
}

/// (x, w) → `[C_out, B, H_o, W_o]`; the gradient goes to x and w. The forward and the weight
/// gradient ([`WeightGrad`]) read the column matrix from x as they go ([`ConvCols`]): it is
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
        let mut out = vec![0f32; co * g.cols()];
        let arch = crate::simd::arch();
        conv_product(arch, g, x, 0..ho, (w, None), &mut out, co, true);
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
            Some(if input_grad_as_conv(&g) {
                input_grad_conv(g, w, &dy, co)?
            } else {
                // Wᵀ (2.4 M values for the paper width's last stage).
                let wt = transposed(&w.reshape((co, g.rows()))?)?;
                if co <= INPUT_GRAD_MAX_C_OUT && g.channels_first {
                    wt.apply_op2_no_bwd(&dy, &InputGrad(g))?
                } else {
                    matmul_no_bwd(&wt, &dy)?.apply_op1_no_bwd(&Col2Im(g))?
                }
            })
        };
        Ok((dx, Some(dw)))
    }
}

/// Whether the input gradient of a training convolution (geometry `g`) is computed as a
/// convolution of its output gradient ([`input_grad_conv`]): a stride-1, "same"-padded
/// layer on maps of at least 8 × 8 pixels. There the column gradient `Wᵀ·dy` is `C·k²` rows
/// of `B·H·W` columns, a short product (`C_out` deep) written whole and read back by col2im
/// (72 MiB for the paper-width network's first stage at batch 32), or, for narrow layers,
/// [`InputGrad`]'s per-channel products only `k²` rows tall. Measured at batch 32 (two
/// threads, AVX2): the default network's 8-, 16- and 32-channel layers 2–3× faster, the
/// paper width's 64 and 128 channels 1.5–2×, 256 channels on 8 × 8 the same; on 4 × 4 maps
/// the column path stays faster.
fn input_grad_as_conv(g: &Geometry) -> bool {
    g.channels_first && g.stride == 1 && 2 * g.pad + 1 == g.k && g.h >= 8 && g.w >= 8
}

/// `dx [C, B, H, W]` of a stride-1, "same"-padded training convolution (`w [C_out, C, k, k]`,
/// `dy [C_out, B·H·W]`) as the forward convolution of `dy` with the kernel flipped and its
/// channels swapped, `w'[c, o, ky, kx] = w[o, c, k−1−ky, k−1−kx]`: the same column-matrix
/// product as the forward pass ([`ConvCols`], nothing written whole). Each element of dx is
/// one fused multiply-add chain over (o, ky, kx), so its bits differ from the col2im path's
/// (a chain over o per tap, the taps then added) by rounding only.
fn input_grad_conv(g: Geometry, w: &Tensor, dy: &Tensor, co: usize) -> Result<Tensor> {
    let (c, k) = (g.c, g.k);
    let w = w.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
    let mut wf = vec![0f32; c * co * k * k];
    for o in 0..co {
        for ci in 0..c {
            for ky in 0..k {
                for kx in 0..k {
                    wf[((ci * co + o) * k + ky) * k + kx] =
                        w[((o * c + ci) * k + (k - 1 - ky)) * k + (k - 1 - kx)];
                }
            }
        }
    }
    let wf = Tensor::from_vec(wf, (c, co, k, k), dy.device())?;
    let dy = dy.reshape((co, g.b, g.h, g.w))?;
    let gd = Geometry::of_channels_first(&dy, &wf, 1, g.pad)?;
    dy.apply_op2_no_bwd(&wf, &ConvTrain(gd))
}

/// (`Wᵀ [C·k², C_out]`, `dy [C_out, B·H_o·W_o]`) → `dx [C, B, H, W]`: the training
/// convolution's input gradient, col2im of `Wᵀ·dy`, channels first, without that column
/// matrix ever whole. For each input channel and image, its k² rows over that image's
/// columns go into a small block reused from call to call (one sgemm), which is scattered
/// into dx at once while it is in cache. Each element of dx sums its kernel taps in the same
/// order however the channels are split between threads.
struct InputGrad(Geometry);

/// Output channels up to which the input gradient is [`InputGrad`]'s blocks; above, the
/// column gradient is whole (one [`sgemm`], whose row blocks reuse each strip of `dy` better
/// once the products' inner dimension, `C_out`, is long) and col2im'd.
const INPUT_GRAD_MAX_C_OUT: usize = 32;

/// Columns (output pixels) per block of the input gradient, about: whole images.
const INPUT_GRAD_BLOCK_COLS: usize = 2048;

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
        use rayon::prelude::*;
        let g = self.0;
        if !g.channels_first {
            candle_core::bail!("conv input gradient: the training layout is channels first");
        }
        let wt = contiguous_f32(s1, l1, "conv input gradient: weight")?;
        let dy = contiguous_f32(s2, l2, "conv input gradient: output gradient")?;
        let (ho, wo) = g.out_hw();
        let (l, kk, plane, n) = (ho * wo, g.k * g.k, g.h * g.w, g.cols());
        let co = wt.len() / g.rows();
        if dy.len() != co * n {
            candle_core::bail!(
                "conv input gradient: {} values for {co} × {n} output gradients",
                dy.len()
            );
        }
        let st = g.stride;
        let arch = crate::simd::arch();
        // Images per block: about `INPUT_GRAD_BLOCK_COLS` columns (a block of k² × that
        // stays in cache), whole images.
        let per = (INPUT_GRAD_BLOCK_COLS / l.max(1)).clamp(1, g.b.max(1));
        // Channel `ci` (its planes `[B, H, W]`, `dxc`).
        let channel = |(ci, dxc): (usize, &mut [f32])| {
            // Where channel ci's planes start in dx, and its rows in the column matrix.
            let (base, row0) = (ci * g.b * plane, ci * kk);
            // Every value of the block is written by its sgemm before it is read.
            with_scratch(kk * per * l, false, |block| {
                for b0 in (0..g.b).step_by(per) {
                    let imgs = b0..(b0 + per).min(g.b);
                    let width = imgs.len() * l;
                    arch.dispatch(Sgemm {
                        a: &wt[row0 * co..(row0 + kk) * co],
                        pre: None,
                        b: Rhs::Matrix {
                            b: &dy[b0 * l..],
                            ldb: n,
                        },
                        out: OutRows::new(block, kk, width),
                        m: kk,
                        k: co,
                        n: width,
                    });
                    let block = &*block;
                    arch.dispatch(
                        #[inline(always)]
                        || {
                            g.runs(ci..ci + 1, 0..ho, imgs, |row, col, s, lo, hi| {
                                let d = (row - row0) * width + col - b0 * l;
                                let s0 = (s + (lo * st) as isize) as usize - base;
                                add_run(dxc, s0, st, &block[d + lo..d + hi]);
                            })
                        },
                    );
                }
            })
        };
        let mut dx = vec![0f32; g.c * g.b * plane];
        dx.par_chunks_mut(g.b * plane).enumerate().for_each(channel);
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

/// Pixels per block of [`WeightGrad`] for `co` output channels: about 256 KiB of `dyᵀ`
/// (1024 pixels up to 64 channels, 128 at 512), so the block stays in L2 while every row
/// block walks it. A fixed 1024 pixels overflowed L2 from 128 channels on and left the
/// paper-width network's stage-3 weight gradient at 75 GFLOP/s (97 with 256 pixels; two
/// threads, AVX2, batch 32).
fn weight_grad_block_pixels(co: usize) -> usize {
    const DYT_FLOATS: usize = 1 << 16;
    (DYT_FLOATS / co.max(1)).clamp(128, 1024)
}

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
        let block = weight_grad_block_pixels(co);
        let dw = weight_grad(crate::simd::arch(), g, x, dy, co, block, true);
        Ok((CpuStorage::F32(dw), Shape::from((co, g.rows()))))
    }
}

/// [`WeightGrad`] on `arch`, `block` pixels at a time; `split`: whether a large product may
/// run as two tasks.
fn weight_grad(
    arch: pulp::Arch,
    g: Geometry,
    x: &[f32],
    dy: &[f32],
    co: usize,
    block: usize,
    split: bool,
) -> Vec<f32> {
    let lanes = lanes(arch);
    let (m, n) = (g.rows(), g.cols());
    // dyᵀ, the output channels padded with zeros to whole vectors, in strips of two vectors
    // of channels (the last may be one), each strip `[N, width]` on its own: channels
    // `c0..c0 + width` at `dyt[c0·N..]`, pixel j's at `j·width` in it. A pass of the kernel
    // over one strip then reads it in order; as rows of all `cop` channels, a pixel's two
    // vectors were `4·cop` bytes from the next pixel's (2 KiB at 512 channels: two L1 sets).
    let cop = co.div_ceil(lanes) * lanes;
    let mut dyt = vec![0f32; n * cop];
    let mut c0 = 0;
    while c0 < cop {
        let width = (2 * lanes).min(cop - c0);
        let strip = &mut dyt[c0 * n..(c0 + width) * n];
        // In tiles of 256 pixels, so the rows being written stay in L1.
        for (t, tile) in strip.chunks_mut(256 * width).enumerate() {
            let j0 = t * 256;
            for (cc, row) in dy.chunks_exact(n).skip(c0).take(width).enumerate() {
                for (d, &v) in tile.chunks_exact_mut(width).zip(&row[j0..]) {
                    d[cc] = v;
                }
            }
        }
        c0 += width;
    }
    let mut dwt = vec![0f32; m * cop];
    ConvCols::with(g, x, 0..g.out_hw().0, |cols| {
        // The runs of pixels within one output row: (first pixel, its displacement from the
        // rows' offsets, length); the displacement grows by one along a run.
        let mut runs = Vec::new();
        let mut c = 0;
        while c < n {
            let (d, len) = cols.run(c, n);
            runs.push((c, d, len));
            c += len;
        }
        let offs = cols.offsets();
        let rows = |r0: usize, out: &mut [f32]| {
            arch.dispatch(WeightGradRows {
                xq: cols.xq,
                offs: &offs[r0..r0 + out.len() / cop],
                runs: &runs,
                dyt: &dyt,
                cop,
                block,
                out,
            })
        };
        if split && m >= 16 && worth_two_tasks(m * n * co) {
            let m1 = first_half_rows(arch, m);
            let (o1, o2) = dwt.split_at_mut(m1 * cop);
            rayon::join(|| rows(0, o1), || rows(m1, o2));
        } else {
            rows(0, &mut dwt);
        }
    });
    // By tiles: row by row, each of a row's `co` values went to its own cache line (and,
    // from 4608 rows on, its own page).
    transpose_cols(&dwt, m, cop, co)
}

/// Rows `offs.len()` of `dwᵀ` into `out [rows, cop]`: `out[r, c] = Σ_j x_r(j) · dyᵀ[j, c]` (`dyt`: dyᵀ in strips of channels, see [`weight_grad`])
/// over the pixels `j` in order, where a run `(j0, d0, len)` reads `x_r(j0 + t) =
/// xq[offs[r] + d0 + t]`; about `block` pixels (whole runs) at a time.
struct WeightGradRows<'a> {
    xq: &'a [f32],
    offs: &'a [usize],
    runs: &'a [(usize, usize, usize)],
    dyt: &'a [f32],
    cop: usize,
    block: usize,
    out: &'a mut [f32],
}

impl pulp::WithSimd for WeightGradRows<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        if S::F32_LANES >= 16 {
            weight_grad_rows::<S, 8>(simd, self)
        } else {
            weight_grad_rows::<S, 6>(simd, self)
        }
    }
}

#[inline(always)]
fn weight_grad_rows<S: pulp::Simd, const R: usize>(simd: S, w: WeightGradRows<'_>) {
    let WeightGradRows {
        xq,
        offs,
        runs,
        dyt,
        cop,
        block,
        out,
    } = w;
    let blocks = block_heights(R, offs.len());
    // A row block's inputs over a block of pixels, gathered (see weight_grad_block) where
    // the block makes at least four passes over them: with fewer output channels the copy
    // cost more than it saved (8–32 channels 15–25 % slower, AVX2).
    let gather = cop >= 8 * S::F32_LANES;
    let mut xp: Vec<f32> = Vec::new();
    let mut r0 = 0;
    while r0 < runs.len() {
        // Whole runs, about `block` pixels (at least one run).
        let mut r1 = r0 + 1;
        let mut pixels = runs[r0].2;
        while r1 < runs.len() && pixels + runs[r1].2 <= block {
            pixels += runs[r1].2;
            r1 += 1;
        }
        let (rs, first) = (&runs[r0..r1], r0 == 0);
        if gather && xp.len() < pixels * R {
            xp.resize(pixels * R, 0.0);
        }
        for &(o, h) in &blocks {
            let (offs, at) = (&offs[o..o + h], &mut out[o * cop..]);
            let xp = gather.then(|| &mut xp[..pixels * h]);
            if h == R {
                weight_grad_block::<S, R>(simd, xq, offs, rs, dyt, cop, first, xp, at);
            } else if h == 4 {
                weight_grad_block::<S, 4>(simd, xq, offs, rs, dyt, cop, first, xp, at);
            } else if h == 2 {
                weight_grad_block::<S, 2>(simd, xq, offs, rs, dyt, cop, first, xp, at);
            } else {
                weight_grad_block::<S, 1>(simd, xq, offs, rs, dyt, cop, first, xp, at);
            }
        }
        r0 = r1;
    }
}

/// Rows `offs` (`R` of them) of `dwᵀ`, every output channel, over the pixels of `runs`
/// (consecutive: each starts where the one before ends): the partial sums start from zero
/// at the first block and from `out` after it. With `xp` (`[pixels][R]`), the rows' inputs
/// over the block are first gathered into it pixel-major, so each step of the walk reads its
/// `R` values from adjacent addresses, as the gemm's packed rows do, and the walk has no run
/// boundaries in it (the paper width's 8×8 and 4×4 maps have runs of 8 and 4 pixels: its
/// stage-3 and stage-4 weight gradients ran 20–50 % faster, two threads, AVX2); without, each
/// run's inputs are read where they are. The same chains over the pixels in order either way.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn weight_grad_block<S: pulp::Simd, const R: usize>(
    simd: S,
    xq: &[f32],
    offs: &[usize],
    runs: &[(usize, usize, usize)],
    dyt: &[f32],
    cop: usize,
    first: bool,
    xp: Option<&mut [f32]>,
    out: &mut [f32],
) {
    let (lanes, n) = (S::F32_LANES, dyt.len() / cop);
    let offs: [usize; R] = std::array::from_fn(|i| offs[i]);
    let xp = xp.map(|xp| {
        let mut steps = xp.chunks_exact_mut(R);
        for &(_, d0, len) in runs {
            for (t, step) in (0..len).zip(&mut steps) {
                for (v, &o) in step.iter_mut().zip(&offs) {
                    *v = xq[o + d0 + t];
                }
            }
        }
        &*xp
    });
    let mut c = 0;
    // Two vectors of output channels at a time, then one.
    while c < cop {
        let vecs = if c + 2 * lanes <= cop { 2 } else { 1 };
        let mut acc = [[simd.splat_f32s(0.0); 2]; R];
        if !first {
            for (i, acc) in acc.iter_mut().enumerate() {
                for (v, acc) in acc.iter_mut().enumerate().take(vecs) {
                    *acc = load::<S>(&out[i * cop + c + v * lanes..]);
                }
            }
        }
        let width = vecs * lanes;
        let strip = &dyt[c * n..(c + width) * n];
        match xp {
            Some(xp) => {
                let j0 = runs.first().map_or(0, |r| r.0);
                let bs = &strip[j0 * width..(j0 + xp.len() / R) * width];
                for (b, x) in bs.chunks_exact(width).zip(xp.chunks_exact(R)) {
                    weight_grad_step(simd, &mut acc, b, vecs, |i| x[i]);
                }
            }
            None => {
                for &(j0, d0, len) in runs {
                    let xs: [&[f32]; R] =
                        std::array::from_fn(|i| &xq[offs[i] + d0..offs[i] + d0 + len]);
                    let bs = &strip[j0 * width..(j0 + len) * width];
                    for t in 0..len {
                        weight_grad_step(simd, &mut acc, &bs[t * width..], vecs, |i| xs[i][t]);
                    }
                }
            }
        }
        for (i, acc) in acc.iter().enumerate() {
            for (v, acc) in acc.iter().enumerate().take(vecs) {
                store::<S>(&mut out[i * cop + c + v * lanes..], *acc);
            }
        }
        c += width;
    }
}

/// One pixel of [`weight_grad_block`]'s walk: `acc[i][v] += x(i) · b[v]` for the `vecs`
/// vectors of output channels at the front of `b`, one fused multiply-add each.
#[inline(always)]
fn weight_grad_step<S: pulp::Simd, const R: usize>(
    simd: S,
    acc: &mut [[S::f32s; 2]; R],
    b: &[f32],
    vecs: usize,
    x: impl Fn(usize) -> f32,
) {
    let b0 = load::<S>(b);
    if vecs == 2 {
        let b1 = load::<S>(&b[S::F32_LANES..]);
        for (i, acc) in acc.iter_mut().enumerate() {
            let a = simd.splat_f32s(x(i));
            acc[0] = simd.mul_add_f32s(a, b0, acc[0]);
            acc[1] = simd.mul_add_f32s(a, b1, acc[1]);
        }
    } else {
        for (i, acc) in acc.iter_mut().enumerate() {
            acc[0] = simd.mul_add_f32s(simd.splat_f32s(x(i)), b0, acc[0]);
        }
    }
}

/// `out [M, N] = a [M, K] · b [K, N]` (row-major). The kernel keeps a block of `out` in
/// registers (8 rows × 32 columns with AVX-512, 6 × 16 with AVX2: 12 of the 16 vector
/// registers) while it walks `k`, its rows of `a` packed k-major once per product
/// ([`RowPanels`]); the
/// column strips of `b` are the outer loop, each copied contiguous first when more than one
/// row block will read it, so it stays in cache for every row block (a convolution's column
/// matrix, [`sgemm_cols`], is read from its input instead). Products of at least
/// [`SPLIT_MACS`] multiply-adds are split into two halves, of columns or of rows
/// ([`split_by_columns`]), on the rayon pool; each half writes its part of `out` in place.
///
/// Every output element is one fused multiply-add chain over `k` in order, so the result
/// does not depend on the blocking, the split or the instruction set (AVX-512, AVX2 + FMA,
/// or scalar, chosen at run time through `pulp`): the tests check this bit for bit.
pub(crate) fn sgemm(a: &[f32], b: &[f32], out: &mut [f32], m: usize, k: usize, n: usize) {
    assert!(a.len() >= m * k && b.len() >= k * n && out.len() >= m * n);
    let b = Rhs::Matrix { b, ldb: n };
    sgemm_on(crate::simd::arch(), a, None, b, out, m, k, n, true)
}

/// Products at least this large (multiply-adds) run as two tasks: below it the hand-off
/// costs more than it saves (the default network's convolutions are ≤ 0.6 M).
pub(crate) const SPLIT_MACS: usize = 1 << 21;

/// Columns from which a product running as two tasks is split into halves of columns
/// ([`split_by_columns`]).
const COL_SPLIT_MIN_COLS: usize = 512;

/// Whether a product of `m` rows and `n` columns of `b` running as two tasks is split into
/// halves of columns (each task all of `a`'s rows, so taller register blocks and each strip
/// of `b` copied once) rather than of rows. Measured at batch 32 on the AVX2 EPYC, two
/// threads: halves of columns run the paper-width layers 7–25 % faster. Rows when there are
/// few columns, and when halves of rows would have `gemm_indirect` read the column matrix
/// in place ([`Rhs::read_in_place`], vectors of `lanes`) but all of them would not: 32 rows
/// of a 16-wide map ran 25 % slower by columns.
fn split_by_columns(lanes: usize, m: usize, n: usize, b: &Rhs<'_>) -> bool {
    let halves_in_place = b.read_in_place(lanes, m.div_ceil(2)) && !b.read_in_place(lanes, m);
    m < 16 || (n >= COL_SPLIT_MIN_COLS && !halves_in_place)
}

/// Whether a product of `macs` multiply-adds runs as two tasks ([`SPLIT_MACS`], and a pool
/// of at least two threads).
fn worth_two_tasks(macs: usize) -> bool {
    macs >= SPLIT_MACS && rayon::current_num_threads() >= 2
}

/// The first of two halves of `m` rows. From 64 rows on, the multiple of the kernels' block
/// height on `arch` ([`block_rows`]) nearest to `m / 2`, so both halves are whole blocks of
/// a [`PackedRows`] and within half a block of even; below, a multiple of 8 (AVX2's 6 would
/// split 16 rows 12 / 4).
pub(crate) fn first_half_rows(arch: pulp::Arch, m: usize) -> usize {
    let r = block_rows(arch);
    let m1 = if m >= 64 {
        (m + r) / (2 * r) * r
    } else {
        (m / 2).div_ceil(8) * 8
    };
    m1.min(m)
}

/// [`sgemm`] on `arch`; `pre`: `a` packed ahead (rows `row0..` of a [`PackedRows`]);
/// `split`: whether a large product may run as two tasks.
#[allow(clippy::too_many_arguments)]
fn sgemm_on(
    arch: pulp::Arch,
    a: &[f32],
    pre: Option<(&PackedRows, usize)>,
    b: Rhs<'_>,
    out: &mut [f32],
    m: usize,
    k: usize,
    n: usize,
    split: bool,
) {
    let plain = |a: &[f32], r0: usize, out: OutRows<'_>, m: usize, j0: usize, n_cols: usize| {
        arch.dispatch(Sgemm {
            a,
            pre: pre.map(|(p, row0)| (p, row0 + r0)),
            b: b.skip_cols(j0),
            out,
            m,
            k,
            n: n_cols,
        })
    };
    let out = &mut out[..m * n];
    if !split || !worth_two_tasks(m * k * n) {
        plain(a, 0, OutRows::new(out, m, n), m, 0, n);
    } else if !split_by_columns(lanes(arch), m, n, &b) {
        // Halves of rows, each whole blocks of the kernel.
        let m1 = first_half_rows(arch, m);
        let (o1, o2) = out.split_at_mut(m1 * n);
        let (a1, a2) = a[..m * k].split_at(m1 * k);
        rayon::join(
            || plain(a1, 0, OutRows::new(o1, m1, n), m1, 0, n),
            || plain(a2, m1, OutRows::new(o2, m - m1, n), m - m1, 0, n),
        );
    } else {
        // Halves of columns, each a multiple of 32 (two AVX-512 vectors), each task writing
        // its part of every row in place.
        let j1 = ((n / 2).div_ceil(32) * 32).min(n);
        let (left, right) = OutRows::new(out, m, n).split_cols(j1);
        rayon::join(
            || plain(a, 0, left, m, 0, j1),
            || plain(a, 0, right, m, j1, n - j1),
        );
    }
}

/// Rows of the left operand up to which a column matrix is read in place
/// ([`gemm_indirect`]); with more row blocks, copying each strip once (its loads then
/// contiguous) pays for itself.
const INDIRECT_MAX_ROWS: usize = 16;

/// Floats of a right operand (`K·N`) up to which [`gemm_strips`] copies all of it first and
/// walks the row blocks of the left operand outermost (512 KiB: half an L2).
const WHOLE_RHS_MAX: usize = 1 << 17;

/// `out[r][j] = Σₖ a[r·k + kk]·b[kk, j]` for r < m, j < n; `pre`: `a` packed ahead,
/// as rows `row0..` of a [`PackedRows`].
struct Sgemm<'a> {
    a: &'a [f32],
    pre: Option<(&'a PackedRows, usize)>,
    b: Rhs<'a>,
    out: OutRows<'a>,
    m: usize,
    k: usize,
    n: usize,
}

/// The rows of a product's output, each a slice of its columns: in place, however the
/// product is split across tasks (by rows, or by columns: each task then holds a left or a
/// right part of every row).
pub(crate) struct OutRows<'a>(Vec<&'a mut [f32]>);

impl<'a> OutRows<'a> {
    /// The first `m` rows of `out`, read as rows of `n` columns.
    pub(crate) fn new(out: &'a mut [f32], m: usize, n: usize) -> Self {
        OutRows(out.chunks_mut(n.max(1)).take(m).collect())
    }

    /// Columns `..j` and `j..` of every row.
    fn split_cols(self, j: usize) -> (Self, Self) {
        let (l, r) = self.0.into_iter().map(|row| row.split_at_mut(j)).unzip();
        (OutRows(l), OutRows(r))
    }
}

/// The right operand `b [K, N]` of [`Sgemm`].
#[derive(Clone, Copy)]
enum Rhs<'a> {
    /// A matrix in memory, `b[kk·ldb + j]`.
    Matrix { b: &'a [f32], ldb: usize },
    /// Columns `j0..` of a convolution's column matrix, read from its input while the kernel
    /// copies each strip into its contiguous buffer: the column matrix is never whole.
    Cols { cols: &'a ConvCols<'a>, j0: usize },
}

impl<'a> Rhs<'a> {
    /// Whether a product of `m` rows by this operand, with vectors of `lanes`, reads it in
    /// place with [`gemm_indirect`]: a column matrix whose output rows are at least a vector
    /// wide, by at most [`INDIRECT_MAX_ROWS`] rows.
    fn read_in_place(&self, lanes: usize, m: usize) -> bool {
        match self {
            Rhs::Cols { cols, .. } => {
                lanes > 1 && cols.g.out_hw().1 >= lanes && m <= INDIRECT_MAX_ROWS
            }
            Rhs::Matrix { .. } => false,
        }
    }

    /// The same operand from column `j0` on.
    fn skip_cols(self, j0: usize) -> Rhs<'a> {
        match self {
            Rhs::Matrix { b, ldb } => Rhs::Matrix { b: &b[j0..], ldb },
            Rhs::Cols { cols, j0: j } => Rhs::Cols { cols, j0: j + j0 },
        }
    }

    /// Columns `j..j + width` of rows `0..k` into `dst [k, width]`.
    #[inline(always)]
    fn copy_strip(&self, k: usize, j: usize, width: usize, dst: &mut [f32]) {
        match *self {
            Rhs::Matrix { b, ldb } => {
                for (kk, d) in dst.chunks_exact_mut(width).take(k).enumerate() {
                    copy_run(d, &b[kk * ldb + j..kk * ldb + j + width]);
                }
            }
            Rhs::Cols { cols, j0 } => cols.fill(j0 + j, width, dst),
        }
    }
}

/// `dst.copy_from_slice(src)`, without a call to `memcpy` for the strips' usual lengths
/// (one or two vectors).
#[inline(always)]
fn copy_run(dst: &mut [f32], src: &[f32]) {
    fn fixed<const L: usize>(dst: &mut [f32], src: &[f32]) -> bool {
        match (<&mut [f32; L]>::try_from(dst), <&[f32; L]>::try_from(src)) {
            (Ok(d), Ok(s)) => {
                *d = *s;
                true
            }
            _ => false,
        }
    }
    if !(fixed::<32>(dst, src)
        || fixed::<16>(dst, src)
        || fixed::<8>(dst, src)
        || fixed::<4>(dst, src))
    {
        dst.copy_from_slice(src);
    }
}

/// Input values from which [`ConvCols::split_into`] copies on more than one thread (64 KiB
/// of f32: a batch-1 inference layer stays on one).
const SPLIT_COPY_MIN: usize = 1 << 14;

/// The largest input plane (H·W) that [`ConvCols::split_into`] splits through a gather map
/// ([`ConvCols::gather_map`]) with a stride above 1, and with stride 1: the row-by-row
/// copy's work per row (a strided plane's `stride²` phase rows per input row, each a few
/// values) outweighed the copying. In a default-width training step the strided splits of
/// 8×8 to 32×32 planes took 1.7–4.5 ns a value and the stride-1 one of 4×4 planes 2.8 ns;
/// 32×32 planes at stride 1, row by row, 0.45 ns.
const GATHER_MAX_PLANE_STRIDED: usize = 32 * 32;
const GATHER_MAX_PLANE: usize = 8 * 8;

/// `dst[j] = src[j·step]` for every j of `dst`: [`every_nth`] for the strides 2 and 4,
/// whose loops have the stride as a constant.
#[inline]
fn every_step(step: usize, dst: &mut [f32], src: &[f32]) {
    match step {
        2 => every_nth::<2>(dst, src),
        4 => every_nth::<4>(dst, src),
        _ => dst
            .iter_mut()
            .zip(src.iter().step_by(step))
            .for_each(|(o, v)| *o = *v),
    }
}

/// `dst[j] = src[j·N]` for every j of `dst` (`src` holds at least `(len − 1)·N + 1` values):
/// with `N` a constant the loop has no division and no iterator state (`step_by`'s ran at
/// about two cycles a value, a third of the stem's convolution).
#[inline]
fn every_nth<const N: usize>(dst: &mut [f32], src: &[f32]) {
    let mut groups = src.chunks_exact(N);
    let n = dst.len().min(groups.len());
    for (o, g) in dst[..n].iter_mut().zip(&mut groups) {
        *o = g[0];
    }
    if let (Some(o), Some(&v)) = (dst.get_mut(n), groups.remainder().first()) {
        *o = v;
    }
}

/// The column matrix `[C·k·k, B·|oys|·W_o]` of a convolution's input (geometry `g`, the
/// output rows `oys` of each image), as [`im2col_into`] would write it, read strip by strip
/// from a zero-padded copy of the input split into its `stride²` phases (the pixels whose
/// padded row and column are `(py, px)` modulo the stride): every run of a strip is then a
/// contiguous copy, whatever the stride. A stride-1 convolution without padding reads the
/// input as it is.
pub(crate) struct ConvCols<'a> {
    g: Geometry,
    /// Per input plane (in the input's order of planes), `stride²` phases of `hq × wq`.
    xq: &'a [f32],
    hq: usize,
    wq: usize,
    oy0: usize,
    rows: usize,
}

impl<'a> ConvCols<'a> {
    /// Rows and columns of one phase plane.
    fn phase_hw(g: &Geometry) -> (usize, usize) {
        (
            (g.h + 2 * g.pad).div_ceil(g.stride),
            (g.w + 2 * g.pad).div_ceil(g.stride),
        )
    }

    /// Whether the input is read as it is.
    fn direct(g: &Geometry) -> bool {
        g.pad == 0 && g.stride == 1
    }

    /// Write the padded phases of `x` into `buf`, the padding too, so `buf` may hold
    /// anything. A large input (a training batch) is split by planes across the rayon
    /// pool: it is a copy, the same values however it is split.
    fn split_into(g: &Geometry, x: &[f32], buf: &mut [f32]) {
        use rayon::prelude::*;
        let (hq, wq) = Self::phase_hw(g);
        let plane_q = g.stride * g.stride * hq * wq;
        let (planes, plane) = (g.b * g.c, g.h * g.w);
        let gather = plane
            <= if g.stride > 1 {
                GATHER_MAX_PLANE_STRIDED
            } else {
                GATHER_MAX_PLANE
            };
        let map = gather.then(|| Self::gather_map(g));
        let one = |src: &[f32], dst: &mut [f32]| match &map {
            Some(map) => {
                for (d, &i) in dst.iter_mut().zip(map) {
                    *d = src.get(i as usize).copied().unwrap_or(0.0);
                }
            }
            None => Self::split_plane(g, src, dst),
        };
        let threads = rayon::current_num_threads();
        if threads < 2 || planes < 2 || planes * plane < SPLIT_COPY_MIN {
            for (src, dst) in x.chunks_exact(plane).zip(buf.chunks_exact_mut(plane_q)) {
                one(src, dst);
            }
            return;
        }
        x[..planes * plane]
            .par_chunks_exact(plane)
            .zip(buf[..planes * plane_q].par_chunks_exact_mut(plane_q))
            .with_min_len(planes.div_ceil(threads))
            .for_each(|(src, dst)| one(src, dst));
    }

    /// For each value of one plane's phases, as [`ConvCols::split_plane`] lays them out, the
    /// index in the input plane of the value it holds, or `u32::MAX` for padding.
    fn gather_map(g: &Geometry) -> Vec<u32> {
        let (st, pad) = (g.stride, g.pad);
        let (hq, wq) = Self::phase_hw(g);
        let mut map = Vec::with_capacity(st * st * hq * wq);
        for py in 0..st {
            for px in 0..st {
                for qy in 0..hq {
                    let y = (qy * st + py).checked_sub(pad).filter(|&y| y < g.h);
                    for qx in 0..wq {
                        let x = (qx * st + px).checked_sub(pad).filter(|&x| x < g.w);
                        map.push(match (y, x) {
                            (Some(y), Some(x)) => (y * g.w + x) as u32,
                            _ => u32::MAX,
                        });
                    }
                }
            }
        }
        map
    }

    /// [`ConvCols::split_into`] for one plane `src [H, W]` into its phases `dst`.
    fn split_plane(g: &Geometry, src: &[f32], dst: &mut [f32]) {
        let (st, pad) = (g.stride, g.pad);
        let (hq, wq) = Self::phase_hw(g);
        {
            if st == 1 {
                // Padding rows above and below; each row's padding columns with the row.
                dst[..pad * wq].fill(0.0);
                dst[(pad + g.h) * wq..].fill(0.0);
                for (row, d) in src
                    .chunks_exact(g.w)
                    .zip(dst[pad * wq..].chunks_exact_mut(wq))
                {
                    d[..pad].fill(0.0);
                    d[pad..pad + g.w].copy_from_slice(row);
                    d[pad + g.w..].fill(0.0);
                }
                return;
            }
            // Row by row of each phase plane, the padding written with the values: zeroing
            // the whole buffer first cost as much again as the copy (the stem's is 2.4 MB at
            // batch 32). The `st` phase rows that share an input row are written one after
            // another, so that row is read from L1.
            let plane = hq * wq;
            // For each column phase, the phase columns whose padded column `qx·st + px` is
            // inside the row.
            let spans: Vec<(usize, usize)> = (0..st)
                .map(|px| {
                    let qx0 = pad.saturating_sub(px).div_ceil(st).min(wq);
                    (
                        qx0,
                        (pad + g.w).saturating_sub(px).div_ceil(st).clamp(qx0, wq),
                    )
                })
                .collect();
            for py in 0..st {
                for qy in 0..hq {
                    let row = (qy * st + py)
                        .checked_sub(pad)
                        .filter(|&y| y < g.h)
                        .map(|y| &src[y * g.w..(y + 1) * g.w]);
                    for (px, &(qx0, qx1)) in spans.iter().enumerate() {
                        let at = (py * st + px) * plane + qy * wq;
                        let d = &mut dst[at..at + wq];
                        let Some(row) = row else {
                            d.fill(0.0);
                            continue;
                        };
                        d[..qx0].fill(0.0);
                        every_step(st, &mut d[qx0..qx1], &row[qx0 * st + px - pad..]);
                        d[qx1..].fill(0.0);
                    }
                }
            }
        }
    }

    /// [`ConvCols::with`], the phase buffer followed by [`WIDE_MARGIN`] more values, for
    /// [`WideGemm`]'s reads past the last plane's end (dropped columns). Not for a
    /// geometry read in place ([`ConvCols::direct`]).
    fn with_margin<T>(
        g: Geometry,
        x: &[f32],
        oys: std::ops::Range<usize>,
        f: impl FnOnce(&ConvCols<'_>) -> T,
    ) -> T {
        assert!(!Self::direct(&g), "a direct geometry has no phase buffer");
        Self::with_phases(g, x, oys, WIDE_MARGIN, f)
    }

    /// Run `f` on the column matrix of `x` for the output rows `oys`.
    fn with<T>(
        g: Geometry,
        x: &[f32],
        oys: std::ops::Range<usize>,
        f: impl FnOnce(&ConvCols<'_>) -> T,
    ) -> T {
        if !Self::direct(&g) {
            return Self::with_phases(g, x, oys, 0, f);
        }
        let (hq, wq) = Self::phase_hw(&g);
        f(&ConvCols {
            g,
            xq: x,
            hq,
            wq,
            oy0: oys.start,
            rows: oys.len(),
        })
    }

    /// [`ConvCols::with`] through the phase split of `x` in this thread's scratch, followed
    /// by `margin` values that hold anything.
    fn with_phases<T>(
        g: Geometry,
        x: &[f32],
        oys: std::ops::Range<usize>,
        margin: usize,
        f: impl FnOnce(&ConvCols<'_>) -> T,
    ) -> T {
        let (hq, wq) = Self::phase_hw(&g);
        let len = g.b * g.c * g.stride * g.stride * hq * wq;
        // Stride 1 writes every value of the buffer, the padding too.
        with_scratch(len + margin, false, |buf| {
            Self::split_into(&g, x, &mut buf[..len]);
            f(&ConvCols {
                g,
                xq: buf,
                hq,
                wq,
                oy0: oys.start,
                rows: oys.len(),
            })
        })
    }

    /// Where each row of the column matrix reads output pixel (0, 0, 0) in the phases.
    fn offsets(&self) -> Vec<usize> {
        let g = &self.g;
        let (k, st) = (g.k, g.stride);
        let (phase, plane_q) = (self.hq * self.wq, st * st * self.hq * self.wq);
        let mut offs = Vec::with_capacity(g.rows());
        for ci in 0..g.c {
            let base = g.plane(0, ci) / (g.h * g.w) * plane_q;
            for ky in 0..k {
                let row = base + (ky % st) * st * phase + (ky / st) * self.wq;
                offs.extend((0..k).map(|kx| row + (kx % st) * phase + kx / st));
            }
        }
        offs
    }

    /// For column `c` (output pixel (b, oy, ox) of the window), its displacement from
    /// [`Self::offsets`] and how many columns from `c` on, before `end`, lie in its output row.
    #[inline(always)]
    fn run(&self, c: usize, end: usize) -> (usize, usize) {
        let wo = self.g.out_hw().1;
        let per_img = self.rows * wo;
        let (b, rem) = (c / per_img, c % per_img);
        let (oy, ox) = (self.oy0 + rem / wo, rem % wo);
        (
            b * self.image_stride() + oy * self.wq + ox,
            (wo - ox).min(end - c),
        )
    }

    /// From one image's phase planes to the next's: one input plane's phases on (channels
    /// first), or C of them.
    #[inline(always)]
    fn image_stride(&self) -> usize {
        let g = &self.g;
        let plane_q = g.stride * g.stride * self.hq * self.wq;
        if g.channels_first {
            plane_q
        } else {
            g.c * plane_q
        }
    }

    /// Columns `c0..c0 + width` into `dst [C·k·k, width]`.
    #[inline(always)]
    fn fill(&self, c0: usize, width: usize, dst: &mut [f32]) {
        let g = &self.g;
        let (wo, k, st) = (g.out_hw().1, g.k, g.stride);
        let (hq, wq) = (self.hq, self.wq);
        let (phase, plane_q) = (hq * wq, st * st * hq * wq);
        let per_img = self.rows * wo;
        let end = c0 + width;
        let mut c = c0;
        // One run of output pixels within one output row at a time.
        while c < end {
            let (b, rem) = (c / per_img, c % per_img);
            let (oy, ox0) = (self.oy0 + rem / wo, rem % wo);
            let len = (wo - ox0).min(end - c);
            let mut d = c - c0;
            for ci in 0..g.c {
                let base = g.plane(b, ci) / (g.h * g.w) * plane_q;
                for ky in 0..k {
                    let row = base + (ky % st) * st * phase + (oy + ky / st) * wq + ox0;
                    for kx in 0..k {
                        let s0 = row + (kx % st) * phase + kx / st;
                        copy_run(&mut dst[d..d + len], &self.xq[s0..s0 + len]);
                        d += width;
                    }
                }
            }
            c += len;
        }
    }
}

/// `out [M, N] = a [M, K] · cols [K, N]` for the column matrix `cols` of a convolution,
/// without writing it: the same values as [`sgemm`] of it.
fn sgemm_cols(
    arch: pulp::Arch,
    a: &[f32],
    pre: Option<(&PackedRows, usize)>,
    cols: &ConvCols<'_>,
    out: &mut [f32],
    m: usize,
    split: bool,
) {
    let (k, n) = (cols.g.rows(), cols.g.b * cols.rows * cols.g.out_hw().1);
    assert!(a.len() >= m * k && out.len() >= m * n);
    sgemm_on(arch, a, pre, Rhs::Cols { cols, j0: 0 }, out, m, k, n, split)
}

/// `acc[r][v] += a(r) · b[v]`, one fused multiply-add each, for every row `r` of a register
/// block: one step of a kernel's walk down `k` (the gemm's, the ADF linear layer's).
#[inline(always)]
pub(crate) fn rank1_update<S: pulp::Simd, const R: usize, const V: usize>(
    simd: S,
    acc: &mut [[S::f32s; V]; R],
    a: impl Fn(usize) -> f32,
    b: &[S::f32s],
) {
    for (r, acc) in acc.iter_mut().enumerate() {
        let w = simd.splat_f32s(a(r));
        for v in 0..V {
            acc[v] = simd.mul_add_f32s(w, b[v], acc[v]);
        }
    }
}

/// One vector of `f32`s read from the front of `s` (an unaligned load).
#[inline(always)]
pub(crate) fn load<S: pulp::Simd>(s: &[f32]) -> S::f32s {
    pulp::bytemuck::cast_slice::<f32, S::f32s>(&s[..S::F32_LANES])[0]
}

#[inline(always)]
pub(crate) fn store<S: pulp::Simd>(s: &mut [f32], v: S::f32s) {
    pulp::bytemuck::cast_slice_mut::<f32, S::f32s>(&mut s[..S::F32_LANES])[0] = v;
}

impl pulp::WithSimd for Sgemm<'_> {
    type Output = ();
    // inline(always) so the kernel is compiled inside pulp's `#[target_feature]` wrapper.
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        let lanes = S::F32_LANES;
        match (lanes >= 16, self.b.read_in_place(lanes, self.m)) {
            (true, true) => gemm_indirect::<S, 8>(simd, self),
            (false, true) => gemm_indirect::<S, 6>(simd, self),
            (true, false) => gemm_strips::<S, 8>(simd, self),
            (false, false) => gemm_strips::<S, 6>(simd, self),
        }
    }
}

#[inline(always)]
fn gemm_strips<S: pulp::Simd, const R: usize>(simd: S, g: Sgemm<'_>) {
    let Sgemm {
        a,
        pre,
        b,
        mut out,
        m,
        k,
        n,
    } = g;
    let lanes = S::F32_LANES;
    // With more than one row block, each strip of `b` is first copied into a contiguous
    // buffer: walking `k` down a strip in place strides by a whole row of `b` (4 KiB for
    // 1024 columns), so every load would fall in the same L1 set.
    // A column matrix read from the convolution's input is always copied.
    let pack = lanes > 1 && (m > R || matches!(b, Rhs::Cols { .. }));
    let mut packed = if pack {
        vec![0f32; k * 2 * lanes]
    } else {
        Vec::new()
    };
    // Where row kk of a strip starts: kk·ldb in place, kk·width in the packed buffer.
    let rows_at = |ld: usize| -> Vec<usize> { (0..k).map(|kk| kk * ld).collect() };
    let offs = match b {
        Rhs::Matrix { ldb, .. } if !pack => [rows_at(ldb), rows_at(ldb)],
        _ => [rows_at(2 * lanes), rows_at(lanes)],
    };
    let mut j = 0;
    if pack && m > R && k * n <= WHOLE_RHS_MAX {
        // Small enough to stay in L2 whole: every strip copied once, then each row block of
        // `a` read once, in place (or from `pre`), against all of them; packing `a` k-major
        // per product would cost a read and a write of it (e.g. training's wide-layer input
        // gradients and the linear layers' weight gradients, a few columns each).
        let mut strips = Vec::new();
        let mut len = 0;
        for (width, vecs) in [(2 * lanes, 2), (lanes, 1)] {
            while j + width <= n {
                strips.push((j, vecs, len));
                len += k * width;
                j += width;
            }
        }
        let mut whole = vec![0f32; len];
        for &(jj, vecs, at) in &strips {
            let width = vecs * lanes;
            b.copy_strip(k, jj, width, &mut whole[at..at + k * width]);
        }
        let ap = RowPanels::new::<R>(a, m, k, false, pre);
        for &block in &ap.blocks {
            for &(jj, vecs, at) in &strips {
                let bs = &whole[at..];
                if vecs == 2 {
                    strip_block::<S, R, 2>(simd, &ap, block, bs, jj, &mut out, k)
                } else {
                    strip_block::<S, R, 1>(simd, &ap, block, bs, jj, &mut out, k)
                }
            }
        }
    }
    let ap = RowPanels::new::<R>(a, m, k, lanes > 1 && n > 2 * lanes && j < n, pre);
    // Strips two vectors wide, then one vector wide, then scalar columns.
    for (width, vecs) in [(2 * lanes, 2), (lanes, 1)] {
        while lanes > 1 && j + width <= n {
            let (bs, js) = match b {
                Rhs::Matrix { b, .. } if !pack => (b, j),
                _ => {
                    b.copy_strip(k, j, width, &mut packed);
                    (&packed[..], 0)
                }
            };
            match (pack, vecs) {
                (true, 2) => strip_blocks::<S, R, 2>(simd, &ap, &packed, j, &mut out, k),
                (true, _) => strip_blocks::<S, R, 1>(simd, &ap, &packed, j, &mut out, k),
                (false, 2) => {
                    let at = [(j, js), (j + lanes, js + lanes)];
                    row_blocks::<S, R, 2>(simd, &ap, bs, &offs[0], at, &mut out, k)
                }
                (false, _) => {
                    row_blocks::<S, R, 1>(simd, &ap, bs, &offs[1], [(j, js)], &mut out, k)
                }
            }
            j += width;
        }
    }
    if j == n {
        return;
    }
    let tail;
    let (bs, js, lds) = match b {
        Rhs::Matrix { b, ldb } => (b, j, ldb),
        Rhs::Cols { .. } => {
            let mut t = vec![0f32; k * (n - j)];
            b.copy_strip(k, j, n - j, &mut t);
            tail = t;
            (&tail[..], 0, n - j)
        }
    };
    for r in 0..m {
        for jj in j..n {
            let mut acc = 0f32;
            for kk in 0..k {
                acc = a[r * k + kk].mul_add(bs[kk * lds + js + jj - j], acc);
            }
            out.0[r][jj] = acc;
        }
    }
}

/// [`gemm_strips`] for a column matrix whose output rows are at least a vector wide: the
/// kernel loads the column matrix's rows straight from the (padded, phase-split) input,
/// with nothing copied. Row `kk` of the column matrix at output pixel (b, oy, ox) is
/// `xq[offs[kk] + b·image + oy·wq + ox]`, so one offset per row and one displacement per
/// vector of `lanes` pixels (within one output row) place every load; the vectors go to the
/// kernel in pairs, which may span output rows. The same values as [`gemm_strips`]: each
/// output element is the same chain over `k`.
#[inline(always)]
fn gemm_indirect<S: pulp::Simd, const R: usize>(simd: S, g: Sgemm<'_>) {
    let Sgemm {
        a,
        pre,
        b,
        mut out,
        m,
        k,
        n,
    } = g;
    let Rhs::Cols { cols, j0 } = b else {
        return gemm_strips::<S, R>(
            simd,
            Sgemm {
                a,
                pre,
                b,
                out,
                m,
                k,
                n,
            },
        );
    };
    let lanes = S::F32_LANES;
    let offs = cols.offsets();
    // (output column, displacement) of each whole vector, and of each column left over.
    let (mut vecs, mut rest) = (Vec::with_capacity(n / lanes), Vec::new());
    let mut c = j0;
    while c < j0 + n {
        let (disp, len) = cols.run(c, j0 + n);
        let mut t = 0;
        while t + lanes <= len {
            vecs.push((c - j0 + t, disp + t));
            t += lanes;
        }
        rest.extend((t..len).map(|u| (c - j0 + u, disp + u)));
        c += len;
    }
    let xq = cols.xq;
    let ap = RowPanels::new::<R>(a, m, k, n > 2 * lanes, pre);
    for pair in vecs.chunks(2) {
        match *pair {
            [p, q] => row_blocks::<S, R, 2>(simd, &ap, xq, &offs, [p, q], &mut out, k),
            [p] => row_blocks::<S, R, 1>(simd, &ap, xq, &offs, [p], &mut out, k),
            _ => {}
        }
    }
    for &(jo, disp) in &rest {
        for r in 0..m {
            let mut acc = 0f32;
            for (kk, &off) in offs.iter().enumerate() {
                acc = a[r * k + kk].mul_add(xq[off + disp], acc);
            }
            out.0[r][jo] = acc;
        }
    }
}

/// Values past the phase planes that [`WideGemm`] may read (and drop): an image's last
/// vector ends less than a vector past its `rows·wq` columns, and a row of the column matrix
/// starts up to `(k − 1)/stride` values into its phase row.
const WIDE_MARGIN: usize = 64;

/// A convolution's product over "wide" output rows: each output row is computed at the
/// width `wq` of the input's padded phase planes instead of `W_o`, so every row of the
/// column matrix, over all of an image's output rows, is one contiguous run of the phase
/// plane, and the kernel loads it in place as whole vectors with nothing copied (the
/// `wq − W_o` extra columns of each row read the padding and the next row, and are
/// dropped). For maps narrower than a vector (the 4 × 4 and 8 × 8 stages), where a strip
/// of the column matrix is otherwise copied in runs of 4 or 8 values: `wq / W_o` (1.25 on
/// 8 × 8, 1.5 on 4 × 4) more multiply-adds, each a whole vector. Every output element that
/// is kept is the chain over `k` of [`gemm_strips`], so the values are the same.
struct WideGemm<'a> {
    a: &'a [f32],
    pre: Option<(&'a PackedRows, usize)>,
    cols: &'a ConvCols<'a>,
    /// `[M, B·seg]`: image b's wide rows at columns `b·seg..`, `seg` = its `rows·wq`
    /// rounded up to a whole vector.
    out: &'a mut [f32],
    m: usize,
}

impl WideGemm<'_> {
    /// Columns per image of the wide output for vectors of `lanes`.
    fn seg(cols: &ConvCols<'_>, lanes: usize) -> usize {
        (cols.rows * cols.wq).div_ceil(lanes) * lanes
    }
}

impl pulp::WithSimd for WideGemm<'_> {
    type Output = ();
    // inline(always) so the kernel is compiled inside pulp's `#[target_feature]` wrapper.
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        if S::F32_LANES >= 16 {
            wide_gemm::<S, 8>(simd, self)
        } else {
            wide_gemm::<S, 6>(simd, self)
        }
    }
}

#[inline(always)]
fn wide_gemm<S: pulp::Simd, const R: usize>(simd: S, g: WideGemm<'_>) {
    let WideGemm {
        a,
        pre,
        cols,
        out,
        m,
    } = g;
    let lanes = S::F32_LANES;
    let geo = &cols.g;
    let k = geo.rows();
    let seg = WideGemm::seg(cols, lanes);
    let image = cols.image_stride();
    let offs = cols.offsets();
    // (output column, displacement) of each vector: image b's rows from output row `oy0`.
    let vecs: Vec<(usize, usize)> = (0..geo.b)
        .flat_map(|b| {
            (0..seg)
                .step_by(lanes)
                .map(move |t| (b * seg + t, b * image + cols.oy0 * cols.wq + t))
        })
        .collect();
    let mut rows = OutRows::new(out, m, geo.b * seg);
    let ap = RowPanels::new::<R>(a, m, k, vecs.len() > 2, pre);
    for pair in vecs.chunks(2) {
        match *pair {
            [p, q] => row_blocks::<S, R, 2>(simd, &ap, cols.xq, &offs, [p, q], &mut rows, k),
            [p] => row_blocks::<S, R, 1>(simd, &ap, cols.xq, &offs, [p], &mut rows, k),
            _ => {}
        }
    }
}

/// The left operand `a [M, K]` in blocks of rows: blocks of `R` rows, then what is left in
/// blocks of 4, 2 and 1. When `a` will be read by more than one strip of columns, each block
/// is stored k-major (`[K][height]`, packed once per product), so that one step of the
/// kernel's walk down `k` reads its `height` broadcasts from adjacent addresses (row-major
/// they are `K` apart); read once (one strip: a batch-1 layer of at most two vectors of
/// pixels), it stays where it is, as copying it would cost as much as reading it.
struct RowPanels<'a> {
    /// Owned when packed here, the caller's `a` when read in place, or a [`PackedRows`].
    data: std::borrow::Cow<'a, [f32]>,
    /// (first row, height) of each block ([`block_heights`]); block i starts at
    /// `Σ heights before i · K`.
    blocks: Vec<(usize, usize)>,
    /// Whether the blocks are stored k-major.
    packed: bool,
}

/// `m` rows as (first row, height) blocks for a kernel whose block is `r` rows: blocks of
/// `r`, then what is left in blocks of 4, 2 and 1 (each height a kernel compiled for it).
fn block_heights(r: usize, m: usize) -> Vec<(usize, usize)> {
    let mut blocks = Vec::new();
    let mut o = 0;
    for h in [r, 4, 2, 1] {
        while h <= r && o + h <= m {
            blocks.push((o, h));
            o += h;
        }
        // AVX2's 6 rows and two left: two blocks of 4 instead of 6 and 2 (a 2-row block
        // does a third of a 6-row one's multiply-adds per load).
        if h == r && r == 6 && m - o == 2 && o >= r {
            blocks.pop();
            blocks.extend([(o - r, 4), (o - 2, 4)]);
            o = m;
        }
    }
    blocks
}

/// `a [M, K]`'s blocks `blocks`, each stored k-major (`[K][height]`), in order.
fn pack_blocks(a: &[f32], k: usize, blocks: &[(usize, usize)]) -> Vec<f32> {
    let m = blocks.last().map_or(0, |&(o, h)| o + h);
    // Written in order, each value once (no zeroed buffer first).
    let mut data = Vec::with_capacity(m * k);
    for &(o, h) in blocks {
        for kk in 0..k {
            data.extend((o..o + h).map(|r| a[r * k + kk]));
        }
    }
    data
}

/// Rows per register block of the gemm kernels on `arch`: 8 with 16-lane vectors (AVX-512),
/// else 6.
pub(crate) fn block_rows(arch: pulp::Arch) -> usize {
    if lanes(arch) >= 16 {
        8
    } else {
        6
    }
}

/// f32 lanes of a vector on `arch` (16 with AVX-512, 8 with AVX2, 1 scalar).
fn lanes(arch: pulp::Arch) -> usize {
    struct Lanes;
    impl pulp::WithSimd for Lanes {
        type Output = usize;
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _: S) -> usize {
            S::F32_LANES
        }
    }
    arch.dispatch(Lanes)
}

/// A left operand `[M, K]` (a convolution's weights) packed once, as [`RowPanels`] packs it
/// per product, for the kernels of the active instruction set: inference then reads the
/// packed copy instead of packing (reading and writing) the weights on every call.
#[derive(Debug, Clone)]
pub(crate) struct PackedRows {
    r: usize,
    m: usize,
    k: usize,
    data: Vec<f32>,
}

impl PackedRows {
    pub(crate) fn new(a: &[f32], m: usize, k: usize) -> Self {
        let r = block_rows(crate::simd::arch());
        PackedRows {
            r,
            m,
            k,
            data: pack_blocks(a, k, &block_heights(r, m)),
        }
    }

    /// Rows `row0..row0 + m` packed for kernels of block height `r`, when those rows are
    /// whole blocks of the packing (they start at a multiple of `r` and end at one, or at the
    /// last row).
    fn rows(&self, r: usize, row0: usize, m: usize, k: usize) -> Option<&[f32]> {
        let end = row0 + m;
        let whole = row0.is_multiple_of(r) && (end == self.m || m.is_multiple_of(r));
        (self.r == r && self.k == k && end <= self.m && whole)
            .then(|| &self.data[row0 * k..end * k])
    }
}

impl<'a> RowPanels<'a> {
    /// `a`'s rows in blocks, packed here when `pack`; taken from `pre` (rows `row0..` of a
    /// [`PackedRows`]) instead whenever that fits, pack or not.
    fn new<const R: usize>(
        a: &'a [f32],
        m: usize,
        k: usize,
        pack: bool,
        pre: Option<(&'a PackedRows, usize)>,
    ) -> Self {
        let blocks = block_heights(R, m);
        if let Some(data) = pre.and_then(|(p, row0)| p.rows(R, row0, m, k)) {
            return RowPanels {
                data: std::borrow::Cow::Borrowed(data),
                blocks,
                packed: true,
            };
        }
        if !pack {
            return RowPanels {
                data: std::borrow::Cow::Borrowed(&a[..m * k]),
                blocks,
                packed: false,
            };
        }
        RowPanels {
            data: std::borrow::Cow::Owned(pack_blocks(a, k, &blocks)),
            blocks,
            packed: true,
        }
    }

    /// Whether the blocks are stored k-major rather than read in place.
    fn packed(&self) -> bool {
        self.packed
    }
}

/// `kernel::<S, H, V, P>(args)` for a block of height `h` (`R`, 4, 2 or 1) and layout
/// `packed`: each arm names its height and layout as constants, so the kernel is compiled
/// for each; all inline(always), inside pulp's `#[target_feature]` wrapper (outside it the
/// vector ops are calls, ~20× slower).
macro_rules! by_height {
    ($f:ident::<$S:ident, $R:ident | $h:ident, $V:ident, $p:ident>($($arg:expr),*)) => {
        match ($h, $p) {
            (h, true) if h == $R => $f::<$S, $R, $V, true>($($arg),*),
            (h, false) if h == $R => $f::<$S, $R, $V, false>($($arg),*),
            (4, true) => $f::<$S, 4, $V, true>($($arg),*),
            (4, false) => $f::<$S, 4, $V, false>($($arg),*),
            (2, true) => $f::<$S, 2, $V, true>($($arg),*),
            (2, false) => $f::<$S, 2, $V, false>($($arg),*),
            (_, true) => $f::<$S, 1, $V, true>($($arg),*),
            (_, false) => $f::<$S, 1, $V, false>($($arg),*),
        }
    };
}

/// Every row of `out` for `V` vectors of columns, block by block of `ap`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn row_blocks<S: pulp::Simd, const R: usize, const V: usize>(
    simd: S,
    ap: &RowPanels,
    xq: &[f32],
    offs: &[usize],
    at: [(usize, usize); V],
    out: &mut OutRows<'_>,
    k: usize,
) {
    let packed = ap.packed();
    for &(o, h) in &ap.blocks {
        let a = &ap.data[o * k..(o + h) * k];
        by_height!(gemm_block_at::<S, R|h, V, packed>(simd, a, xq, offs, at, out, o, k));
    }
}

/// Every row of `out` for the `V` vectors of columns `j..` whose rows of the right operand
/// are the contiguous strip `bs [K, V·lanes]` (packed), block by block of `ap`: the same
/// chains as [`row_blocks`] over the same strip, with the strip walked as whole vectors
/// (no per-row offset table and no bounds check per load).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn strip_blocks<S: pulp::Simd, const R: usize, const V: usize>(
    simd: S,
    ap: &RowPanels,
    bs: &[f32],
    j: usize,
    out: &mut OutRows<'_>,
    k: usize,
) {
    for &block in &ap.blocks {
        strip_block::<S, R, V>(simd, ap, block, bs, j, out, k)
    }
}

/// [`strip_blocks`] for the one block of `ap` whose (first row, height) is `(o, h)`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn strip_block<S: pulp::Simd, const R: usize, const V: usize>(
    simd: S,
    ap: &RowPanels,
    (o, h): (usize, usize),
    bs: &[f32],
    j: usize,
    out: &mut OutRows<'_>,
    k: usize,
) {
    let bv: &[S::f32s] = pulp::bytemuck::cast_slice(&bs[..k * V * S::F32_LANES]);
    let packed = ap.packed();
    let a = &ap.data[o * k..(o + h) * k];
    by_height!(gemm_block_strip::<S, R|h, V, packed>(simd, a, bv, j, out, o, k));
}

/// Rows `o..o + R` of `out`, columns `j..j + V·lanes`, from the packed strip `bv` (`K` rows
/// of `V` vectors); `a` as in [`gemm_block_at`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn gemm_block_strip<S: pulp::Simd, const R: usize, const V: usize, const P: bool>(
    simd: S,
    a: &[f32],
    bv: &[S::f32s],
    j: usize,
    out: &mut OutRows<'_>,
    o: usize,
    k: usize,
) {
    let mut acc = [[simd.splat_f32s(0.0); V]; R];
    if P {
        // Two steps of `k` per iteration (half the loop's bookkeeping per multiply-add),
        // then the odd one; each accumulator's chain stays in the order of `k`.
        let (a, bv) = (&a[..k * R], &bv[..k * V]);
        let (a2, a1) = a.split_at(k / 2 * 2 * R);
        let (b2, b1) = bv.split_at(k / 2 * 2 * V);
        for (b, ak) in b2.chunks_exact(2 * V).zip(a2.chunks_exact(2 * R)) {
            for h in 0..2 {
                rank1_update(simd, &mut acc, |r| ak[h * R + r], &b[h * V..]);
            }
        }
        for (b, ak) in b1.chunks_exact(V).zip(a1.chunks_exact(R)) {
            rank1_update(simd, &mut acc, |r| ak[r], b);
        }
    } else {
        let ra: [&[f32]; R] = std::array::from_fn(|r| &a[r * k..(r + 1) * k]);
        for (kk, b) in bv.chunks_exact(V).take(k).enumerate() {
            rank1_update(simd, &mut acc, |r| ra[r][kk], b);
        }
    }
    let lanes = S::F32_LANES;
    for (r, acc) in acc.iter().enumerate() {
        for (v, acc) in acc.iter().enumerate() {
            store::<S>(&mut out.0[o + r][j + v * lanes..], *acc);
        }
    }
}

/// Rows `o..o + R` of `out` for `V` vectors of columns, vector v at output column
/// `at[v].0`, with row `kk` of the right operand at `xq[offs[kk] + at[v].1..]`; `a`: the
/// block's rows, k-major when `P` ([`RowPanels`]), else row-major. The block stays in
/// registers while the kernel walks `k`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn gemm_block_at<S: pulp::Simd, const R: usize, const V: usize, const P: bool>(
    simd: S,
    a: &[f32],
    xq: &[f32],
    offs: &[usize],
    at: [(usize, usize); V],
    out: &mut OutRows<'_>,
    o: usize,
    k: usize,
) {
    let mut acc = [[simd.splat_f32s(0.0); V]; R];
    let row_of =
        |off: usize| -> [S::f32s; V] { std::array::from_fn(|v| load::<S>(&xq[off + at[v].1..])) };
    if P {
        for (ak, &off) in a.chunks_exact(R).zip(&offs[..k]) {
            rank1_update(simd, &mut acc, |r| ak[r], &row_of(off));
        }
    } else {
        let rows: [&[f32]; R] = std::array::from_fn(|r| &a[r * k..(r + 1) * k]);
        for (kk, &off) in offs[..k].iter().enumerate() {
            rank1_update(simd, &mut acc, |r| rows[r][kk], &row_of(off));
        }
    }
    for (r, acc) in acc.iter().enumerate() {
        for (acc, &(j, _)) in acc.iter().zip(&at) {
            store::<S>(&mut out.0[o + r][j..], *acc);
        }
    }
}

/// A convolution for inference: weights `[C_out, C·k·k]` (row-major) and optional bias
/// `[C_out]` on the host. Each image is one gemm of the weights by its column matrix, read
/// from the input as it goes (`ConvCols`); a batch runs its images
/// in parallel on the rayon pool. At batch 1 the small layers (the default network's, ≤ 0.6 M
/// multiply-adds) stay on one thread, where a split costs more than it saves; a layer of at
/// least `SPLIT_MACS` (2²¹) runs as two tasks, by halves of the output rows when it has more
/// pixels than channels, else inside `sgemm` (by halves of its columns when it has at least
/// 512, else of the weight rows). Maps whose output rows are at most a vector wide (the
/// deeper stages) run over wide rows (`WideGemm`), the input read in place. A batch laid
/// out channels first (`forward_channels_first_into`, the MC samples of one image) is one
/// product over all its images' columns.
#[derive(Debug, Clone)]
pub struct InferConv {
    pub(crate) w: Vec<f32>,
    pub(crate) bias: Option<Vec<f32>>,
    pub(crate) c_out: usize,
    pub(crate) c_in: usize,
    pub(crate) k: usize,
    pub(crate) stride: usize,
    pub(crate) pad: usize,
    /// `w` packed for the kernels once, at construction.
    pre: PackedRows,
}

impl InferConv {
    /// Weights `w [C_out, C_in·k·k]` (row-major), optional bias `[C_out]`, zero padding `pad`.
    pub(crate) fn new(
        w: Vec<f32>,
        bias: Option<Vec<f32>>,
        (c_out, c_in, k): (usize, usize, usize),
        stride: usize,
        pad: usize,
    ) -> Self {
        let pre = PackedRows::new(&w, c_out, c_in * k * k);
        InferConv {
            w,
            bias,
            c_out,
            c_in,
            k,
            stride,
            pad,
            pre,
        }
    }

    /// Whether the product over geometry `g` runs over wide output rows ([`WideGemm`]):
    /// output rows at most a vector wide, read through a phase buffer. Alternated in-process
    /// timings on the AVX2 EPYC (one thread), wide / as before: 8 × 8 maps of 32 channels
    /// 0.78 (batch 1) and 0.80 (13 images); 4 × 4 of 64 channels 0.97 and 0.85; a stride-2
    /// layer onto 8 × 8 0.85, onto 4 × 4 1.1; wider maps (not wide) 16 × 16 1.0–1.2. Not a
    /// strided 1×1 convolution: its gathered product ([`conv_product`]) is faster.
    fn wide(&self, g: &Geometry, arch: pulp::Arch) -> bool {
        let l = lanes(arch);
        l > 1 && !ConvCols::direct(g) && !strided_1x1(g) && g.out_hw().1 <= l
    }

    /// Output rows `oys` of output channels `chans` (all the images of `g`) into `out
    /// [|chans|, B·|oys|·W_o]`, no bias; `split`: a large product may run as two tasks.
    fn product_into(
        &self,
        g: Geometry,
        x: &[f32],
        oys: std::ops::Range<usize>,
        chans: std::ops::Range<usize>,
        out: &mut [f32],
        split: bool,
    ) {
        let arch = crate::simd::arch();
        if self.wide(&g, arch) {
            self.product_wide(arch, g, x, oys, chans, out, split)
        } else {
            let weights = &self.w[chans.start * g.rows()..chans.end * g.rows()];
            let pre = Some((&self.pre, chans.start));
            conv_product(arch, g, x, oys, (weights, pre), out, chans.len(), split)
        }
    }

    /// [`Self::product_into`] over wide output rows ([`WideGemm`]), for any geometry but a
    /// direct one.
    #[allow(clippy::too_many_arguments)]
    fn product_wide(
        &self,
        arch: pulp::Arch,
        g: Geometry,
        x: &[f32],
        oys: std::ops::Range<usize>,
        chans: std::ops::Range<usize>,
        out: &mut [f32],
        split: bool,
    ) {
        let weights = &self.w[chans.start * g.rows()..chans.end * g.rows()];
        let m = chans.len();
        let (rows, wo) = (oys.len(), g.out_hw().1);
        ConvCols::with_margin(g, x, oys, |cols| {
            let seg = WideGemm::seg(cols, lanes(arch));
            let n = g.b * seg;
            with_wide_scratch(m * n, |wide| {
                let part = |r0: usize, m: usize, out: &mut [f32]| {
                    arch.dispatch(WideGemm {
                        a: &weights[r0 * g.rows()..],
                        pre: Some((&self.pre, chans.start + r0)),
                        cols,
                        out,
                        m,
                    })
                };
                if split && worth_two_tasks(m * g.rows() * g.b * rows * wo) && m >= 16 {
                    // Halves of the weight rows, each whole blocks of the packed weights.
                    let m1 = first_half_rows(arch, m);
                    let (w1, w2) = wide.split_at_mut(m1 * n);
                    rayon::join(|| part(0, m1, w1), || part(m1, m - m1, w2));
                } else {
                    part(0, m, wide);
                }
                // Keep the first W_o columns of each wide row.
                let wq = cols.wq;
                let img = rows * wo;
                for (dst, src) in out[..m * g.b * img]
                    .chunks_exact_mut(img)
                    .zip(wide.chunks_exact(seg))
                {
                    for (d, s) in dst.chunks_exact_mut(wo).zip(src.chunks(wq)) {
                        d.copy_from_slice(&s[..wo]);
                    }
                }
            })
        })
    }

    /// The geometry of one `[C_in, h, w]` image.
    fn geometry(&self, h: usize, w: usize) -> Geometry {
        Geometry {
            b: 1,
            c: self.c_in,
            h,
            w,
            k: self.k,
            stride: self.stride,
            pad: self.pad,
            channels_first: false,
        }
    }

    /// The output size `(H_o, W_o)` of an `h × w` input.
    pub(crate) fn out_hw(&self, h: usize, w: usize) -> (usize, usize) {
        self.geometry(h, w).out_hw()
    }

    /// The output rows `oys` of the output channels `chans` of one image `x [C_in, h, w]`,
    /// as `[|chans|, |oys|, W_o]` into `out`, bias added, on this thread: the same values as
    /// those of [`Self::forward`].
    pub(crate) fn rows_into(
        &self,
        x: &[f32],
        (h, w): (usize, usize),
        oys: std::ops::Range<usize>,
        chans: std::ops::Range<usize>,
        out: &mut [f32],
    ) {
        let g = self.geometry(h, w);
        let n = oys.len() * g.out_hw().1;
        self.product_into(g, x, oys, chans.clone(), out, false);
        self.add_bias(out, n, chans);
    }

    /// The bias of output channels `chans` added to `out [|chans|, n]`.
    fn add_bias(&self, out: &mut [f32], n: usize, chans: std::ops::Range<usize>) {
        if let Some(bias) = &self.bias {
            let out = &mut out[..chans.len() * n];
            for (o, bv) in out.chunks_exact_mut(n).zip(&bias[chans]) {
                o.iter_mut().for_each(|v| *v += bv);
            }
        }
    }

    /// A batch laid out channels first, `x [C_in, B, h, w]` → `out [C_out, B, H_o, W_o]`,
    /// bias added, as one product over all the images' columns, on this thread (the
    /// column matrix's phase split may use the pool): the same values as those of
    /// [`Self::forward`], image for image.
    pub(crate) fn forward_channels_first_into(
        &self,
        x: &[f32],
        (b, h, w): (usize, usize, usize),
        out: &mut [f32],
    ) {
        let g = Geometry {
            b,
            channels_first: true,
            ..self.geometry(h, w)
        };
        let (ho, wo) = g.out_hw();
        let n = b * ho * wo;
        assert!(x.len() == self.c_in * b * h * w && out.len() == self.c_out * n);
        self.product_into(g, x, 0..ho, 0..self.c_out, out, false);
        self.add_bias(out, n, 0..self.c_out);
    }

    /// `x [B, C_in, H, W]` → `[B, C_out, H_o, W_o]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.contiguous()?.apply_op1_no_bwd(&ConvOp {
            conv: self,
            relu: false,
        })
    }

    /// `relu(forward(x))` in one pass over the output.
    pub fn forward_relu(&self, x: &Tensor) -> Result<Tensor> {
        x.contiguous()?.apply_op1_no_bwd(&ConvOp {
            conv: self,
            relu: true,
        })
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
        let relu = self.relu;
        let this = self.conv;
        let (b, c, h, w) = l.shape().dims4()?;
        if c != this.c_in {
            candle_core::bail!(
                "conv: input has {c} channels, the kernel expects {}",
                this.c_in
            );
        }
        let x = contiguous_f32(s, l, "conv: input")?;
        let g = this.geometry(h, w);
        let (ho, wo) = g.out_hw();
        let (img_in, img_out) = (c * h * w, this.c_out * ho * wo);
        let mut out = vec![0f32; b * img_out];
        // The bias, then the ReLU (if any): as adding the bias and a separate `relu()`.
        let add_bias = |o: &mut [f32], width: usize| {
            this.add_bias(o, width, 0..this.c_out);
            if relu {
                o.iter_mut().for_each(|v| *v = v.max(0.0));
            }
        };
        let one = |(xi, oi): (&[f32], &mut [f32])| {
            this.product_into(g, xi, 0..ho, 0..this.c_out, oi, true);
            add_bias(oi, ho * wo);
        };
        let macs = this.c_out * g.rows() * ho * wo;
        let split = worth_two_tasks(macs);
        if b == 1 && split && ho * wo >= this.c_out && ho >= 2 {
            // More pixels than output channels: each of two tasks takes half the output rows,
            // builds its own column matrix and multiplies all the weights by it (each reads
            // half the columns; a split of the weight rows would read all of them twice).
            let half = |oys: std::ops::Range<usize>| {
                let mut o = vec![0f32; this.c_out * oys.len() * wo];
                this.rows_into(x, (h, w), oys, 0..this.c_out, &mut o);
                if relu {
                    o.iter_mut().for_each(|v| *v = v.max(0.0));
                }
                o
            };
            let h1 = ho / 2;
            let (top, bottom) = rayon::join(|| half(0..h1), || half(h1..ho));
            let (n1, n2) = (h1 * wo, (ho - h1) * wo);
            for (co, dst) in out.chunks_exact_mut(ho * wo).enumerate() {
                dst[..n1].copy_from_slice(&top[co * n1..(co + 1) * n1]);
                dst[n1..].copy_from_slice(&bottom[co * n2..(co + 1) * n2]);
            }
        } else if b == 1 {
            one((x, &mut out));
        } else {
            use rayon::prelude::*;
            x.par_chunks(img_in)
                .zip(out.par_chunks_mut(img_out))
                .for_each(one);
        }
        Ok((CpuStorage::F32(out), Shape::from((b, this.c_out, ho, wo))))
    }
}

#[cfg(test)]
mod tests {
    use crate::test_util::{bits, randn, R};
    use candle_core::{Device, Tensor};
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
                    crate::conv::conv2d(x.as_tensor(), w.as_tensor(), stride, pad)?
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

    /// Weights packed ahead give the same bits as packing per product, for row ranges that
    /// are whole blocks of the packing and, by falling back, for those that are not, on
    /// every instruction set (whose block heights may differ from the packing's).
    #[test]
    fn prepacked_rows_equal_packing_per_product() {
        let mut rng = ChaCha8Rng::seed_from_u64(33);
        let (m, k, n) = (29, 13, 70);
        let a = randn(&mut rng, m * k, 1.0);
        let b = randn(&mut rng, k * n, 1.0);
        let pre = super::PackedRows::new(&a, m, k);
        for arch in crate::test_util::instruction_sets() {
            let r = super::block_rows(arch);
            for (row0, rows) in [(0, m), (0, 2 * r), (r, m - r), (3, 10), (0, 5)] {
                let rhs = super::Rhs::Matrix { b: &b, ldb: n };
                let a = &a[row0 * k..];
                let mut want = vec![f32::NAN; rows * n];
                let mut got = vec![f32::NAN; rows * n];
                super::sgemm_on(arch, a, None, rhs, &mut want, rows, k, n, false);
                let p = Some((&pre, row0));
                super::sgemm_on(arch, a, p, rhs, &mut got, rows, k, n, false);
                assert_eq!(
                    got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    "{arch:?}, rows {row0}..{}",
                    row0 + rows
                );
            }
        }
    }

    #[test]
    fn transpose_moves_every_element() {
        // Partial tiles both ways, one row or column, and (300 × 250) the parallel bands;
        // with a row stride ld above the columns kept (the weight gradient's padded rows).
        for (rows, cols, ld) in [
            (37, 70, 70),
            (1, 5, 5),
            (64, 32, 32),
            (3, 1, 1),
            (300, 250, 250),
            (300, 250, 256),
            (17, 33, 48),
        ] {
            let src: Vec<f32> = (0..rows * ld).map(|i| i as f32).collect();
            let t = if ld == cols {
                super::transpose(&src, rows, cols)
            } else {
                super::transpose_cols(&src, rows, ld, cols)
            };
            assert_eq!(t.len(), rows * cols);
            for r in 0..rows {
                for c in 0..cols {
                    assert_eq!(
                        t[c * rows + r],
                        src[r * ld + c],
                        "{rows}×{cols} ld {ld} ({r}, {c})"
                    );
                }
            }
        }
    }

    #[test]
    fn sgemm_matches_a_naive_product() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        // Shapes with and without 4-row / 16-column tails, and the network's own.
        for &(m, k, n) in &[
            (5, 7, 37),
            (8, 72, 1024),
            (1, 64, 40),
            (64, 576, 16),
            (3, 1, 2),
        ] {
            let a = randn(&mut rng, m * k, 1.0);
            let b = randn(&mut rng, k * n, 1.0);
            let mut out = vec![f32::NAN; m * n];
            crate::conv::sgemm(&a, &b, &mut out, m, k, n);
            for i in 0..m {
                for j in 0..n {
                    let want: f64 = (0..k)
                        .map(|q| a[i * k + q] as f64 * b[q * n + j] as f64)
                        .sum();
                    let got = out[i * n + j] as f64;
                    assert!(
                        (got - want).abs() < 1e-5 * (k as f64).sqrt() * (1.0 + want.abs()),
                        "{m}×{k}×{n} at ({i},{j}): {got} vs {want}"
                    );
                }
            }
        }
        Ok(())
    }

    /// Every instruction set, blocking and split gives the same bits: each element is one
    /// fused multiply-add chain over k in order.
    #[test]
    fn sgemm_gives_the_same_bits_on_every_instruction_set_and_split() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let arches = crate::test_util::instruction_sets();
        // Shapes below and above the split size, with row and column tails, and one row.
        for &(m, k, n) in &[
            (9, 13, 70),
            // One strip of columns: the rows of `a` read in place, not packed.
            (13, 40, 16),
            // Fewer than COL_SPLIT_MIN_COLS columns: halves of rows.
            (64, 576, 256),
            // More: halves of columns, each task all 64 (and 30) rows, written in place.
            (64, 576, 1024 + 24),
            (30, 200, 1100),
            (1, 64, 8192 + 7),
            (20, 300, 400),
            (1, 4096, 600),
            (1, 1 << 19, 5),
            (3, 5, 2),
            // A few rows, split by columns (the narrow layers in training).
            (8, 72, 4096 + 40),
        ] {
            let a = randn(&mut rng, m * k, 1.0);
            let b = randn(&mut rng, k * n, 1.0);
            let rhs = crate::conv::Rhs::Matrix { b: &b, ldb: n };
            let mut want = vec![f32::NAN; m * n];
            // The reference: one thread (no split), scalar.
            rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()?
                .install(|| {
                    crate::conv::sgemm_on(
                        pulp::Arch::Scalar,
                        &a,
                        None,
                        rhs,
                        &mut want,
                        m,
                        k,
                        n,
                        false,
                    )
                });
            for &arch in &arches {
                for threads in [1, 2] {
                    let mut got = vec![f32::NAN; m * n];
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()?
                        .install(|| {
                            crate::conv::sgemm_on(arch, &a, None, rhs, &mut got, m, k, n, true)
                        });
                    let same = got
                        .iter()
                        .zip(&want)
                        .all(|(g, w)| g.to_bits() == w.to_bits());
                    assert!(same, "{m}×{k}×{n} on {arch:?} with {threads} thread(s)");
                }
            }
        }
        // The shapes above cover both sides of the split size.
        const {
            assert!(9 * 13 * 70 < crate::conv::SPLIT_MACS);
            assert!(64 * 576 * 256 >= crate::conv::SPLIT_MACS);
            assert!(
                256 < crate::conv::COL_SPLIT_MIN_COLS && 1048 >= crate::conv::COL_SPLIT_MIN_COLS
            );
            assert!(30 * 200 * 1100 >= crate::conv::SPLIT_MACS);
            assert!(8 * 72 * 4096 >= crate::conv::SPLIT_MACS);
        }
        Ok(())
    }

    /// Which way a product running as two tasks is split: columns for few rows or many
    /// columns, rows otherwise.
    #[test]
    fn a_split_is_by_columns_for_few_rows_or_many_columns() {
        let b = vec![0f32; 4];
        let rhs = crate::conv::Rhs::Matrix { b: &b, ldb: 2 };
        let by_cols = |m, n| super::split_by_columns(8, m, n, &rhs);
        assert!(by_cols(8, 100));
        assert!(!by_cols(64, 256));
        assert!(by_cols(64, 1024));
        assert!(by_cols(512, 2048));
    }

    /// The gemm that reads the column matrix from the input (padded, phase-split; the
    /// indirect kernel where output rows are a vector wide, strips copied where not) gives
    /// the bits of `sgemm` of `im2col`, on every instruction set and thread count, for both
    /// layouts, a window of output rows, and row and column tails.
    #[test]
    fn column_free_gemm_gives_the_bits_of_gemm_of_im2col() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(26);
        let arches = crate::test_util::instruction_sets();
        // (B, C, H, W, k, stride, pad, C_out, output rows)
        for (b, c, h, w, k, stride, pad, m, oys) in [
            (1, 3, 13, 13, 3, 1, 1, 5, 0..13),
            (2, 8, 32, 32, 3, 1, 1, 8, 0..32),
            (1, 8, 32, 32, 3, 1, 1, 8, 5..19),
            (3, 4, 9, 11, 3, 2, 1, 20, 0..5),
            (2, 6, 16, 16, 1, 2, 0, 16, 0..8),
            (1, 1, 128, 128, 7, 4, 3, 8, 0..32),
            (1, 3, 40, 36, 7, 2, 3, 9, 3..20),
            (2, 2, 17, 23, 5, 3, 2, 4, 0..6),
            (1, 2, 6, 6, 3, 1, 0, 3, 0..4),
            // Above the split size: halves of columns (8 and 40 rows) and of rows (24 rows,
            // whose halves the indirect kernel reads in place).
            (4, 8, 32, 32, 3, 1, 1, 8, 0..32),
            (2, 16, 32, 32, 3, 1, 1, 40, 0..32),
            (2, 16, 32, 32, 3, 1, 1, 24, 0..32),
        ] {
            for channels_first in [false, true] {
                let g = super::Geometry {
                    b,
                    c,
                    h,
                    w,
                    k,
                    stride,
                    pad,
                    channels_first,
                };
                let x = randn(&mut rng, b * c * h * w, 1.0);
                let a = randn(&mut rng, m * g.rows(), 1.0);
                let (kr, n) = (g.rows(), b * oys.len() * g.out_hw().1);
                let mut cols = vec![0f32; kr * n];
                super::im2col_into(&g, &x, 0..c, oys.clone(), &mut cols);
                let mut want = vec![0f32; m * n];
                super::sgemm(&a, &cols, &mut want, m, kr, n);
                for &arch in &arches {
                    for threads in [1, 2] {
                        let mut got = vec![f32::NAN; m * n];
                        rayon::ThreadPoolBuilder::new()
                            .num_threads(threads)
                            .build()?
                            .install(|| {
                                super::ConvCols::with(g, &x, oys.clone(), |cc| {
                                    super::sgemm_cols(arch, &a, None, cc, &mut got, m, true)
                                })
                            });
                        assert!(
                            bits_of(&got) == bits_of(&want),
                            "{g:?} rows {oys:?}, {m} out on {arch:?}, {threads} thread(s)"
                        );
                    }
                }
            }
        }
        const { assert!(8 * 72 * 4 * 1024 >= crate::conv::SPLIT_MACS) };
        Ok(())
    }

    /// The product over wide output rows keeps the bits of the column product, for any
    /// rows of the output, any block of the weight rows (read from the packed weights at an
    /// offset), either layout of a batch, both splits and every vector instruction set.
    #[test]
    fn wide_product_gives_the_bits_of_the_column_product() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let arches: Vec<_> = crate::test_util::instruction_sets()
            .into_iter()
            .filter(|&a| super::lanes(a) > 1)
            .collect();
        // (B, C, H, W, k, stride, pad, C_out, output rows, output channels)
        for (b, c, h, w, k, stride, pad, co, oys, chans) in [
            (1, 64, 4, 4, 3, 1, 1, 64, 0..4, 0..64),
            (13, 32, 8, 8, 3, 1, 1, 32, 0..8, 0..32),
            (1, 32, 8, 8, 3, 2, 1, 64, 0..4, 0..64),
            (2, 16, 8, 8, 1, 2, 0, 32, 0..4, 0..32),
            (1, 8, 16, 16, 3, 2, 1, 16, 0..8, 0..16),
            (3, 5, 7, 9, 3, 1, 1, 13, 2..6, 3..13),
            (1, 4, 9, 11, 5, 2, 2, 7, 1..4, 0..7),
            (1, 64, 8, 8, 3, 1, 1, 48, 3..8, 24..48),
            // Large enough to split by weight rows.
            (1, 512, 4, 4, 3, 1, 1, 512, 0..4, 0..512),
        ] {
            for channels_first in [false, true] {
                let g = super::Geometry {
                    b,
                    c,
                    h,
                    w,
                    k,
                    stride,
                    pad,
                    channels_first,
                };
                let x = randn(&mut rng, b * c * h * w, 1.0);
                let wv = randn(&mut rng, co * g.rows(), 1.0);
                let conv = super::InferConv::new(wv.clone(), None, (co, c, k), stride, pad);
                let m = chans.len();
                let n = b * oys.len() * g.out_hw().1;
                let weights = &wv[chans.start * g.rows()..chans.end * g.rows()];
                let mut want = vec![0f32; m * n];
                super::ConvCols::with(g, &x, oys.clone(), |cc| {
                    super::sgemm_cols(arches[0], weights, None, cc, &mut want, m, false)
                });
                for &arch in &arches {
                    for (threads, split) in [(1, false), (2, false), (2, true)] {
                        let mut got = vec![f32::NAN; m * n];
                        rayon::ThreadPoolBuilder::new()
                            .num_threads(threads)
                            .build()?
                            .install(|| {
                                conv.product_wide(
                                    arch,
                                    g,
                                    &x,
                                    oys.clone(),
                                    chans.clone(),
                                    &mut got,
                                    split,
                                )
                            });
                        assert!(
                            bits_of(&got) == bits_of(&want),
                            "{g:?} rows {oys:?} channels {chans:?} on {arch:?}, {threads} thread(s)"
                        );
                    }
                }
            }
        }
        const { assert!(512 * 4608 * 16 >= crate::conv::SPLIT_MACS) };
        Ok(())
    }

    /// A strided 1×1 convolution's product through its gathered pixels keeps the bits of
    /// the column product through the phase split, for any rows and channels of the
    /// output, either layout, stride 2 to 4 and both splits (on the instruction set the
    /// process runs on; the column product gives the same bits on each).
    #[test]
    fn strided_1x1_product_gives_the_bits_of_the_column_product() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(37);
        // (B, C, H, W, stride, C_out, output rows, output channels)
        for (b, c, h, w, stride, co, oys, chans) in [
            (1, 8, 32, 32, 2, 16, 0..16, 0..16),
            (13, 32, 8, 8, 2, 64, 0..4, 0..64),
            (2, 5, 9, 11, 2, 7, 1..4, 2..7),
            (3, 4, 13, 10, 3, 6, 0..5, 0..6),
            (1, 3, 16, 16, 4, 5, 1..3, 0..5),
            // No output rows, and no images.
            (2, 3, 8, 8, 2, 4, 2..2, 0..4),
            (0, 3, 8, 8, 2, 4, 0..4, 0..4),
            // Large enough to run as two tasks.
            (64, 16, 16, 16, 2, 32, 0..8, 0..32),
        ] {
            for channels_first in [false, true] {
                let g = super::Geometry {
                    b,
                    c,
                    h,
                    w,
                    k: 1,
                    stride,
                    pad: 0,
                    channels_first,
                };
                let x = randn(&mut rng, b * c * h * w, 1.0);
                let wv = randn(&mut rng, co * c, 1.0);
                let conv = super::InferConv::new(wv.clone(), None, (co, c, 1), stride, 0);
                let m = chans.len();
                let n = b * oys.len() * g.out_hw().1;
                let weights = &wv[chans.start * c..chans.end * c];
                let arch = crate::simd::arch();
                let mut want = vec![0f32; m * n];
                super::ConvCols::with(g, &x, oys.clone(), |cc| {
                    super::sgemm_cols(arch, weights, None, cc, &mut want, m, false)
                });
                for (threads, split) in [(1, false), (2, true)] {
                    let mut got = vec![f32::NAN; m * n];
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()?
                        .install(|| {
                            conv.product_into(g, &x, oys.clone(), chans.clone(), &mut got, split)
                        });
                    assert!(
                        bits_of(&got) == bits_of(&want),
                        "{g:?} rows {oys:?} channels {chans:?} on {arch:?}, {threads} thread(s)"
                    );
                }
            }
        }
        const { assert!(64 * 16 * 32 * 8 * 8 >= crate::conv::SPLIT_MACS) };
        Ok(())
    }

    #[test]
    fn weight_gradient_is_one_chain_per_weight_on_every_path() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(27);
        let arches = crate::test_util::instruction_sets();
        // (B, C, H, W, k, stride, pad, C_out)
        for (b, c, h, w, k, stride, pad, co) in [
            (2, 3, 13, 13, 3, 1, 1, 5),
            (3, 4, 9, 11, 3, 2, 1, 20),
            (2, 6, 16, 16, 1, 2, 0, 16),
            (1, 1, 64, 64, 7, 4, 3, 8),
            (2, 2, 17, 23, 5, 3, 2, 33),
            (1, 2, 6, 6, 3, 1, 0, 3),
            // Enough output channels for the gathered walk (at least 8 vectors: 64 with
            // AVX2, 128 with AVX-512), with a one-vector tail, stride 1 and 2.
            (2, 4, 8, 8, 3, 1, 1, 88),
            (1, 3, 6, 7, 3, 2, 1, 136),
            // Above the split size: two tasks by rows of dwᵀ.
            (4, 8, 32, 32, 3, 1, 1, 8),
        ] {
            for channels_first in [false, true] {
                let g = super::Geometry {
                    b,
                    c,
                    h,
                    w,
                    k,
                    stride,
                    pad,
                    channels_first,
                };
                let (rows, n) = (g.rows(), g.cols());
                let x = randn(&mut rng, b * c * h * w, 1.0);
                let dy = randn(&mut rng, co * n, 1.0);
                let mut cols = vec![0f32; rows * n];
                super::im2col_into(&g, &x, 0..c, 0..g.out_hw().0, &mut cols);
                let mut want = vec![0f32; co * rows];
                for o in 0..co {
                    for r in 0..rows {
                        let mut acc = 0f32;
                        for j in 0..n {
                            acc = cols[r * n + j].mul_add(dy[o * n + j], acc);
                        }
                        want[o * rows + r] = acc;
                    }
                }
                for &arch in &arches {
                    for block in [1, 7, 64, 128, 1024, usize::MAX] {
                        for threads in [1, 2] {
                            let got = rayon::ThreadPoolBuilder::new()
                                .num_threads(threads)
                                .build()?
                                .install(|| super::weight_grad(arch, g, &x, &dy, co, block, true));
                            assert!(
                                bits_of(&got) == bits_of(&want),
                                "{g:?}, {co} out on {arch:?}, blocks of {block}, {threads} thread(s)"
                            );
                        }
                    }
                }
            }
        }
        const { assert!(8 * 72 * 4 * 1024 >= crate::conv::SPLIT_MACS) };
        Ok(())
    }

    fn bits_of(v: &[f32]) -> Vec<u32> {
        v.iter().map(|f| f.to_bits()).collect()
    }

    /// The padded phase split of an input (one thread, and split by planes on two) is the
    /// definition: phase (py, px) of plane p at (qy, qx) holds x[p, qy·st + py − pad,
    /// qx·st + px − pad], zero outside the input; every stride the networks use, odd sizes
    /// (partial groups at the row ends), and whatever the buffer held before.
    #[test]
    fn phase_split_is_the_padded_input_on_any_thread_count() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(30);
        // 33 × 35 planes are split row by row, the small ones through a gather map.
        let cases = [(1, 1, 3), (2, 1, 3), (2, 0, 1), (3, 2, 5), (4, 3, 7)]
            .into_iter()
            .flat_map(|c| [(c, 33, 35), (c, 4, 5), (c, 7, 6)])
            .chain([((1, 1, 3), 8, 8), ((2, 1, 3), 32, 32), ((2, 1, 3), 31, 33)]);
        for ((st, pad, k), h, w) in cases {
            let (b, c) = (4, 4);
            let g = super::Geometry {
                b,
                c,
                h,
                w,
                k,
                stride: st,
                pad,
                channels_first: true,
            };
            let x = randn(&mut rng, b * c * h * w, 1.0);
            let (hq, wq) = super::ConvCols::phase_hw(&g);
            let mut want = vec![0f32; b * c * st * st * hq * wq];
            for (p, out) in want.chunks_exact_mut(st * st * hq * wq).enumerate() {
                for (i, v) in out.iter_mut().enumerate() {
                    let (phase, q) = (i / (hq * wq), i % (hq * wq));
                    let yp = (q / wq) * st + phase / st;
                    let xp = (q % wq) * st + phase % st;
                    if (pad..pad + h).contains(&yp) && (pad..pad + w).contains(&xp) {
                        *v = x[p * h * w + (yp - pad) * w + xp - pad];
                    }
                }
            }
            for threads in [1, 2] {
                let got = crate::test_util::on_threads(threads, || {
                    let mut buf = vec![f32::NAN; want.len()];
                    super::ConvCols::split_into(&g, &x, &mut buf);
                    Ok(buf)
                })?;
                assert!(
                    bits_of(&got) == bits_of(&want),
                    "stride {st}, pad {pad}, {h} × {w}, {threads} thread(s)"
                );
            }
        }
        Ok(())
    }

    #[test]
    fn split_im2col_equals_the_serial_one() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(25);
        for (c, h, k, stride) in [(7, 64, 3, 1), (64, 32, 3, 2), (3, 128, 7, 4)] {
            let g = super::Geometry {
                b: 1,
                c,
                h,
                w: h,
                k,
                stride,
                pad: k / 2,
                channels_first: false,
            };
            let x = randn(&mut rng, c * h * h, 1.0);
            let mut par = vec![0f32; g.rows() * g.cols()];
            rayon::ThreadPoolBuilder::new()
                .num_threads(2)
                .build()?
                .install(|| super::im2col_par_into(&g, &x, &mut par));
            assert!(par == super::im2col(&g, &x), "c {c}, h {h}, k {k}/{stride}");
        }
        Ok(())
    }

    /// The column matrix of a channels-first input is that of the batch-first one.
    #[test]
    fn channels_first_im2col_equals_the_batch_first_one() -> R {
        let mut rng = ChaCha8Rng::seed_from_u64(27);
        for (b, c, h, k, stride) in [(3, 4, 9, 3, 1), (2, 5, 12, 3, 2), (4, 1, 16, 7, 4)] {
            let g = super::Geometry {
                b,
                c,
                h,
                w: h,
                k,
                stride,
                pad: k / 2,
                channels_first: false,
            };
            let x = randn(&mut rng, b * c * h * h, 1.0);
            let x_cf = super::to_channels_first(&x, b, c, h * h);
            let g_cf = super::Geometry {
                channels_first: true,
                ..g
            };
            assert!(super::im2col(&g_cf, &x_cf) == super::im2col(&g, &x));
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
            let g = super::Geometry {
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
            let g = super::Geometry {
                b,
                c,
                h,
                w,
                k,
                stride: 1,
                pad: k / 2,
                channels_first: true,
            };
            assert!(super::input_grad_as_conv(&g));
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
        let g = super::Geometry {
            b: 2,
            c: 8,
            h: 4,
            w: 4,
            k: 3,
            stride: 1,
            pad: 1,
            channels_first: true,
        };
        assert!(!super::input_grad_as_conv(&g));
        assert!(!super::input_grad_as_conv(&super::Geometry {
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
            let g = super::Geometry {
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
            let lhs: f64 = super::im2col(&g, &x)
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
            let conv = crate::conv::InferConv::new(
                wv.clone(),
                Some(bias.clone()),
                (co, c, k),
                stride,
                pad,
            );
            let got = conv.forward(&x)?;
            // Every split gives the same bits as one thread.
            let serial = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()?
                .install(|| conv.forward(&x))?;
            assert!(bits(&got)? == bits(&serial)?, "split conv {b}×{c}×{h}×{w}");
            let fused = conv.forward_relu(&x)?;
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
        let conv = crate::conv::InferConv::new(vec![0.0; 9], None, (1, 1, 3), 1, 1);
        assert!(conv
            .forward(&Tensor::zeros(
                (1, 2, 4, 4),
                candle_core::DType::F32,
                &Device::Cpu
            )?)
            .is_err());
        Ok(())
    }
}
