//! Offline evaluation on the model's test split (paper Fig. 4): the `evaluate` stage.
//!
//! Predictions (ADF + MC dropout with the tuned settings) are ordered by ground truth, one
//! parameter at a time, and fed through a 1-D Kalman filter (`controller::KalmanFilter1d`,
//! process variance Q per step, measurement variance = the network's variance, recalibrated
//! by `mc.json`'s `var_scale` unless a flag overrides the tuned MC settings: the σ `predict`
//! prints and `servo`'s filter uses, [`McOverrides::var_scale`]). Writes
//! OUT_DIR/offline.json, predictions.csv, offline_x.png, offline_yaw.png, sigma_vs_label.png,
//! bias.png (the mean signed error in bins of the true label, ± 2 standard errors).
//!
//! offline.json: `mae_x_mm`, `mae_yaw_deg` (raw), `*_filtered`, `nll` (mean Gaussian NLL
//! per sample, x in mm + yaw in degrees, nats), `coverage_1sigma` / `coverage_2sigma`
//! (fraction of the 2·N errors within 1σ / 2σ, both parameters pooled; expected 0.683 /
//! 0.954), plus per-parameter coverage and the MC settings used; the uncertainty quality per
//! parameter (`estimator::quality`): `spearman_*`, `ause_*`, `nll_*` beside
//! `nll_constant_sigma_*` (one σ fitted on the validation errors), `sigma_decile_ratio_*`,
//! `mae_by_sigma_decile_*`, `reliability_*`, and the post-hoc recalibrated `*_recalibrated_*`
//! (one variance scale per parameter, fitted on validation) reported apart from the raw
//! method. Plots: sparsification.png, reliability.png.

use crate::error::{Result, StageError};
use controller::KalmanFilter1d;
use estimator::{DropoutPlacement, McConfig, Model, PosePrediction, TunedMc};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The `evaluate` stage's settings (the command's flags).
#[derive(Debug, Clone, clap::Args)]
pub struct EvaluateOptions {
    /// Model folder (trained, ideally tuned). Default: the committed default model,
    /// results/model (or $TACTILE_BENCH_MODEL).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The dataset the model was trained on (its test split is used).
    #[arg(long)]
    pub data: PathBuf,
    /// The dataset's column names and image preprocessing.
    #[command(flatten)]
    pub layout: crate::layout::LayoutOptions,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Kalman process variance for x, mm² per step (paper 0.1), in [0, 1e6].
    #[arg(long, default_value_t = 0.1, value_parser = crate::args::finite_in(0.0, 1e6))]
    pub q_x: f64,
    /// Kalman process variance for yaw, deg² per step (paper 1), in [0, 1e6].
    #[arg(long, default_value_t = 1.0, value_parser = crate::args::finite_in(0.0, 1e6))]
    pub q_yaw: f64,
    #[command(flatten)]
    /// MC-dropout overrides of the tuned settings.
    pub mc: McOverrides,
    /// Use `--data` although it is not the dataset the model was trained on (by
    /// MODEL/dataset.json): its test split may then hold training images.
    #[arg(long)]
    pub other_dataset: bool,
    /// Also record the test images with prediction, truth and σ for the rerun viewer into
    /// FILE.rrd (`tactile_bench::recording`).
    #[cfg(feature = "rerun")]
    #[arg(long, value_name = "FILE.rrd")]
    pub rerun: Option<PathBuf>,
}

/// MC-dropout settings that override the model's tuned ones (`predict`, `evaluate`).
#[derive(Debug, Clone, clap::Args)]
pub struct McOverrides {
    /// MC samples, in [1, 10000] (default: the tuned value).
    #[arg(long, value_parser = crate::args::int_in(1usize, 10_000))]
    pub samples: Option<usize>,
    /// MC dropout rate p_MC in [0, 1) (default: the tuned value).
    #[arg(long)]
    pub p: Option<f64>,
    /// Dropout placement: head_only or every_block (default: the tuned one).
    #[arg(long)]
    pub placement: Option<DropoutPlacement>,
    /// Seed of the MC-dropout masks.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl McOverrides {
    /// The line to print when `model` (in `dir`) has no `mc.json` and these overrides do
    /// not set every MC setting: what stands in for the tuned values (`None` otherwise).
    pub fn untuned_note(&self, model: &Model, dir: &std::path::Path) -> Option<String> {
        let all_set = self.samples.is_some() && self.p.is_some() && self.placement.is_some();
        (!model.is_tuned() && !all_set).then(|| {
            let d = McConfig::default();
            format!(
                "note: {} has no mc.json (not tuned): using the paper's MC settings n = {}, \
                 p = {} ({:?}) where no flag sets them; run `tactile-bench tune` first",
                dir.display(),
                d.samples,
                d.p,
                d.placement
            )
        })
    }

