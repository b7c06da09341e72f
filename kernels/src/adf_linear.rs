//! The ADF linear layer's kernel: the mean `x·W` and the variance `σ²·(W⊙W)` of rows of
//! inputs against weights packed in strips of [`STRIP`] output columns, in one pass over the
//! weights.

use crate::gemm::micro::{load, rank1_update, store};

/// 2⁻⁶³: `w·w` (rounded) is subnormal or zero exactly where |w| < this (its square is
/// 2⁻¹²⁶, the least normal `f32`), so selecting zero there first gives
/// `flush_subnormal(w·w)` without computing a subnormal product.
pub const SQUARE_SUBNORMAL_BELOW: f32 = f32::from_bits((127 - 63) << 23);

/// Output columns per strip of the packed weights (the estimator's fused `fc1`).
pub const STRIP: usize = 32;

/// ADF linear rows against packed strips: for every row r of `xm`, `xv` (`n_in` each) and
/// output column j of `om`/`ov` (`w_out` = `om.len() / rows` columns, the strips of `wp`,
/// `wp2` in order): `om[r, j] = Σₖ xm[r, k]·W[k, j]`, `ov[r, j] = Σₖ xv[r, k]·W[k, j]²`.
/// Rows go four at a time, so a strip is read once per four rows; each element is one fused
/// multiply-add chain over k in order (the same bits on every instruction set, for any split
/// and batch size). An empty `wp2` squares each weight of `wp` as it is read instead (the
/// same values: `flush_subnormal(w·w)`).
pub fn adf_linear_rows(
    xm: &[f32],
    xv: &[f32],
    wp: &[f32],
    wp2: &[f32],
    n_in: usize,
    om: &mut [f32],
    ov: &mut [f32],
) {
    let arch = crate::simd::arch();
    linear_rows_on(arch, xm, Some(xv), wp, Some(wp2), n_in, om, Some(ov))
}

/// [`adf_linear_rows`] on `arch`; without the variance (`xv`, `wp2`, `ov` all None), the
/// mean alone, by the same chains.
#[allow(clippy::too_many_arguments)]
pub fn linear_rows_on(
    arch: pulp::Arch,
    xm: &[f32],
    xv: Option<&[f32]>,
    wp: &[f32],
    wp2: Option<&[f32]>,
    n_in: usize,
    om: &mut [f32],
    ov: Option<&mut [f32]>,
) {
    let rows = xm.len() / n_in.max(1);
    if rows == 0 || om.is_empty() {
        return;
    }
    let w_out = om.len() / rows;
    let var = match (xv, wp2, ov) {
        (Some(xv), Some(wp2), Some(ov)) => Some((xv, wp2, ov)),
        _ => None,
    };
    arch.dispatch(AdfLinearRows {
        xm,
        wp,
        var,
        n_in,
        rows,
        w_out,
        om,
    })
}

pub(crate) struct AdfLinearRows<'a> {
    xm: &'a [f32],
    wp: &'a [f32],
    /// The variance's input, packed squared weights and output; None: the mean alone.
    var: Option<(&'a [f32], &'a [f32], &'a mut [f32])>,
    n_in: usize,
    rows: usize,
    w_out: usize,
    om: &'a mut [f32],
}

impl pulp::WithSimd for AdfLinearRows<'_> {
    type Output = ();
    // inline(always) so the loops are compiled inside pulp's `#[target_feature]` wrapper.
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        let var = self.var.is_some();
        match (S::F32_LANES, var) {
            (16, true) => adf_linear_strips::<S, 4, 2, true>(simd, self),
            (16, false) => adf_linear_strips::<S, 4, 2, false>(simd, self),
            (8, true) => adf_linear_strips::<S, 2, 4, true>(simd, self),
            (8, false) => adf_linear_strips::<S, 4, 4, false>(simd, self),
            (_, true) => adf_linear_strips::<pulp::Scalar, 1, STRIP, true>(pulp::Scalar, self),
            (_, false) => adf_linear_strips::<pulp::Scalar, 1, STRIP, false>(pulp::Scalar, self),
        }
    }
}

