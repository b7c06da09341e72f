//! Layout helpers: channels-first rearrangement, tiled transposes, and the short copies and
//! strided reads the gemm and convolution kernels are built from.

/// `x [B, C, P]` (P values per image and channel: a plane, or 1) rearranged channels first,
/// `[C, B, P]`: the training layout.
pub fn to_channels_first(x: &[f32], b: usize, c: usize, plane: usize) -> Vec<f32> {
    let mut t = vec![0f32; x.len()];
    for (i, src) in x.chunks_exact(plane).enumerate() {
        let (bi, ci) = (i / c, i % c);
        let dst = (ci * b + bi) * plane;
        t[dst..dst + plane].copy_from_slice(src);
    }
    t
}

/// Values of a transpose from which [`transpose_cols`] runs its bands on the rayon pool
/// (256 KiB of f32).
const TRANSPOSE_SPLIT_MIN: usize = 1 << 16;

/// `src [rows, cols]` (row-major) transposed, `[cols, rows]`.
pub fn transpose(src: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    transpose_cols(src, rows, cols, cols)
}

/// The first `cols` columns of `src [rows, ld]` (row-major, `ld ≥ cols`) transposed,
/// `[cols, rows]`, in 16 × 16 tiles through a local buffer, so that every cache line of a
/// tile, read or written, is touched once: with power-of-two strides (a 4608 × 512 weight
/// gradient's rows are 2 KiB apart, its columns 18 KiB) the lines of a tile fall in one or
/// two L1 sets, and a walk that came back to them found them evicted (4608 × 512: 8.6 ms
/// element by element, 5.8 ms in 32 × 32 tiles, one thread, AVX2 EPYC). Bands of 16
/// output rows run in parallel on the rayon pool for large matrices.
pub(crate) fn transpose_cols(src: &[f32], rows: usize, ld: usize, cols: usize) -> Vec<f32> {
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
    if rows * cols >= TRANSPOSE_SPLIT_MIN {
        dst.par_chunks_mut(T * rows).enumerate().for_each(band);
    } else {
        dst.chunks_mut(T * rows).enumerate().for_each(band);
    }
    dst
}

/// `out[start + i·stride] += src[i]` for every i: one run of col2im's scatter-add.
#[inline(always)]
pub(crate) fn add_run(out: &mut [f32], start: usize, stride: usize, src: &[f32]) {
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

/// `dst.copy_from_slice(src)`, without a call to `memcpy` for the strips' usual lengths
/// (one or two vectors).
#[inline(always)]
pub(crate) fn copy_run(dst: &mut [f32], src: &[f32]) {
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

/// `dst[j] = src[j·step]` for every j of `dst`: [`every_nth`] for the strides 2 and 4,
/// whose loops have the stride as a constant.
#[inline]
pub(crate) fn every_step(step: usize, dst: &mut [f32], src: &[f32]) {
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
pub(crate) fn every_nth<const N: usize>(dst: &mut [f32], src: &[f32]) {
    let mut groups = src.chunks_exact(N);
    let n = dst.len().min(groups.len());
    for (o, g) in dst[..n].iter_mut().zip(&mut groups) {
        *o = g[0];
    }
    if let (Some(o), Some(&v)) = (dst.get_mut(n), groups.remainder().first()) {
        *o = v;
    }
}