    /// The variance scales σ is reported with: the model's recalibration (`mc.json`'s
    /// `var_scale`) when no flag overrides its tuned MC settings, else [1, 1] (the scales
    /// were fitted for the tuned settings). `predict`, `evaluate` and `servo` use this one
    /// rule, so the same model and flags give the same σ in all three.
    pub fn var_scale(&self, model: &Model) -> [f64; 2] {
        let overridden = self.samples.is_some() || self.p.is_some() || self.placement.is_some();
        if overridden {
            [1.0, 1.0]
        } else {
            model.var_scale()
        }
    }

    /// The model's tuned settings with these overrides, validated.
    pub fn resolve(&self, model: &Model) -> estimator::Result<McConfig> {
        let t = model.tuned_mc();
        McConfig::new(
            self.samples.unwrap_or(t.samples),
            self.p.unwrap_or(t.p),
            self.placement.unwrap_or(t.placement),
        )
    }
}

/// The numbers of `offline.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Offline {
    /// MAE of the raw x predictions, mm.
    pub mae_x_mm: f64,
    /// MAE of the raw yaw predictions, deg.
    pub mae_yaw_deg: f64,
    /// MAE of x after the 1-D Kalman filter over the truth-ordered sequence, mm.
    pub mae_x_mm_filtered: f64,
    /// MAE of the filtered yaw, deg.
    pub mae_yaw_deg_filtered: f64,
    /// Mean Gaussian NLL per sample (x in mm + yaw in deg), nats.
    pub nll: f64,
    /// Fraction of the errors within 1σ, both parameters pooled.
    pub coverage_1sigma: f64,
    /// Fraction within 2σ, both parameters pooled.
    pub coverage_2sigma: f64,
    /// Fraction of x errors within 1σ.
    pub coverage_1sigma_x: f64,
    /// Fraction of x errors within 2σ.
    pub coverage_2sigma_x: f64,
    /// Fraction of yaw errors within 1σ.
    pub coverage_1sigma_yaw: f64,
    /// Fraction of yaw errors within 2σ.
    pub coverage_2sigma_yaw: f64,
    /// Test images evaluated.
    pub n_test: usize,
    /// MC samples per prediction.
    pub mc_samples: usize,
    /// MC-dropout rate.
    pub p_mc: f64,
    /// Dropout placement (`head_only`, `every_block`).
    pub placement: String,
    /// Kalman process variance of x, mm² per step.
    pub q_x_mm2: f64,
    /// Kalman process variance of yaw, deg² per step.
    pub q_yaw_deg2: f64,
    /// Uncertainty method (`estimator::Method`; empty in files written before it).
    #[serde(default)]
    pub method: String,
    /// Spearman ρ(|error|, σ) of x.
    #[serde(default)]
    pub spearman_x: f64,
    /// AUSE of x (area between the sparsification and oracle curves, normalised by the MAE).
    #[serde(default)]
    pub ause_x: f64,
    /// Mean Gaussian NLL of x with the predicted σ, nats.
    #[serde(default)]
    pub nll_x: f64,
    /// Mean Gaussian NLL of x with one constant σ fitted on the validation errors, nats.
    #[serde(default)]
    pub nll_constant_sigma_x: f64,
    /// MAE of the 10 % highest-σ x predictions over that of the 10 % lowest.
    #[serde(default)]
    pub sigma_decile_ratio_x: f64,
    /// MAE of x (mm) in each σ decile, lowest σ first.
    #[serde(default)]
    pub mae_by_sigma_decile_x: Vec<f64>,
    /// Reliability diagram of x: (nominal, observed) coverage of μ ± z·σ.
    #[serde(default)]
    pub reliability_x: Vec<(f64, f64)>,
    /// Post-hoc recalibration: the variance scale of x fitted on validation (1 = none).
    #[serde(default)]
    pub var_scale_x: f64,
    /// NLL of x after recalibration, nats.
    #[serde(default)]
    pub nll_recalibrated_x: f64,
    /// Fraction of x errors within 1σ after recalibration.
    #[serde(default)]
    pub coverage_1sigma_recalibrated_x: f64,
    /// Fraction of x errors within 2σ after recalibration.
    #[serde(default)]
    pub coverage_2sigma_recalibrated_x: f64,
    /// Spearman ρ(|error|, σ) of yaw.
    #[serde(default)]
    pub spearman_yaw: f64,
    /// AUSE of yaw (area between the sparsification and oracle curves, normalised by the MAE).
    #[serde(default)]
    pub ause_yaw: f64,
    /// Mean Gaussian NLL of yaw with the predicted σ, nats.
    #[serde(default)]
    pub nll_yaw: f64,
    /// Mean Gaussian NLL of yaw with one constant σ fitted on the validation errors, nats.
    #[serde(default)]
    pub nll_constant_sigma_yaw: f64,
    /// MAE of the 10 % highest-σ yaw predictions over that of the 10 % lowest.
    #[serde(default)]
    pub sigma_decile_ratio_yaw: f64,
    /// MAE of yaw (deg) in each σ decile, lowest σ first.
    #[serde(default)]
    pub mae_by_sigma_decile_yaw: Vec<f64>,
    /// Reliability diagram of yaw: (nominal, observed) coverage of μ ± z·σ.
    #[serde(default)]
    pub reliability_yaw: Vec<(f64, f64)>,
    /// Post-hoc recalibration: the variance scale of yaw fitted on validation (1 = none).
    #[serde(default)]
    pub var_scale_yaw: f64,
    /// NLL of yaw after recalibration, nats.
    #[serde(default)]
    pub nll_recalibrated_yaw: f64,
    /// Fraction of yaw errors within 1σ after recalibration.
    #[serde(default)]
    pub coverage_1sigma_recalibrated_yaw: f64,
    /// Fraction of yaw errors within 2σ after recalibration.
    #[serde(default)]
    pub coverage_2sigma_recalibrated_yaw: f64,
    /// Mean predicted variance of x on validation, mm² (the R of `kalman-constant-r`).
    #[serde(default)]
    pub val_mean_var_x_mm2: f64,
    /// Mean predicted variance of yaw on validation, deg².
    #[serde(default)]
    pub val_mean_var_yaw_deg2: f64,
    /// Mean signed error (prediction − truth) of x on the test split, mm.
    #[serde(default)]
    pub mean_error_x_mm: f64,
    /// Mean signed error of yaw, deg.
    #[serde(default)]
    pub mean_error_yaw_deg: f64,
    /// Mean signed x error in [`BIAS_BINS`] equal-width bins of the true x.
    #[serde(default)]
    pub bias_bins_x: Vec<BiasBin>,
    /// Mean signed yaw error in bins of the true yaw.
    #[serde(default)]
    pub bias_bins_yaw: Vec<BiasBin>,
}

