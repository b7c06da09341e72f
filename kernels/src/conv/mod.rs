//! Convolutions as gemms over `x [B, C, H, W]` (or channels first, `[C, B, H, W]`) and
//! `w [C_out, C, k, k]`, output `[B, C_out, H_o, W_o]` with `H_o = (H + 2·pad − k)/stride + 1`:
//! the geometry, the column matrix (`[C·k·k, B·H_o·W_o]`: written whole by [`im2col_par_into`]
//! or read from a padded, phase-split copy of the input by `ConvCols`, never written),
//! the gradients ([`grad`]) and inference ([`InferConv`]).

mod cols;
pub mod grad;
mod infer;
mod wide;

pub(crate) use cols::ConvCols;
pub use infer::InferConv;
pub(crate) use wide::WideGemm;

use crate::gemm::{sgemm_on, PackedRows, Rhs};
use crate::layout::every_step;
use crate::scratch::with_scratch;

/// A convolution's shapes: `b` images of `c` channels of `h × w` pixels, a square `k × k`
/// kernel, its stride and zero padding.
#[derive(Debug, Clone, Copy)]
pub struct Geometry {
    /// Images.
    pub b: usize,
    /// Input channels.
    pub c: usize,
    /// Input rows.
    pub h: usize,
    /// Input columns.
    pub w: usize,
    /// Kernel side.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on every side.
    pub pad: usize,
    /// Whether the input is laid out `[C, B, H, W]` (the training layout) rather than
    /// `[B, C, H, W]`. The column matrix is the same either way.
    pub channels_first: bool,
}

impl Geometry {
    /// Where the plane of image `b`, input channel `ci` starts in the input.
    #[inline]
    pub(crate) fn plane(&self, b: usize, ci: usize) -> usize {
        let i = if self.channels_first {
            ci * self.b + b
        } else {
            b * self.c + ci
        };
        i * self.h * self.w
    }

    /// The output size `(H_o, W_o)`.
    pub fn out_hw(&self) -> (usize, usize) {
        (
            (self.h + 2 * self.pad - self.k) / self.stride + 1,
            (self.w + 2 * self.pad - self.k) / self.stride + 1,
        )
    }
    /// Rows of the column matrix, `C·k·k`.
    pub fn rows(&self) -> usize {
        self.c * self.k * self.k
    }
    /// Columns of the column matrix, `B·H_o·W_o`.
    pub fn cols(&self) -> usize {
        let (ho, wo) = self.out_hw();
        self.b * ho * wo
    }

    /// For output column index `ox` in `0..wo`, the range where the input column
    /// `ox·stride + kx − pad` lies inside `0..w`.
    #[inline]
    pub(crate) fn valid_ox(&self, kx: usize, wo: usize) -> (usize, usize) {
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
    pub(crate) fn runs(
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

/// The column matrix `[C·k·k, B·H_o·W_o]` of `x` (zero where the kernel overhangs).
#[cfg(test)]
pub(crate) fn im2col(g: &Geometry, x: &[f32]) -> Vec<f32> {
    let mut out = vec![0f32; g.rows() * g.cols()];
    im2col_into(g, x, 0..g.c, 0..g.out_hw().0, &mut out);
    out
}

/// `im2col` into a zeroed `out`, split by input channel between two tasks on the rayon
/// pool when the column matrix is large (the paper-width network's reach 2.4 MB): the same
/// values.
pub fn im2col_par_into(g: &Geometry, x: &[f32], out: &mut [f32]) {
    let ho = g.out_hw().0;
    if g.rows() * g.cols() < grad::COL2IM_SPLIT_MIN || g.c < 2 || rayon::current_num_threads() < 2 {
        return im2col_into(g, x, 0..g.c, 0..ho, out);
    }
    let c1 = g.c / 2;
    let (o1, o2) = out.split_at_mut(c1 * g.k * g.k * g.cols());
    rayon::join(
        || im2col_into(g, x, 0..c1, 0..ho, o1),
        || im2col_into(g, x, c1..g.c, 0..ho, o2),
    );
}

/// Whether `g` is a 1×1 convolution with a stride above 1 and no padding (a downsample),
/// whose column matrix [`conv_product`] gathers ([`subsample_into`]).
pub(crate) fn strided_1x1(g: &Geometry) -> bool {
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
pub(crate) fn conv_product(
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
pub(crate) fn subsample_into(
    g: &Geometry,
    x: &[f32],
    oys: std::ops::Range<usize>,
    out: &mut [f32],
) {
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
pub(crate) fn im2col_into(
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

/// `out [M, N] = a [M, K] · cols [K, N]` for the column matrix `cols` of a convolution,
/// without writing it: the same values as [`sgemm`] of it.
pub(crate) fn sgemm_cols(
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

/// Input values from which [`ConvCols::split_into`] copies on more than one thread (64 KiB
/// of f32: a batch-1 inference layer stays on one).
pub(crate) const SPLIT_COPY_MIN: usize = 1 << 14;

/// The largest input plane (H·W) that [`ConvCols::split_into`] splits through a gather map
/// ([`ConvCols::gather_map`]) with a stride above 1, and with stride 1: the row-by-row
/// copy's work per row (a strided plane's `stride²` phase rows per input row, each a few
/// values) outweighed the copying. In a default-width training step the strided splits of
/// 8×8 to 32×32 planes took 1.7–4.5 ns a value and the stride-1 one of 4×4 planes 2.8 ns;
/// 32×32 planes at stride 1, row by row, 0.45 ns.
pub(crate) const GATHER_MAX_PLANE_STRIDED: usize = 32 * 32;
pub(crate) const GATHER_MAX_PLANE: usize = 8 * 8;

/// The training convolution's forward product: `w [C_out, C·k²]` (`co` rows) times the
/// column matrix of `x` (geometry `g`) → `[C_out, B·H_o·W_o]`, the column matrix read from
/// the input (`ConvCols`), a large product split into two tasks.
pub fn forward(g: &Geometry, x: &[f32], w: &[f32], co: usize) -> Vec<f32> {
    let ho = g.out_hw().0;
    let mut out = vec![0f32; co * g.cols()];
    let arch = crate::simd::arch();
    conv_product(arch, *g, x, 0..ho, (w, None), &mut out, co, true);
    out
}
