//! The register-block microkernels: a block of the output in registers while the walk goes
//! down `k`, one fused multiply-add chain per element.

use super::pack::RowPanels;
use super::OutRows;

/// `acc[r][v] += a(r) · b[v]`, one fused multiply-add each, for every row `r` of a register
/// block: one step of a kernel's walk down `k` (the gemm's, the ADF linear layer's).
#[inline(always)]
pub fn rank1_update<S: pulp::Simd, const R: usize, const V: usize>(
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
pub fn load<S: pulp::Simd>(s: &[f32]) -> S::f32s {
    pulp::bytemuck::cast_slice::<f32, S::f32s>(&s[..S::F32_LANES])[0]
}

#[inline(always)]
pub fn store<S: pulp::Simd>(s: &mut [f32], v: S::f32s) {
    pulp::bytemuck::cast_slice_mut::<f32, S::f32s>(&mut s[..S::F32_LANES])[0] = v;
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
pub(crate) fn row_blocks<S: pulp::Simd, const R: usize, const V: usize>(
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
pub(crate) fn strip_blocks<S: pulp::Simd, const R: usize, const V: usize>(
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
pub(crate) fn strip_block<S: pulp::Simd, const R: usize, const V: usize>(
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
pub(crate) fn gemm_block_strip<S: pulp::Simd, const R: usize, const V: usize, const P: bool>(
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
pub(crate) fn gemm_block_at<S: pulp::Simd, const R: usize, const V: usize, const P: bool>(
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