/// Bins of the true label in the bias profile.
pub const BIAS_BINS: usize = 8;

/// The mean signed error of the test predictions whose true label falls in `[lo, hi)` (the
/// last bin includes `hi`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BiasBin {
    /// The bin's lower edge (of the true label).
    pub lo: f64,
    /// Its upper edge.
    pub hi: f64,
    /// Predictions in the bin.
    pub n: usize,
    /// Mean of prediction − truth (NaN, written as `null`, for an empty bin).
    #[serde(deserialize_with = "nan_if_null")]
    pub mean: f64,
    /// Its standard error (sd / √n; NaN, written as `null`, below two predictions).
    #[serde(deserialize_with = "nan_if_null")]
    pub se: f64,
}

/// A number, or `null` as NaN (serde_json writes NaN as `null`).
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// The bias profile: `bins` equal-width bins over the range of `truth`, each with the mean
/// signed error `pred − truth` and its standard error.
pub fn bias_bins(truth: &[f64], pred: &[f64], bins: usize) -> Vec<BiasBin> {
    let lo = truth.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = truth.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if bins == 0 || hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        return Vec::new();
    }
    let w = (hi - lo) / bins as f64;
    let mut errs: Vec<Vec<f64>> = vec![Vec::new(); bins];
    for (t, p) in truth.iter().zip(pred) {
        let k = (((t - lo) / w) as usize).min(bins - 1);
        errs[k].push(p - t);
    }
    errs.iter()
        .enumerate()
        .map(|(k, e)| {
            let n = e.len();
            let (mean, var) = crate::stats::mean_sample_var(e);
            let se = if n >= 2 {
                (var / n as f64).sqrt()
            } else {
                f64::NAN
            };
            BiasBin {
                lo: lo + k as f64 * w,
                hi: lo + (k + 1) as f64 * w,
                n,
                mean: if n == 0 { f64::NAN } else { mean },
                se,
            }
        })
        .collect()
}

