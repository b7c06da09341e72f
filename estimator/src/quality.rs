//! Measures of uncertainty quality: does the predicted σ tell good predictions from bad ones,
//! and is it calibrated? Pure functions over one parameter's errors and σ's (same length,
//! any unit: the same unit for both).
//!
//! - [`spearman`]: rank correlation ρ(|err|, σ), ties by average rank. 1 when σ orders the
//!   errors perfectly, 0 for a σ that carries no order (a constant σ), −1 when inverted.
//! - [`sparsification`]: the MAE of what remains as the most uncertain fraction is removed
//!   (fractions 0, 1/100, …, 99/100), against the [`oracle`] curve that removes by the true
//!   error; [`ause`] is the mean gap between them, both normalised by the MAE of all
//!   predictions (so it is unitless: 0 for σ ∝ |err|, about ½ for a constant σ on Gaussian
//!   errors, more for an inverted σ).
//! - [`reliability`]: observed coverage of the central interval `μ ± z_c·σ` at nominal
//!   coverage c (10 … 99 %), where `z_c = Φ⁻¹((1 + c)/2)`.
//! - [`mean_nll`] against a constant σ fitted on validation ([`fit_constant_var`]): a σ that
//!   does not beat one constant is not uncertainty awareness.
//! - [`mae_by_sigma_decile`]: MAE in each tenth of the predictions ordered by σ, and the
//!   ratio of the top (least confident) to the bottom decile.
//! - [`recalibration_scale`]: the one variance scale s that minimises the NLL of `N(μ, s·σ²)`
//!   on a split (closed form: s = mean(e²/σ²)), for post-hoc recalibration of any method.
//!
//! Sorting ties (equal σ) are broken by index, so every curve is deterministic.

use crate::adf::std_normal_cdf;
use crate::error::{EstimatorError, Result};
use crate::tune::gaussian_nll;
use serde::{Deserialize, Serialize};

/// Nominal coverages of the reliability diagram.
pub const RELIABILITY_LEVELS: [f64; 11] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99];

/// Points of the sparsification curves: fractions k/100 removed, k = 0..100.
pub const SPARSIFICATION_STEPS: usize = 100;

/// Everything below for one parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamQuality {
    /// Number of predictions.
    pub n: usize,
    pub mae: f64,
    /// Mean predicted σ.
    pub mean_sigma: f64,
    /// Spearman ρ(|err|, σ).
    pub spearman: f64,
    /// Area between the sparsification and oracle curves (normalised, unitless).
    pub ause: f64,
    /// MAE of what remains after removing the k % most uncertain, k = 0..100 (unnormalised).
    pub sparsification: Vec<f64>,
    /// The same, removing by the true error.
    pub oracle: Vec<f64>,
    /// (nominal, observed) coverage at [`RELIABILITY_LEVELS`].
    pub reliability: Vec<(f64, f64)>,
    /// Fraction of errors within 1σ and 2σ.
    pub coverage_1sigma: f64,
    pub coverage_2sigma: f64,
    /// Mean Gaussian NLL with the predicted σ (nats).
    pub nll: f64,
    /// Mean Gaussian NLL with the constant variance `constant_var`.
    pub nll_constant_sigma: f64,
    /// The constant variance of the baseline (fitted on validation).
    pub constant_var: f64,
    /// MAE by σ decile, lowest σ first.
    pub mae_by_decile: Vec<f64>,
    /// MAE of the highest-σ decile over that of the lowest.
    pub decile_ratio: f64,
}

