//! [`ConvCols`]: the column matrix of a convolution read strip by strip from a padded,
//! phase-split copy of its input.

use super::wide::WIDE_MARGIN;
use super::{Geometry, GATHER_MAX_PLANE, GATHER_MAX_PLANE_STRIDED, SPLIT_COPY_MIN};
use crate::layout::{copy_run, every_step};
use crate::scratch::with_scratch;

/// The column matrix `[C·k·k, B·|oys|·W_o]` of a convolution's input (geometry `g`, the
/// output rows `oys` of each image), as [`im2col_into`] would write it, read strip by strip
/// from a zero-padded copy of the input split into its `stride²` phases (the pixels whose
/// padded row and column are `(py, px)` modulo the stride): every run of a strip is then a
/// contiguous copy, whatever the stride. A stride-1 convolution without padding reads the
/// input as it is.
pub(crate) struct ConvCols<'a> {
    pub(crate) g: Geometry,
    /// Per input plane (in the input's order of planes), `stride²` phases of `hq × wq`.
    pub(crate) xq: &'a [f32],
    pub(crate) hq: usize,
    pub(crate) wq: usize,
    pub(crate) oy0: usize,
    pub(crate) rows: usize,
}

impl<'a> ConvCols<'a> {
    /// Rows and columns of one phase plane.
    pub(crate) fn phase_hw(g: &Geometry) -> (usize, usize) {
        (
            (g.h + 2 * g.pad).div_ceil(g.stride),
            (g.w + 2 * g.pad).div_ceil(g.stride),
        )
    }

    /// Whether the input is read as it is.
    pub(crate) fn direct(g: &Geometry) -> bool {
        g.pad == 0 && g.stride == 1
    }

    /// Write the padded phases of `x` into `buf`, the padding too, so `buf` may hold
    /// anything. A large input (a training batch) is split by planes across the rayon
    /// pool: it is a copy, the same values however it is split.
    pub(crate) fn split_into(g: &Geometry, x: &[f32], buf: &mut [f32]) {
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
    pub(crate) fn gather_map(g: &Geometry) -> Vec<u32> {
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
    pub(crate) fn split_plane(g: &Geometry, src: &[f32], dst: &mut [f32]) {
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
    pub(crate) fn with_margin<T>(
        g: Geometry,
        x: &[f32],
        oys: std::ops::Range<usize>,
        f: impl FnOnce(&ConvCols<'_>) -> T,
    ) -> T {
        assert!(!Self::direct(&g), "a direct geometry has no phase buffer");
        Self::with_phases(g, x, oys, WIDE_MARGIN, f)
    }

    /// Run `f` on the column matrix of `x` for the output rows `oys`.
    pub(crate) fn with<T>(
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
    pub(crate) fn with_phases<T>(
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
    pub(crate) fn offsets(&self) -> Vec<usize> {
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
    pub(crate) fn run(&self, c: usize, end: usize) -> (usize, usize) {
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
    pub(crate) fn image_stride(&self) -> usize {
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
    pub(crate) fn fill(&self, c0: usize, width: usize, dst: &mut [f32]) {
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
