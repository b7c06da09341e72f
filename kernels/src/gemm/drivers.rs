//! The gemm drivers: the column strips of the right operand, copied or read in place, and
//! the row blocks of the left walked over each.

use super::micro::{row_blocks, strip_block, strip_blocks};
use super::pack::RowPanels;
use super::{Rhs, Sgemm, WHOLE_RHS_MAX};

impl pulp::WithSimd for Sgemm<'_> {
    type Output = ();
    // inline(always) so the kernel is compiled inside pulp's `#[target_feature]` wrapper.
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        let lanes = S::F32_LANES;
        if self.b.read_in_place(lanes, self.m) {
            crate::by_block_rows!(gemm_indirect::<S>(simd, self))
        } else {
            crate::by_block_rows!(gemm_strips::<S>(simd, self))
        }
    }
}

#[inline(always)]
pub(crate) fn gemm_strips<S: pulp::Simd, const R: usize>(simd: S, g: Sgemm<'_>) {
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
pub(crate) fn gemm_indirect<S: pulp::Simd, const R: usize>(simd: S, g: Sgemm<'_>) {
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
