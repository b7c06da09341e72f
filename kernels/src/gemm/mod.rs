//! The matrix product: how a product is split across tasks and its operands
//! (`Rhs`, `OutRows`); packing (`pack`), the register-block microkernels ([`micro`])
//! and the drivers that walk the strips (`drivers`).

pub(crate) mod drivers;
pub mod micro;
pub(crate) mod pack;

use crate::conv::ConvCols;
use crate::layout::copy_run;
use crate::simd::{block_rows, lanes};
pub use micro::{load, rank1_update, store};
pub use pack::PackedRows;

/// `out [M, N] = a [M, K] · b [K, N]` (row-major). The kernel keeps a block of `out` in
/// registers (8 rows × 32 columns with AVX-512, 6 × 16 with AVX2: 12 of the 16 vector
/// registers) while it walks `k`, its rows of `a` packed k-major once per product
/// (`RowPanels`); the
/// column strips of `b` are the outer loop, each copied contiguous first when more than one
/// row block will read it, so it stays in cache for every row block (a convolution's column
/// matrix, `sgemm_cols`, is read from its input instead). Products of at least
/// `SPLIT_MACS` multiply-adds are split into two halves, of columns or of rows
/// (`split_by_columns`), on the rayon pool; each half writes its part of `out` in place.
///
/// Every output element is one fused multiply-add chain over `k` in order, so the result
/// does not depend on the blocking, the split or the instruction set (AVX-512, AVX2 + FMA,
/// or scalar, chosen at run time through `pulp`): the tests check this bit for bit.
pub fn sgemm(a: &[f32], b: &[f32], out: &mut [f32], m: usize, k: usize, n: usize) {
    assert!(a.len() >= m * k && b.len() >= k * n && out.len() >= m * n);
    let b = Rhs::Matrix { b, ldb: n };
    sgemm_on(crate::simd::arch(), a, None, b, out, m, k, n, true)
}

/// Products at least this large (multiply-adds) run as two tasks: below it the hand-off
/// costs more than it saves (the default network's convolutions are ≤ 0.6 M).
pub(crate) const SPLIT_MACS: usize = 1 << 21;

/// Columns from which a product running as two tasks is split into halves of columns
/// ([`split_by_columns`]).
pub(crate) const COL_SPLIT_MIN_COLS: usize = 512;

/// Whether a product of `m` rows and `n` columns of `b` running as two tasks is split into
/// halves of columns (each task all of `a`'s rows, so taller register blocks and each strip
/// of `b` copied once) rather than of rows. Measured at batch 32 on the AVX2 EPYC, two
/// threads: halves of columns run the paper-width layers 7–25 % faster. Rows when there are
/// few columns, and when halves of rows would have `gemm_indirect` read the column matrix
/// in place ([`Rhs::read_in_place`], vectors of `lanes`) but all of them would not: 32 rows
/// of a 16-wide map ran 25 % slower by columns.
pub(crate) fn split_by_columns(lanes: usize, m: usize, n: usize, b: &Rhs<'_>) -> bool {
    let halves_in_place = b.read_in_place(lanes, m.div_ceil(2)) && !b.read_in_place(lanes, m);
    m < 16 || (n >= COL_SPLIT_MIN_COLS && !halves_in_place)
}

/// Whether a product of `macs` multiply-adds runs as two tasks ([`SPLIT_MACS`], and a pool
/// of at least two threads).
pub(crate) fn worth_two_tasks(macs: usize) -> bool {
    macs >= SPLIT_MACS && rayon::current_num_threads() >= 2
}

/// The first of two halves of `m` rows. From 64 rows on, the multiple of the kernels' block
/// height on `arch` ([`block_rows`]) nearest to `m / 2`, so both halves are whole blocks of
/// a [`PackedRows`] and within half a block of even; below, a multiple of 8 (AVX2's 6 would
/// split 16 rows 12 / 4).
pub fn first_half_rows(arch: pulp::Arch, m: usize) -> usize {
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
pub(crate) fn sgemm_on(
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
pub(crate) const INDIRECT_MAX_ROWS: usize = 16;

/// Floats of a right operand (`K·N`) up to which [`gemm_strips`] copies all of it first and
/// walks the row blocks of the left operand outermost (512 KiB: half an L2).
pub(crate) const WHOLE_RHS_MAX: usize = 1 << 17;

/// `out[r][j] = Σₖ a[r·k + kk]·b[kk, j]` for r < m, j < n; `pre`: `a` packed ahead,
/// as rows `row0..` of a [`PackedRows`].
pub(crate) struct Sgemm<'a> {
    pub(crate) a: &'a [f32],
    pub(crate) pre: Option<(&'a PackedRows, usize)>,
    pub(crate) b: Rhs<'a>,
    pub(crate) out: OutRows<'a>,
    pub(crate) m: usize,
    pub(crate) k: usize,
    pub(crate) n: usize,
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
    pub(crate) fn split_cols(self, j: usize) -> (Self, Self) {
        let (l, r) = self.0.into_iter().map(|row| row.split_at_mut(j)).unzip();
        (OutRows(l), OutRows(r))
    }
}

/// The right operand `b [K, N]` of [`Sgemm`].
#[derive(Clone, Copy)]
pub(crate) enum Rhs<'a> {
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
    pub(crate) fn read_in_place(&self, lanes: usize, m: usize) -> bool {
        match self {
            Rhs::Cols { cols, .. } => {
                lanes > 1 && cols.g.out_hw().1 >= lanes && m <= INDIRECT_MAX_ROWS
            }
            Rhs::Matrix { .. } => false,
        }
    }

    /// The same operand from column `j0` on.
    pub(crate) fn skip_cols(self, j0: usize) -> Rhs<'a> {
        match self {
            Rhs::Matrix { b, ldb } => Rhs::Matrix { b: &b[j0..], ldb },
            Rhs::Cols { cols, j0: j } => Rhs::Cols { cols, j0: j + j0 },
        }
    }

    /// Columns `j..j + width` of rows `0..k` into `dst [k, width]`.
    #[inline(always)]
    pub(crate) fn copy_strip(&self, k: usize, j: usize, width: usize, dst: &mut [f32]) {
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
