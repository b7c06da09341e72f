//! The left operand in blocks of rows, packed k-major ([`RowPanels`], [`PackedRows`]).

use crate::simd::block_rows;

/// The left operand `a [M, K]` in blocks of rows: blocks of `R` rows, then what is left in
/// blocks of 4, 2 and 1. When `a` will be read by more than one strip of columns, each block
/// is stored k-major (`[K][height]`, packed once per product), so that one step of the
/// kernel's walk down `k` reads its `height` broadcasts from adjacent addresses (row-major
/// they are `K` apart); read once (one strip: a batch-1 layer of at most two vectors of
/// pixels), it stays where it is, as copying it would cost as much as reading it.
pub(crate) struct RowPanels<'a> {
    /// Owned when packed here, the caller's `a` when read in place, or a [`PackedRows`].
    pub(crate) data: std::borrow::Cow<'a, [f32]>,
    /// (first row, height) of each block ([`block_heights`]); block i starts at
    /// `Σ heights before i · K`.
    pub(crate) blocks: Vec<(usize, usize)>,
    /// Whether the blocks are stored k-major.
    pub(crate) packed: bool,
}

/// `m` rows as (first row, height) blocks for a kernel whose block is `r` rows: blocks of
/// `r`, then what is left in blocks of 4, 2 and 1 (each height a kernel compiled for it).
pub(crate) fn block_heights(r: usize, m: usize) -> Vec<(usize, usize)> {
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
pub(crate) fn pack_blocks(a: &[f32], k: usize, blocks: &[(usize, usize)]) -> Vec<f32> {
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

/// A left operand `[M, K]` (a convolution's weights) packed once, as `RowPanels` packs it
/// per product, for the kernels of the active instruction set: inference then reads the
/// packed copy instead of packing (reading and writing) the weights on every call.
#[derive(Debug, Clone)]
pub struct PackedRows {
    pub(crate) r: usize,
    pub(crate) m: usize,
    pub(crate) k: usize,
    pub(crate) data: Vec<f32>,
}

impl PackedRows {
    /// `a [m, k]` packed for the active instruction set's kernels.
    pub fn new(a: &[f32], m: usize, k: usize) -> Self {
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
    pub(crate) fn rows(&self, r: usize, row0: usize, m: usize, k: usize) -> Option<&[f32]> {
        let end = row0 + m;
        let whole = row0.is_multiple_of(r) && (end == self.m || m.is_multiple_of(r));
        (self.r == r && self.k == k && end <= self.m && whole)
            .then(|| &self.data[row0 * k..end * k])
    }
}

impl<'a> RowPanels<'a> {
    /// `a`'s rows in blocks, packed here when `pack`; taken from `pre` (rows `row0..` of a
    /// [`PackedRows`]) instead whenever that fits, pack or not.
    pub(crate) fn new<const R: usize>(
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
    pub(crate) fn packed(&self) -> bool {
        self.packed
    }
}
