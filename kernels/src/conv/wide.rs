//! [`WideGemm`]: a convolution's product over output rows as wide as its phase planes.

use super::ConvCols;
use crate::gemm::micro::row_blocks;
use crate::gemm::pack::RowPanels;
use crate::gemm::{OutRows, PackedRows};

/// Values past the phase planes that [`WideGemm`] may read (and drop): an image's last
/// vector ends less than a vector past its `rows·wq` columns, and a row of the column matrix
/// starts up to `(k − 1)/stride` values into its phase row.
pub(crate) const WIDE_MARGIN: usize = 64;

/// A convolution's product over "wide" output rows: each output row is computed at the
/// width `wq` of the input's padded phase planes instead of `W_o`, so every row of the
/// column matrix, over all of an image's output rows, is one contiguous run of the phase
/// plane, and the kernel loads it in place as whole vectors with nothing copied (the
/// `wq − W_o` extra columns of each row read the padding and the next row, and are
/// dropped). For maps narrower than a vector (the 4 × 4 and 8 × 8 stages), where a strip
/// of the column matrix is otherwise copied in runs of 4 or 8 values: `wq / W_o` (1.25 on
/// 8 × 8, 1.5 on 4 × 4) more multiply-adds, each a whole vector. Every output element that
/// is kept is the chain over `k` of [`gemm_strips`], so the values are the same.
pub(crate) struct WideGemm<'a> {
    pub(crate) a: &'a [f32],
    pub(crate) pre: Option<(&'a PackedRows, usize)>,
    pub(crate) cols: &'a ConvCols<'a>,
    /// `[M, B·seg]`: image b's wide rows at columns `b·seg..`, `seg` = its `rows·wq`
    /// rounded up to a whole vector.
    pub(crate) out: &'a mut [f32],
    pub(crate) m: usize,
}

impl WideGemm<'_> {
    /// Columns per image of the wide output for vectors of `lanes`.
    pub(crate) fn seg(cols: &ConvCols<'_>, lanes: usize) -> usize {
        (cols.rows * cols.wq).div_ceil(lanes) * lanes
    }
}

impl pulp::WithSimd for WideGemm<'_> {
    type Output = ();
    // inline(always) so the kernel is compiled inside pulp's `#[target_feature]` wrapper.
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        crate::by_block_rows!(wide_gemm::<S>(simd, self))
    }
}

#[inline(always)]
pub(crate) fn wide_gemm<S: pulp::Simd, const R: usize>(simd: S, g: WideGemm<'_>) {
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
