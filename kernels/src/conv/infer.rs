//! [`InferConv`]: an inference convolution, its weights packed once, bias and ReLU in the
//! same pass.

use super::{conv_product, strided_1x1, ConvCols, Geometry, WideGemm};
use crate::gemm::{first_half_rows, worth_two_tasks, PackedRows};
use crate::scratch::with_wide_scratch;
use crate::simd::lanes;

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
    /// Output channels.
    pub c_out: usize,
    /// Input channels.
    pub c_in: usize,
    pub(crate) k: usize,
    pub(crate) stride: usize,
    pub(crate) pad: usize,
    /// `w` packed for the kernels once, at construction.
    pub(crate) pre: PackedRows,
}

impl InferConv {
    /// Weights `w [C_out, C_in·k·k]` (row-major), optional bias `[C_out]`, zero padding `pad`.
    pub fn new(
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
    pub(crate) fn wide(&self, g: &Geometry, arch: pulp::Arch) -> bool {
        let l = lanes(arch);
        l > 1 && !ConvCols::direct(g) && !strided_1x1(g) && g.out_hw().1 <= l
    }

    /// Output rows `oys` of output channels `chans` (all the images of `g`) into `out
    /// [|chans|, B·|oys|·W_o]`, no bias; `split`: a large product may run as two tasks.
    pub(crate) fn product_into(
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
    pub(crate) fn product_wide(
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
    pub(crate) fn geometry(&self, h: usize, w: usize) -> Geometry {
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
    pub fn out_hw(&self, h: usize, w: usize) -> (usize, usize) {
        self.geometry(h, w).out_hw()
    }

    /// The output rows `oys` of the output channels `chans` of one image `x [C_in, h, w]`,
    /// as `[|chans|, |oys|, W_o]` into `out`, bias added, on this thread: the same values as
    /// those of [`Self::forward_images`].
    pub fn rows_into(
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
    pub(crate) fn add_bias(&self, out: &mut [f32], n: usize, chans: std::ops::Range<usize>) {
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
    /// [`Self::forward_images`], image for image.
    pub fn forward_channels_first_into(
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

    /// `x [B, C_in, H, W]` (`b` images of `h × w`) → `[B, C_out, H_o, W_o]`, bias added, and
    /// the ReLU when `relu`. One image with more pixels than output channels runs as two
    /// tasks, each half the output rows (its own column matrix, all the weights: a split of
    /// the weight rows would read all of them twice); a batch, image by image on the pool.
    pub fn forward_images(
        &self,
        x: &[f32],
        (b, h, w): (usize, usize, usize),
        relu: bool,
    ) -> Vec<f32> {
        let g = self.geometry(h, w);
        let (ho, wo) = g.out_hw();
        let (img_in, img_out) = (self.c_in * h * w, self.c_out * ho * wo);
        let mut out = vec![0f32; b * img_out];
        // The bias, then the ReLU (if any): as adding the bias and a separate `relu()`.
        let add_bias = |o: &mut [f32], width: usize| {
            self.add_bias(o, width, 0..self.c_out);
            if relu {
                o.iter_mut().for_each(|v| *v = v.max(0.0));
            }
        };
        let one = |(xi, oi): (&[f32], &mut [f32])| {
            self.product_into(g, xi, 0..ho, 0..self.c_out, oi, true);
            add_bias(oi, ho * wo);
        };
        let macs = self.c_out * g.rows() * ho * wo;
        let split = worth_two_tasks(macs);
        if b == 1 && split && ho * wo >= self.c_out && ho >= 2 {
            let half = |oys: std::ops::Range<usize>| {
                let mut o = vec![0f32; self.c_out * oys.len() * wo];
                self.rows_into(x, (h, w), oys, 0..self.c_out, &mut o);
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
        out
    }
}
