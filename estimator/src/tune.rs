//! Choosing p_MC by the Gaussian negative log-likelihood on the validation split (paper
//! Fig. 6), and the metrics shared with the offline evaluation.
//!
//! NLL here is the true Gaussian NLL per sample, summed over the two parameters (x in mm, yaw
//! in degrees): `Σ_j ½ ln(2π σ_j²) + (y_j − μ_j)² / (2 σ_j²)`. The reference implementation
//! passes the *variance* where the standard deviation belongs when it calls its NLL, which
//! changes the curve's shape; we do not copy that. A change of units only shifts the NLL by a
//! constant, so the chosen p_MC does not depend on them.

use crate::config::{check_p, DropoutPlacement, McConfig};
use crate::data::Dataset;
use crate::error::{EstimatorError, Result};
use crate::fused::images_to_tensor;
use crate::model::{Model, PosePrediction, TunedMc};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Gaussian NLL of `y` under N(μ, var) (nats).
pub fn gaussian_nll(y: f64, mu: f64, var: f64) -> f64 {
    let var = var.max(1e-12);
    0.5 * (2.0 * std::f64::consts::PI * var).ln() + (y - mu).powi(2) / (2.0 * var)
}

/// Per-sample NLL over (x, yaw), summed over the two parameters.
pub fn pose_nll(p: &PosePrediction, x_mm: f64, yaw_deg: f64) -> f64 {
    gaussian_nll(x_mm, p.x_mm, p.var_x_mm2) + gaussian_nll(yaw_deg, p.yaw_deg, p.var_yaw_deg2)
}

/// What to sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct TuneSpec {
    /// p_MC values, each in [0, 1).
    pub ps: Vec<f64>,
    /// MC samples per prediction (paper 13).
    pub samples: usize,
    pub placement: DropoutPlacement,
    /// Seed of the dropout masks (the same for every p).
    pub seed: u64,
}

/// One p_MC value of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TuneRow {
    pub p: f64,
    /// Mean per-sample NLL (x mm + yaw deg).
    pub nll: f64,
    pub nll_x: f64,
    pub nll_yaw: f64,
    pub mae_x_mm: f64,
    pub mae_yaw_deg: f64,
    /// Mean predicted σ (sqrt of total variance).
    pub mean_sigma_x_mm: f64,
    pub mean_sigma_yaw_deg: f64,
}

fn row(p: f64, preds: &[PosePrediction], ds: &Dataset, idx: &[usize]) -> TuneRow {
    let n = idx.len().max(1) as f64;
    let mut r = TuneRow {
        p,
        nll: 0.0,
        nll_x: 0.0,
        nll_yaw: 0.0,
        mae_x_mm: 0.0,
        mae_yaw_deg: 0.0,
        mean_sigma_x_mm: 0.0,
        mean_sigma_yaw_deg: 0.0,
    };
    for (pr, &i) in preds.iter().zip(idx) {
        let s = &ds.samples[i];
        let nx = gaussian_nll(s.x_mm, pr.x_mm, pr.var_x_mm2);
        let ny = gaussian_nll(s.yaw_deg, pr.yaw_deg, pr.var_yaw_deg2);
        r.nll_x += nx / n;
        r.nll_yaw += ny / n;
        r.mae_x_mm += (pr.x_mm - s.x_mm).abs() / n;
        r.mae_yaw_deg += (pr.yaw_deg - s.yaw_deg).abs() / n;
        r.mean_sigma_x_mm += pr.var_x_mm2.sqrt() / n;
        r.mean_sigma_yaw_deg += pr.var_yaw_deg2.sqrt() / n;
    }
    r.nll = r.nll_x + r.nll_yaw;
    r
}

/// Sweep `ps` with `samples` MC samples on the dataset samples `idx` (normally the
/// validation split). The same seed is used for every p (common random numbers), so the
/// curve is smooth. With head-only dropout the ADF trunk runs once per image for the whole
/// sweep. Returns one row per p, in order.
pub fn tune(
    model: &Model,
    ds: &Dataset,
    idx: &[usize],
    spec: &TuneSpec,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<TuneRow>> {
    let (ps, samples, placement, seed) = (&spec.ps[..], spec.samples, spec.placement, spec.seed);
    if ps.is_empty() {
        return Err(EstimatorError::invalid(
            "p",
            "[]",
            "no p_MC values to sweep",
        ));
    }
    for &p in ps {
        check_p("p_MC", p)?;
    }
    McConfig::new(samples, 0.0, placement)?;
    if idx.is_empty() {
        return Err(EstimatorError::Dataset {
            path: ds.dir.join("targets.csv"),
            message: "the split to tune on is empty".into(),
        });
    }
    let mut rows = Vec::with_capacity(ps.len());
    match placement {
        DropoutPlacement::HeadOnly => {
            let net = model.net();
            let h = net.config.hidden;
            let mut hm = Vec::with_capacity(idx.len() * h);
            let mut hv = Vec::with_capacity(idx.len() * h);
            for chunk in idx.chunks(32) {
                let px: Vec<&[u8]> = chunk
                    .iter()
                    .map(|&i| ds.samples[i].pixels.as_slice())
                    .collect();
                let g = net.adf_hidden(&images_to_tensor(&px)?, None)?;
                hm.extend(g.mean.flatten_all()?.to_vec1::<f32>()?);
                hv.extend(g.var.flatten_all()?.to_vec1::<f32>()?);
            }
            for (k, &p) in ps.iter().enumerate() {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let mut preds = Vec::with_capacity(idx.len());
                for b in 0..idx.len() {
                    let r = b * h..(b + 1) * h;
                    let (mu, var) = net.mc_head(&hm[r.clone()], &hv[r], &mut rng, p, samples);
                    preds.push(model.to_physical(mu, var)?);
                }
                rows.push(row(p, &preds, ds, idx));
                progress(k + 1, ps.len());
            }
        }
        DropoutPlacement::EveryBlock | DropoutPlacement::Framework => {
            let px: Vec<&[u8]> = idx
                .iter()
                .map(|&i| ds.samples[i].pixels.as_slice())
                .collect();
            for (k, &p) in ps.iter().enumerate() {
                let mut pred = model.uncertain(McConfig::new(samples, p, placement)?, seed);
                let preds = pred.predict_pixels(&px)?;
                rows.push(row(p, &preds, ds, idx));
                progress(k + 1, ps.len());
            }
        }
    }
    Ok(rows)
}

/// The row with the lowest NLL (first on ties).
pub fn best_row(rows: &[TuneRow]) -> Option<TuneRow> {
    rows.iter()
        .copied()
        .filter(|r| r.nll.is_finite())
        .min_by(|a, b| a.nll.total_cmp(&b.nll))
}

/// Store the tuned MC settings as `dir/mc.json` (atomically).
pub fn write_tuned(dir: &std::path::Path, t: &TunedMc) -> Result<()> {
    let path = dir.join("mc.json");
    let bytes = serde_json::to_vec_pretty(t).map_err(|source| EstimatorError::Json {
        what: path.display().to_string(),
        source,
    })?;
    crate::train::write_atomic(&path, &bytes)
}