/// Every strip, rows `R` at a time (then one at a time), `V` vectors across a strip; the
/// variance too when `VAR`.
#[inline(always)]
pub(crate) fn adf_linear_strips<S: pulp::Simd, const R: usize, const V: usize, const VAR: bool>(
    simd: S,
    g: AdfLinearRows<'_>,
) {
    let AdfLinearRows {
        xm,
        wp,
        var,
        n_in,
        rows,
        w_out,
        om,
    } = g;
    debug_assert_eq!(V * S::F32_LANES, STRIP);
    let (xv, wp2, ov): (&[f32], &[f32], &mut [f32]) = match var {
        Some((xv, wp2, ov)) => (xv, wp2, ov),
        None => (&[], &[], &mut []),
    };
    let strip_len = n_in * STRIP;
    for (st, w) in wp.chunks_exact(strip_len).enumerate() {
        let j = st * STRIP;
        if j >= w_out {
            break;
        }
        // No packed squares: squared here from `w`.
        let w2 = if VAR && !wp2.is_empty() {
            &wp2[st * strip_len..(st + 1) * strip_len]
        } else {
            &[]
        };
        let width = (w_out - j).min(STRIP);
        let mut put = |r: usize, m: &[S::f32s; V], v: &[S::f32s; V]| {
            let (mut bm, mut bv) = ([0f32; STRIP], [0f32; STRIP]);
            for q in 0..V {
                store::<S>(&mut bm[q * S::F32_LANES..], m[q]);
                if VAR {
                    store::<S>(&mut bv[q * S::F32_LANES..], v[q]);
                }
            }
            om[r * w_out + j..r * w_out + j + width].copy_from_slice(&bm[..width]);
            if VAR {
                ov[r * w_out + j..r * w_out + j + width].copy_from_slice(&bv[..width]);
            }
        };
        let mut r = 0;
        while r + R <= rows {
            let (m, v) = adf_linear_block::<S, R, V, VAR>(simd, xm, xv, w, w2, n_in, r);
            for q in 0..R {
                put(r + q, &m[q], &v[q]);
            }
            r += R;
        }
        while r < rows {
            let (m, v) = adf_linear_block::<S, 1, V, VAR>(simd, xm, xv, w, w2, n_in, r);
            put(r, &m[0], &v[0]);
            r += 1;
        }
    }
}

/// Rows `r..r + R` against one packed strip (`w`, `w2`: `[n_in, STRIP]`): the mean and
/// (when `VAR`) the variance accumulators.
#[allow(clippy::type_complexity)]
#[inline(always)]
pub(crate) fn adf_linear_block<S: pulp::Simd, const R: usize, const V: usize, const VAR: bool>(
    simd: S,
    xm: &[f32],
    xv: &[f32],
    w: &[f32],
    w2: &[f32],
    n_in: usize,
    r: usize,
) -> ([[S::f32s; V]; R], [[S::f32s; V]; R]) {
    let lanes = S::F32_LANES;
    let mut am = [[simd.splat_f32s(0.0); V]; R];
    let mut av = [[simd.splat_f32s(0.0); V]; R];
    let xm = &xm[r * n_in..(r + R) * n_in];
    // Weight row k of a strip as its `V` vectors.
    let row_of = |w: &[f32], k: usize| -> [S::f32s; V] {
        let row = &w[k * STRIP..(k + 1) * STRIP];
        std::array::from_fn(|q| load::<S>(&row[q * lanes..]))
    };
    let (zero, small) = (
        simd.splat_f32s(0.0),
        simd.splat_f32s(SQUARE_SUBNORMAL_BELOW),
    );
    for k in 0..n_in {
        let wk = row_of(w, k);
        rank1_update(simd, &mut am, |i| xm[i * n_in + k], &wk);
        if VAR {
            let xv = &xv[r * n_in..(r + R) * n_in];
            let w2k = if w2.is_empty() {
                // flush_subnormal(w·w), without making the subnormal square (a plain loop:
                // a closure here would not be inlined into the SIMD context).
                let mut sq = wk;
                for w in &mut sq {
                    let tiny = simd.less_than_f32s(simd.abs_f32s(*w), small);
                    let z = simd.select_f32s(tiny, zero, *w);
                    *w = simd.mul_f32s(z, z);
                }
                sq
            } else {
                row_of(w2, k)
            };
            rank1_update(simd, &mut av, |i| xv[i * n_in + k], &w2k);
        }
    }
    (am, av)
}