impl ParamQuality {
    /// All measures for signed errors `err` (prediction − truth), predicted σ `sigma`, and
    /// the constant baseline variance `constant_var` (see [`fit_constant_var`]).
    pub fn compute(err: &[f64], sigma: &[f64], constant_var: f64) -> Result<Self> {
        check(err, sigma)?;
        if !(constant_var.is_finite() && constant_var > 0.0) {
            return Err(EstimatorError::invalid(
                "constant_var",
                constant_var,
                "must be finite and > 0",
            ));
        }
        let abs: Vec<f64> = err.iter().map(|e| e.abs()).collect();
        let n = err.len();
        let cover = |k: f64| {
            abs.iter()
                .zip(sigma)
                .filter(|(a, s)| **a <= k * **s)
                .count() as f64
                / n as f64
        };
        let deciles = mae_by_sigma_decile(err, sigma)?;
        Ok(ParamQuality {
            n,
            mae: mean(&abs),
            mean_sigma: mean(sigma),
            spearman: spearman(&abs, sigma)?,
            ause: ause(err, sigma)?,
            sparsification: sparsification(err, sigma)?,
            oracle: oracle(err)?,
            reliability: reliability(err, sigma)?,
            coverage_1sigma: cover(1.0),
            coverage_2sigma: cover(2.0),
            nll: mean_nll(err, sigma)?,
            nll_constant_sigma: mean_nll(err, &vec![constant_var.sqrt(); n])?,
            constant_var,
            decile_ratio: decile_ratio(&deciles),
            mae_by_decile: deciles,
        })
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Same non-zero length, finite errors, finite σ ≥ 0.
fn check(err: &[f64], sigma: &[f64]) -> Result<()> {
    if err.is_empty() {
        return Err(EstimatorError::invalid("err", "[]", "no predictions"));
    }
    if err.len() != sigma.len() {
        return Err(EstimatorError::invalid(
            "sigma",
            sigma.len(),
            &format!("has a different length from the {} errors", err.len()),
        ));
    }
    if let Some(e) = err.iter().find(|e| !e.is_finite()) {
        return Err(EstimatorError::invalid("err", e, "must be finite"));
    }
    if let Some(s) = sigma.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
        return Err(EstimatorError::invalid(
            "sigma",
            s,
            "must be finite and ≥ 0",
        ));
    }
    Ok(())
}

/// Ranks 1..=n of `v`, ties given the average of the ranks they span.
pub fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]).then(a.cmp(&b)));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        // Positions i..=j (0-based) hold ranks i+1..=j+1: their average.
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = avg;
        }
        i = j + 1;
    }
    r
}

/// Spearman rank correlation of `a` and `b` (Pearson correlation of their average ranks).
/// 0 when either is constant (no order to correlate).
pub fn spearman(a: &[f64], b: &[f64]) -> Result<f64> {
    check(a, b)?;
    let (ra, rb) = (ranks(a), ranks(b));
    let (ma, mb) = (mean(&ra), mean(&rb));
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma).powi(2);
        sbb += (y - mb).powi(2);
    }
    if saa <= 0.0 || sbb <= 0.0 {
        return Ok(0.0);
    }
    Ok(sab / (saa * sbb).sqrt())
}

/// MAE of the predictions that remain when the fraction k/100 with the largest `key` is
/// removed, k = 0..100 (ties in `key` removed in index order).
fn remove_by(err: &[f64], key: &[f64]) -> Vec<f64> {
    let n = err.len();
    let mut idx: Vec<usize> = (0..n).collect();
    // Most uncertain first; of equals, the later index first (so removal is deterministic).
    idx.sort_by(|&a, &b| key[b].total_cmp(&key[a]).then(b.cmp(&a)));
    // suffix[i] = Σ |err| over idx[i..].
    let mut suffix = vec![0.0; n + 1];
    for i in (0..n).rev() {
        suffix[i] = suffix[i + 1] + err[idx[i]].abs();
    }
    (0..SPARSIFICATION_STEPS)
        .map(|k| {
            let removed = (k * n / SPARSIFICATION_STEPS).min(n - 1);
            suffix[removed] / (n - removed) as f64
        })
        .collect()
}

/// Sparsification curve by σ (see the module docs), unnormalised.
pub fn sparsification(err: &[f64], sigma: &[f64]) -> Result<Vec<f64>> {
    check(err, sigma)?;
    Ok(remove_by(err, sigma))
}

/// Oracle sparsification curve (removing by the true |error|), unnormalised.
pub fn oracle(err: &[f64]) -> Result<Vec<f64>> {
    let abs: Vec<f64> = err.iter().map(|e| e.abs()).collect();
    check(err, &abs)?;
    Ok(remove_by(err, &abs))
}

