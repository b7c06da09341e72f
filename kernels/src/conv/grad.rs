//! The training convolution's gradients: the input gradient (col2im of the column gradient,
//! per-channel blocks, or a convolution of the output gradient) and the weight gradient.

use super::{ConvCols, Geometry};
use crate::gemm::micro::{load, store};
use crate::gemm::pack::block_heights;
use crate::gemm::{first_half_rows, worth_two_tasks, OutRows, Rhs, Sgemm};
use crate::layout::{add_run, transpose_cols};
use crate::scratch::with_scratch;
use crate::simd::lanes;

/// Whether the input gradient of a training convolution (geometry `g`) is computed as a
/// convolution of its output gradient (`input_grad_conv`): a stride-1, "same"-padded
/// layer on maps of at least 8 × 8 pixels. There the column gradient `Wᵀ·dy` is `C·k²` rows
/// of `B·H·W` columns, a short product (`C_out` deep) written whole and read back by col2im
/// (72 MiB for the paper-width network's first stage at batch 32), or, for narrow layers,
/// `InputGrad`'s per-channel products only `k²` rows tall. Measured at batch 32 (two
/// threads, AVX2): the default network's 8-, 16- and 32-channel layers 2–3× faster, the
/// paper width's 64 and 128 channels 1.5–2×, 256 channels on 8 × 8 the same; on 4 × 4 maps
/// the column path stays faster.
pub fn input_grad_as_conv(g: &Geometry) -> bool {
    g.channels_first && g.stride == 1 && 2 * g.pad + 1 == g.k && g.h >= 8 && g.w >= 8
}

/// Output channels up to which the input gradient is `InputGrad`'s blocks; above, the
/// column gradient is whole (one `sgemm`, whose row blocks reuse each strip of `dy` better
/// once the products' inner dimension, `C_out`, is long) and col2im'd.
pub const INPUT_GRAD_MAX_C_OUT: usize = 32;

/// Columns (output pixels) per block of the input gradient, about: whole images.
pub(crate) const INPUT_GRAD_BLOCK_COLS: usize = 2048;

/// Pixels per block of [`WeightGrad`] for `co` output channels: about 256 KiB of `dyᵀ`
/// (1024 pixels up to 64 channels, 128 at 512), so the block stays in L2 while every row
/// block walks it. A fixed 1024 pixels overflowed L2 from 128 channels on and left the
/// paper-width network's stage-3 weight gradient at 75 GFLOP/s (97 with 256 pixels; two
/// threads, AVX2, batch 32).
pub(crate) fn weight_grad_block_pixels(co: usize) -> usize {
    const DYT_FLOATS: usize = 1 << 16;
    (DYT_FLOATS / co.max(1)).clamp(128, 1024)
}

/// [`WeightGrad`] on `arch`, `block` pixels at a time; `split`: whether a large product may
/// run as two tasks.
pub(crate) fn weight_grad(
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
pub(crate) struct WeightGradRows<'a> {
    pub(crate) xq: &'a [f32],
    pub(crate) offs: &'a [usize],
    pub(crate) runs: &'a [(usize, usize, usize)],
    pub(crate) dyt: &'a [f32],
    pub(crate) cop: usize,
    pub(crate) block: usize,
    pub(crate) out: &'a mut [f32],
}

impl pulp::WithSimd for WeightGradRows<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        crate::by_block_rows!(weight_grad_rows::<S>(simd, self))
    }
}

#[inline(always)]
pub(crate) fn weight_grad_rows<S: pulp::Simd, const R: usize>(simd: S, w: WeightGradRows<'_>) {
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
pub(crate) fn weight_grad_block<S: pulp::Simd, const R: usize>(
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
pub(crate) fn weight_grad_step<S: pulp::Simd, const R: usize>(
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

/// col2im: the column matrix `cols [C·k², B·H_o·W_o]` scattered and added into an input
/// gradient laid out as `g` says (`[B, C, H, W]`, or `[C, B, H, W]` channels first). A large
/// one (from `COL2IM_SPLIT_MIN` values) is split into halves of the channels (channels
/// first) or of the images on the rayon pool. Each element sums its kernel taps in the same
/// order however the work is split, so the values do not depend on the thread count.
pub fn col2im(g: &Geometry, cols: &[f32]) -> Vec<f32> {
    let g = *g;
    let plane = g.h * g.w;
    let mut out = vec![0f32; g.b * g.c * plane];
    let (st, ho, ncols) = (g.stride, g.out_hw().0, g.cols());
    // The images `imgs` and the channels `chans` into `out`, which starts at plane
    // `start` of the output.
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
    let large = cols.len() >= COL2IM_SPLIT_MIN && rayon::current_num_threads() >= 2;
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
    out
}

/// Values of a column matrix from which [`col2im`] (and [`super::im2col_par_into`]) split
/// into two tasks (512 KiB of f32).
pub(crate) const COL2IM_SPLIT_MIN: usize = 1 << 17;

/// `w [C_out, C, k, k]` flipped and its channels swapped, `w'[c, o, ky, kx] = w[o, c, k−1−ky,
/// k−1−kx]` (`[C, C_out, k, k]`): the kernel of the input gradient as a convolution.
pub fn flipped_kernel(w: &[f32], co: usize, c: usize, k: usize) -> Vec<f32> {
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
    wf
}

/// (`Wᵀ [C·k², C_out]`, `dy [C_out, B·H_o·W_o]`) → `dx [C, B, H, W]`: the training
/// convolution's input gradient, col2im of `Wᵀ·dy`, channels first (`g.channels_first`),
/// without that column matrix ever whole. For each input channel and image, its k² rows over
/// that image's columns go into a small block reused from call to call (one sgemm), which is
/// scattered into dx at once while it is in cache. Each element of dx sums its kernel taps in
/// the same order however the channels are split between threads. `dy` holds
/// `co · g.cols()` values.
pub fn input_grad_blocks(g: &Geometry, wt: &[f32], dy: &[f32], co: usize) -> Vec<f32> {
    use rayon::prelude::*;
    let g = *g;
    let (ho, wo) = g.out_hw();
    let (l, kk, plane, n) = (ho * wo, g.k * g.k, g.h * g.w, g.cols());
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
    dx
}

/// (x `[C, B, H, W]`, dy `[C_out, B·H_o·W_o]`) → `dw [C_out, C·k²]`: the training
/// convolution's weight gradient (`weight_grad` on the active instruction set, blocks of
/// `weight_grad_block_pixels`, split into two tasks when large).
pub fn weight_gradient(g: &Geometry, x: &[f32], dy: &[f32], co: usize) -> Vec<f32> {
    let block = weight_grad_block_pixels(co);
    weight_grad(crate::simd::arch(), *g, x, dy, co, block, true)
}