fn mean_error(truth: &[f64], pred: &[f64]) -> f64 {
    truth.iter().zip(pred).map(|(t, p)| p - t).sum::<f64>() / truth.len().max(1) as f64
}

/// One parameter's test predictions ordered by ground truth, and their filtered values.
pub(crate) struct Ordered {
    pub(crate) truth: Vec<f64>,
    pub(crate) pred: Vec<f64>,
    pub(crate) var: Vec<f64>,
    pub(crate) filt: Vec<f64>,
}

fn order_and_filter(truth: &[f64], pred: &[f64], var: &[f64], q: f64) -> Ordered {
    let mut idx: Vec<usize> = (0..truth.len()).collect();
    idx.sort_by(|&a, &b| truth[a].total_cmp(&truth[b]));
    let mut kf = KalmanFilter1d::new(q);
    let mut o = Ordered {
        truth: vec![],
        pred: vec![],
        var: vec![],
        filt: vec![],
    };
    for i in idx {
        let f = kf
            .step(Some(pred[i]), var[i])
            .map(|s| s.0)
            .unwrap_or(pred[i]);
        o.truth.push(truth[i]);
        o.pred.push(pred[i]);
        o.var.push(var[i]);
        o.filt.push(f);
    }
    o
}

fn mae(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() / a.len().max(1) as f64
}

fn coverage(o: &Ordered, k: f64) -> f64 {
    let n = o.truth.len().max(1) as f64;
    o.truth
        .iter()
        .zip(&o.pred)
        .zip(&o.var)
        .filter(|((t, p), v)| (*t - *p).abs() <= k * v.sqrt())
        .count() as f64
        / n
}

impl std::fmt::Display for Offline {
    /// The one-line summary `evaluate` prints.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "test n={}: MAE x {:.3} → {:.3} mm filtered, yaw {:.2} → {:.2}° filtered; NLL {:.3}; coverage 1σ {:.3}, 2σ {:.3}; {}: ρ x {:.2} yaw {:.2}, NLL x {:.3} (constant σ {:.3}) yaw {:.3} ({:.3}), top/bottom σ-decile MAE x {:.2} yaw {:.2}",
            self.n_test,
            self.mae_x_mm,
            self.mae_x_mm_filtered,
            self.mae_yaw_deg,
            self.mae_yaw_deg_filtered,
            self.nll,
            self.coverage_1sigma,
            self.coverage_2sigma,
            self.method,
            self.spearman_x,
            self.spearman_yaw,
            self.nll_x,
            self.nll_constant_sigma_x,
            self.nll_yaw,
            self.nll_constant_sigma_yaw,
            self.sigma_decile_ratio_x,
            self.sigma_decile_ratio_yaw,
        )
    }
}