/// Area under the sparsification error: mean over the curve points of (curve − oracle),
/// both divided by the MAE of all predictions. 0 when all errors are 0.
pub fn ause(err: &[f64], sigma: &[f64]) -> Result<f64> {
    let s = sparsification(err, sigma)?;
    let o = oracle(err)?;
    let mae0 = s[0];
    if mae0 <= 0.0 {
        return Ok(0.0);
    }
    Ok(s.iter().zip(&o).map(|(a, b)| (a - b) / mae0).sum::<f64>() / s.len() as f64)
}

/// `z` with Φ(z) − Φ(−z) = c, for c in (0, 1) (bisection on Φ; |error| < 1e-9 in z).
pub fn central_z(c: f64) -> f64 {
    let target = 0.5 * (1.0 + c.clamp(0.0, 1.0 - 1e-12));
    let (mut lo, mut hi) = (0.0f64, 10.0f64);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if std_normal_cdf(mid) < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// (nominal, observed) coverage of `μ ± z_c·σ` at each of [`RELIABILITY_LEVELS`].
pub fn reliability(err: &[f64], sigma: &[f64]) -> Result<Vec<(f64, f64)>> {
    check(err, sigma)?;
    let n = err.len() as f64;
    Ok(RELIABILITY_LEVELS
        .iter()
        .map(|&c| {
            let z = central_z(c);
            let inside = err
                .iter()
                .zip(sigma)
                .filter(|(e, s)| e.abs() <= z * **s)
                .count();
            (c, inside as f64 / n)
        })
        .collect())
}

/// Mean Gaussian NLL (nats) of the errors under N(0, σ²) (σ floored at 1e-6).
pub fn mean_nll(err: &[f64], sigma: &[f64]) -> Result<f64> {
    check(err, sigma)?;
    Ok(err
        .iter()
        .zip(sigma)
        .map(|(e, s)| gaussian_nll(*e, 0.0, s.max(1e-6).powi(2)))
        .sum::<f64>()
        / err.len() as f64)
}

/// The maximum-likelihood constant variance of errors (mean of e²), for the constant-σ
/// baseline; fit it on the validation split, apply it to the test split.
pub fn fit_constant_var(err: &[f64]) -> Result<f64> {
    let ones = vec![1.0; err.len()];
    check(err, &ones)?;
    Ok(mean(&err.iter().map(|e| e * e).collect::<Vec<_>>()).max(1e-12))
}

/// The variance scale s minimising the Gaussian NLL of `N(0, s·var)` over the errors:
/// s = mean(e²/var) (variances floored at 1e-12).
pub fn recalibration_scale(err: &[f64], var: &[f64]) -> Result<f64> {
    check(err, var)?;
    let s = mean(
        &err.iter()
            .zip(var)
            .map(|(e, v)| e * e / v.max(1e-12))
            .collect::<Vec<_>>(),
    );
    Ok(s.max(1e-12))
}

/// MAE in each of ten groups of the predictions ordered by σ (lowest first; group g holds
/// positions ⌊g·n/10⌋..⌊(g+1)·n/10⌋, so groups differ in size by at most one). Needs n ≥ 10.
pub fn mae_by_sigma_decile(err: &[f64], sigma: &[f64]) -> Result<Vec<f64>> {
    check(err, sigma)?;
    let n = err.len();
    if n < 10 {
        return Err(EstimatorError::invalid(
            "err",
            n,
            "σ deciles need at least 10 predictions",
        ));
    }
    let mut idx: Vec<usize> = (0..n).collect();
    idx.sort_by(|&a, &b| sigma[a].total_cmp(&sigma[b]).then(a.cmp(&b)));
    Ok((0..10)
        .map(|g| {
            let part = &idx[g * n / 10..(g + 1) * n / 10];
            part.iter().map(|&i| err[i].abs()).sum::<f64>() / part.len() as f64
        })
        .collect())
}

/// Top-decile MAE over bottom-decile MAE (∞ → f64::MAX when the bottom decile is exact).
pub fn decile_ratio(deciles: &[f64]) -> f64 {
    match (deciles.first(), deciles.last()) {
        (Some(&lo), Some(&hi)) if lo > 0.0 => hi / lo,
        (Some(_), Some(&hi)) if hi > 0.0 => f64::MAX,
        _ => 1.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    type R = std::result::Result<(), Box<dyn std::error::Error>>;

    /// Errors e_i = s_i·z_i with z standard normal and s_i log-uniform over a decade (drawn
    /// independently of the index): σ = s is then the true (perfectly calibrated) σ.
    fn heteroscedastic(n: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
        use rand::Rng;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut err = Vec::with_capacity(n);
        let mut sig = Vec::with_capacity(n);
        for _ in 0..n {
            let s = 10f64.powf(rng.random_range(0.0..1.0)) * 0.1;
            let z: f64 = StandardNormal.sample(&mut rng);
            err.push(s * z);
            sig.push(s);
        }
        (err, sig)
    }

    #[test]
    fn average_ranks_for_ties() {
        assert_eq!(ranks(&[3.0, 1.0, 3.0, 2.0]), vec![3.5, 1.0, 3.5, 2.0]);
        assert_eq!(ranks(&[5.0, 5.0, 5.0]), vec![2.0, 2.0, 2.0]);
    }

    #[test]
    fn spearman_known_answers() -> R {
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert!((spearman(&a, &[10.0, 20.0, 30.0, 40.0, 50.0])? - 1.0).abs() < 1e-12);
        assert!((spearman(&a, &[5.0, 4.0, 3.0, 2.0, 1.0])? + 1.0).abs() < 1e-12);
        assert_eq!(spearman(&a, &[7.0; 5])?, 0.0);
        // With ties: Pearson of ranks [1,2,3,4,5] and [1.5,3.5,3.5,5,1.5] = 1.5/√90 by hand
        // (scipy.stats.spearmanr gives the same 0.158114).
        let r = spearman(&a, &[1.0, 2.0, 2.0, 3.0, 1.0])?;
        assert!((r - 1.5 / 90f64.sqrt()).abs() < 1e-12, "ρ = {r}");
        Ok(())
    }

    #[test]
    fn perfect_constant_and_inverted_sigma() -> R {
        let (err, sig) = heteroscedastic(4000, 1);
        let abs: Vec<f64> = err.iter().map(|e| e.abs()).collect();
        // Perfect ordering: σ = |err| → ρ = 1, AUSE = 0.
        assert!((spearman(&abs, &abs)? - 1.0).abs() < 1e-12);
        assert!(ause(&err, &abs)?.abs() < 1e-12);
        // The true σ: ρ clearly positive, AUSE small, top/bottom decile ratio ≈ 10 (the
        // σ range is a decade).
        let good = ParamQuality::compute(&err, &sig, fit_constant_var(&err)?)?;
        assert!(good.spearman > 0.3, "{}", good.spearman);
        let ratio = good.decile_ratio;
        assert!(ratio > 6.0 && ratio < 14.0, "ratio {ratio}");
        // Constant σ: no order.
        let flat = vec![1.0; err.len()];
        let cst = ParamQuality::compute(&err, &flat, 1.0)?;
        assert_eq!(cst.spearman, 0.0);
        assert!(cst.ause > good.ause + 0.1, "{} vs {}", cst.ause, good.ause);
        assert!(cst.decile_ratio > 0.7 && cst.decile_ratio < 1.4);
        // Inverted σ: ρ negative, AUSE larger still, ratio < 1.
        let inv: Vec<f64> = sig.iter().map(|s| 1.0 / s).collect();
        let bad = ParamQuality::compute(&err, &inv, 1.0)?;
        assert!((bad.spearman + good.spearman).abs() < 1e-9);
        assert!(bad.ause > cst.ause + 0.1);
        assert!(bad.decile_ratio < 0.2);
        // NLL: the true σ beats the best constant σ, which beats the inverted σ.
        assert!(good.nll < good.nll_constant_sigma - 0.2);
        assert!(bad.nll > good.nll_constant_sigma);
        Ok(())
    }

    #[test]
    fn calibrated_sigma_is_reliable_and_a_scaled_one_is_not() -> R {
        let (err, sig) = heteroscedastic(20_000, 2);
        for (c, obs) in reliability(&err, &sig)? {
            // Binomial standard error at n = 20 000 is ≤ 0.0036: allow 4 of them.
            assert!((obs - c).abs() < 0.015, "nominal {c}, observed {obs}");
        }
        let q = ParamQuality::compute(&err, &sig, 1.0)?;
        assert!((q.coverage_1sigma - 0.6827).abs() < 0.015);
        assert!((q.coverage_2sigma - 0.9545).abs() < 0.008);
        // σ/2: over-confident, every level observed below nominal.
        let half: Vec<f64> = sig.iter().map(|s| s / 2.0).collect();
        for (c, obs) in reliability(&err, &half)? {
            assert!(obs < c - 0.02, "nominal {c}, observed {obs}");
        }
        Ok(())
    }

    #[test]
    fn recalibration_recovers_the_scale() -> R {
        let (err, sig) = heteroscedastic(20_000, 3);
        let var_half: Vec<f64> = sig.iter().map(|s| 0.25 * s * s).collect();
        let s = recalibration_scale(&err, &var_half)?;
        // True scale 4; the estimate's relative standard error is √(2/n) = 1 %.
        assert!((s - 4.0).abs() < 0.2, "s = {s}");
        // It is the NLL minimiser: scaling by s beats scaling by s·1.1 and s/1.1.
        let nll_at = |k: f64| {
            let sd: Vec<f64> = var_half.iter().map(|v| (k * v).sqrt()).collect();
            mean_nll(&err, &sd)
        };
        assert!(nll_at(s)? < nll_at(s * 1.1)? && nll_at(s)? < nll_at(s / 1.1)?);
        Ok(())
    }

    #[test]
    fn constant_variance_fit_and_nll_closed_form() -> R {
        let err = [1.0, -1.0, 3.0, -3.0];
        let v = fit_constant_var(&err)?;
        assert!((v - 5.0).abs() < 1e-12);
        // Mean NLL at the ML variance: ½ ln(2π v) + ½.
        let nll = mean_nll(&err, &[v.sqrt(); 4])?;
        let want = 0.5 * (2.0 * std::f64::consts::PI * 5.0).ln() + 0.5;
        assert!((nll - want).abs() < 1e-12);
        Ok(())
    }

    #[test]
    fn sparsification_curves_by_hand() -> R {
        // Errors 1..=10; σ orders them perfectly, so the curve equals the oracle.
        let err: Vec<f64> = (1..=10).map(|i| i as f64).collect();
        let s = sparsification(&err, &err)?;
        let o = oracle(&err)?;
        assert_eq!(s, o);
        assert_eq!(s.len(), SPARSIFICATION_STEPS);
        assert!((s[0] - 5.5).abs() < 1e-12);
        // 10 % removed (k = 10 → 1 of 10): mean of 1..=9.
        assert!((s[10] - 5.0).abs() < 1e-12);
        // 99 % removed leaves the single smallest error.
        assert!((s[99] - 1.0).abs() < 1e-12);
        // Inverted σ removes the smallest first: 10 % removed → mean of 2..=10.
        let inv: Vec<f64> = err.iter().map(|e| -e + 20.0).collect();
        let si = sparsification(&err, &inv)?;
        assert!((si[10] - 6.0).abs() < 1e-12);
        Ok(())
    }

    #[test]
    fn deciles_by_hand() -> R {
        let err: Vec<f64> = (0..20).map(|i| i as f64).collect();
        let d = mae_by_sigma_decile(&err, &err)?;
        assert_eq!(d, (0..10).map(|g| 2.0 * g as f64 + 0.5).collect::<Vec<_>>());
        assert!((decile_ratio(&d) - 18.5 / 0.5).abs() < 1e-12);
        Ok(())
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(spearman(&[], &[]).is_err());
        assert!(spearman(&[1.0, 2.0], &[1.0]).is_err());
        assert!(mean_nll(&[f64::NAN], &[1.0]).is_err());
        assert!(mean_nll(&[1.0], &[-1.0]).is_err());
        assert!(mae_by_sigma_decile(&[1.0; 5], &[1.0; 5]).is_err());
        assert!(ParamQuality::compute(&[1.0; 20], &[1.0; 20], 0.0).is_err());
    }

    #[test]
    fn central_z_known_values() {
        assert!((central_z(0.6827) - 1.0).abs() < 1e-3);
        assert!((central_z(0.95) - 1.959_964).abs() < 1e-5);
        assert!((central_z(0.99) - 2.575_829).abs() < 1e-5);
    }
}