/// Evaluate the model on its test split and write `offline.json`, `predictions.csv` and the
/// plots into `args.out`.
pub fn evaluate(args: &EvaluateOptions) -> Result<Offline> {
    crate::train::quiet_candle_threads();
    crate::out_dir::check(&args.out, crate::out_dir::FolderKind::Evaluation)?;
    let model_dir = crate::default_model::resolve(args.model.as_deref())?;
    let model = Model::load(&model_dir)?;
    if let Some(warning) = crate::fingerprint::check(&model_dir, &args.data, args.other_dataset)? {
        eprintln!("{warning}");
    }
    let mc = args.mc.resolve(&model)?;
    for (name, q) in [("--q-x", args.q_x), ("--q-yaw", args.q_yaw)] {
        if !(q.is_finite() && q >= 0.0) {
            return Err(StageError::Flag(format!(
                "{name} = {q}: the process variance must be ≥ 0"
            )));
        }
    }
    if !model.is_tuned() {
        eprintln!(
            "note: {} is not tuned; using p_MC = {}, n = {}",
            model_dir.display(),
            mc.p,
            mc.samples
        );
    }
    let ds = args.layout.load(&args.data)?;
    let split = model.split()?;
    let idx = ds.indices_of(&split.test)?;
    let val = ds.indices_of(&split.val)?;
    // The tuned method with the overrides; the validation split gives the constant-σ
    // baseline and the mean variance.
    let mut tuned = model
        .tuned()
        .cloned()
        .unwrap_or_else(|| TunedMc::new(mc, f64::NAN));
    tuned.mc = mc;
    let a = estimator::assess(&model, &tuned, &ds, &val, &idx, args.mc.seed)?;
    // σ as predict and servo report it (recalibrated unless a flag overrides the tuning).
    let k = args.mc.var_scale(&model);
    let scaled: Vec<PosePrediction> = a
        .predictions
        .iter()
        .map(|p| PosePrediction {
            var_x_mm2: p.var_x_mm2 * k[0],
            var_yaw_deg2: p.var_yaw_deg2 * k[1],
            ..*p
        })
        .collect();
    let preds: &[PosePrediction] = &scaled;
    let tx: Vec<f64> = idx.iter().map(|&i| ds.samples[i].x_mm).collect();
    let ty: Vec<f64> = idx.iter().map(|&i| ds.samples[i].yaw_deg).collect();
    let ox = order_and_filter(
        &tx,
        &preds.iter().map(|p| p.x_mm).collect::<Vec<_>>(),
        &preds.iter().map(|p| p.var_x_mm2).collect::<Vec<_>>(),
        args.q_x,
    );
    let oy = order_and_filter(
        &ty,
        &preds.iter().map(|p| p.yaw_deg).collect::<Vec<_>>(),
        &preds.iter().map(|p| p.var_yaw_deg2).collect::<Vec<_>>(),
        args.q_yaw,
    );
    let nll = preds
        .iter()
        .zip(tx.iter().zip(&ty))
        .map(|(p, (x, y))| estimator::tune::pose_nll(p, *x, *y))
        .sum::<f64>()
        / preds.len().max(1) as f64;
    let off = Offline {
        mae_x_mm: mae(&ox.truth, &ox.pred),
        mae_yaw_deg: mae(&oy.truth, &oy.pred),
        mae_x_mm_filtered: mae(&ox.truth, &ox.filt),
        mae_yaw_deg_filtered: mae(&oy.truth, &oy.filt),
        nll,
        coverage_1sigma: 0.5 * (coverage(&ox, 1.0) + coverage(&oy, 1.0)),
        coverage_2sigma: 0.5 * (coverage(&ox, 2.0) + coverage(&oy, 2.0)),
        coverage_1sigma_x: coverage(&ox, 1.0),
        coverage_2sigma_x: coverage(&ox, 2.0),
        coverage_1sigma_yaw: coverage(&oy, 1.0),
        coverage_2sigma_yaw: coverage(&oy, 2.0),
        n_test: idx.len(),
        mc_samples: mc.samples,
        p_mc: mc.p,
        placement: mc.placement.to_string(),
        q_x_mm2: args.q_x,
        q_yaw_deg2: args.q_yaw,
        method: a.method.to_string(),
        spearman_x: a.x.spearman,
        spearman_yaw: a.yaw.spearman,
        ause_x: a.x.ause,
        ause_yaw: a.yaw.ause,
        nll_x: a.x.nll,
        nll_yaw: a.yaw.nll,
        nll_constant_sigma_x: a.x.nll_constant_sigma,
        nll_constant_sigma_yaw: a.yaw.nll_constant_sigma,
        sigma_decile_ratio_x: a.x.decile_ratio,
        sigma_decile_ratio_yaw: a.yaw.decile_ratio,
        mae_by_sigma_decile_x: a.x.mae_by_decile.clone(),
        mae_by_sigma_decile_yaw: a.yaw.mae_by_decile.clone(),
        reliability_x: a.x.reliability.clone(),
        reliability_yaw: a.yaw.reliability.clone(),
        var_scale_x: a.var_scale[0],
        var_scale_yaw: a.var_scale[1],
        nll_recalibrated_x: a.x_recalibrated.nll,
        nll_recalibrated_yaw: a.yaw_recalibrated.nll,
        coverage_1sigma_recalibrated_x: a.x_recalibrated.coverage_1sigma,
        coverage_2sigma_recalibrated_x: a.x_recalibrated.coverage_2sigma,
        coverage_1sigma_recalibrated_yaw: a.yaw_recalibrated.coverage_1sigma,
        coverage_2sigma_recalibrated_yaw: a.yaw_recalibrated.coverage_2sigma,
        val_mean_var_x_mm2: a.val_mean_var[0],
        val_mean_var_yaw_deg2: a.val_mean_var[1],
        mean_error_x_mm: mean_error(&ox.truth, &ox.pred),
        mean_error_yaw_deg: mean_error(&oy.truth, &oy.pred),
        bias_bins_x: bias_bins(&ox.truth, &ox.pred, BIAS_BINS),
        bias_bins_yaw: bias_bins(&oy.truth, &oy.pred, BIAS_BINS),
    };
    std::fs::create_dir_all(&args.out)?;
    crate::io::write_atomic(
        &args.out.join("offline.json"),
        serde_json::to_string_pretty(&off)?.as_bytes(),
    )?;
    // σ raw (the method's own) and as deployed (× the recalibration scale `k`, what `servo`
    // and `predict` use).
    let mut csv = String::from(
        "sensor_image,x_mm,yaw_deg,pred_x_mm,pred_yaw_deg,sigma_x_mm,sigma_yaw_deg,sigma_x_mm_deployed,sigma_yaw_deg_deployed\n",
    );
    for (p, &i) in a.predictions.iter().zip(&idx) {
        let s = &ds.samples[i];
        csv.push_str(&format!(
            "{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4}\n",
            s.name,
            s.x_mm,
            s.yaw_deg,
            p.x_mm,
            p.yaw_deg,
            p.var_x_mm2.sqrt(),
            p.var_yaw_deg2.sqrt(),
            (p.var_x_mm2 * k[0]).sqrt(),
            (p.var_yaw_deg2 * k[1]).sqrt()
        ));
    }
    crate::io::write_atomic(&args.out.join("predictions.csv"), csv.as_bytes())?;
    crate::plot::plot_ordered(&ox, "x (mm)", &args.out.join("offline_x.png"))?;
    crate::plot::plot_ordered(&oy, "yaw (deg)", &args.out.join("offline_yaw.png"))?;
    crate::plot::plot_sigma(&ox, &oy, &args.out.join("sigma_vs_label.png"))?;
    crate::plot::plot_bias(
        &off.bias_bins_x,
        &off.bias_bins_yaw,
        &args.out.join("bias.png"),
    )?;
    crate::plot::plot_sparsification(&a.x, &a.yaw, &args.out.join("sparsification.png"))?;
    crate::plot::plot_reliability(&a.x, &a.yaw, &args.out.join("reliability.png"))?;
    #[cfg(feature = "rerun")]
    if let Some(path) = &args.rerun {
        let points: Vec<crate::recording::TestPoint> = preds
            .iter()
            .zip(&idx)
            .map(|(p, &i)| {
                let s = &ds.samples[i];
                crate::recording::TestPoint {
                    pixels: &s.pixels,
                    prediction: *p,
                    truth: (s.x_mm, s.yaw_deg),
                }
            })
            .collect();
        crate::recording::record_evaluation(path, &points)?;
    }
    Ok(off)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bias profile: equal-width bins over the truth's range (the maximum in the last
    /// bin), each bin's mean signed error and its standard error, an empty bin as NaN.
    #[test]
    fn bias_bins_give_the_mean_signed_error_per_bin() {
        // Truth 0..=3 in four bins of width 0.75; errors +0.1 / −0.1 alternating in bin 0,
        // +0.5 in bin 1, none in bin 2, −0.2 at the maximum (bin 3).
        let truth = [0.0, 0.1, 0.2, 0.3, 1.0, 1.1, 3.0];
        let pred = [0.1, 0.0, 0.3, 0.2, 1.5, 1.6, 2.8];
        let b = bias_bins(&truth, &pred, 4);
        assert_eq!(b.len(), 4);
        assert_eq!((b[0].lo, b[3].hi), (0.0, 3.0));
        assert_eq!(b.iter().map(|b| b.n).collect::<Vec<_>>(), [4, 2, 0, 1]);
        assert!(b[0].mean.abs() < 1e-12);
        // sd of ±0.1 (n − 1 denominator) is 0.1155; se = sd / 2.
        assert!((b[0].se - (0.04f64 / 3.0).sqrt() / 2.0).abs() < 1e-12);
        assert!((b[1].mean - 0.5).abs() < 1e-12 && b[1].se.abs() < 1e-12);
        assert!(b[2].mean.is_nan());
        assert!((b[3].mean + 0.2).abs() < 1e-12 && b[3].se.is_nan());
        assert!((mean_error(&truth, &pred) - 0.8 / 7.0).abs() < 1e-12);
        assert!(bias_bins(&[1.0, 1.0], &[1.0, 2.0], 4).is_empty());
        // offline.json round trip: an empty bin's NaN is written as null and read back.
        let back: Vec<BiasBin> = serde_json::from_str(&serde_json::to_string(&b).unwrap()).unwrap();
        assert!(back[2].mean.is_nan() && back[3].se.is_nan());
        assert_eq!((back[1].n, back[1].mean), (b[1].n, b[1].mean));
    }
}
