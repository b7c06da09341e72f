//! The uncertainty methods, side by side, and their tuning on the validation split.
//!
//! | method | trained with | uncertainty at inference |
//! |---|---|---|
//! | `adf-mc-head` | MSE, dropout p_tr on the head's hidden layer | ADF + MC dropout on the head only (the trunk runs once) |
//! | `adf-mc-framework` | MSE, the framework's Dropout2d in the trunk ([`DropoutPlacement::Framework`]) | ADF + MC dropout in the trunk, n samples as one batch after the stem; p_MC and σ0² tuned jointly |
//! | `hetero` | β-NLL with the log-variance head (`hetero.rs`) | the head's σ² (+ the small ADF variance), one pass |
//! | `hetero-mc` | the same | the head's σ² averaged over head-MC samples + the spread of their means |
//! | `adf-mc-every-block` | MSE, element dropout after every block and in the head | ADF + MC through the whole net (kept for older model folders) |
//!
//! Any of them can be recalibrated post hoc: one variance scale per parameter fitted on
//! validation by NLL ([`crate::quality::recalibration_scale`]); [`MethodTune::var_scale`]
//! holds it and [`crate::UncertainPredictor::with_var_scale`] applies it.

use crate::config::{AdfConfig, DropoutPlacement, McConfig, NetConfig};
use crate::data::Dataset;
use crate::error::{EstimatorError, Result};
use crate::model::PosePrediction;
use crate::model::{Model, TunedMc};
use crate::quality::{fit_constant_var, recalibration_scale, ParamQuality};
use crate::tune::{best_row, tune, TuneRow, TuneSpec};
use serde::{Deserialize, Serialize};

/// One uncertainty method (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    AdfMcHead,
    AdfMcFramework,
    Hetero,
    HeteroMc,
    AdfMcEveryBlock,
}

impl Method {
    /// Every method, in report order.
    pub const ALL: [Method; 5] = [
        Method::AdfMcHead,
        Method::AdfMcFramework,
        Method::Hetero,
        Method::HeteroMc,
        Method::AdfMcEveryBlock,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Method::AdfMcHead => "adf-mc-head",
            Method::AdfMcFramework => "adf-mc-framework",
            Method::Hetero => "hetero",
            Method::HeteroMc => "hetero-mc",
            Method::AdfMcEveryBlock => "adf-mc-every-block",
        }
    }

    /// Where the MC dropout sits at inference.
    pub fn placement(self) -> DropoutPlacement {
        match self {
            Method::AdfMcHead | Method::Hetero | Method::HeteroMc => DropoutPlacement::HeadOnly,
            Method::AdfMcFramework => DropoutPlacement::Framework,
            Method::AdfMcEveryBlock => DropoutPlacement::EveryBlock,
        }
    }

    /// Whether the method needs the log-variance head.
    pub fn needs_log_var(self) -> bool {
        matches!(self, Method::Hetero | Method::HeteroMc)
    }

    /// Whether the method samples dropout masks (all but `hetero`).
    pub fn samples_masks(self) -> bool {
        self != Method::Hetero
    }

    /// The network to train for this method: `base` with the log-variance head and the
    /// training dropout placement set (`hetero` and `hetero-mc` train the same network).
    pub fn net(self, base: &NetConfig) -> NetConfig {
        NetConfig {
            log_var: self.needs_log_var(),
            train_dropout: self.placement(),
            ..base.clone()
        }
    }

    /// Check that a model trained with `net` can run this method.
    pub fn check(self, net: &NetConfig) -> Result<()> {
        if self.needs_log_var() && !net.log_var {
            return Err(EstimatorError::invalid(
                "method",
                self,
                "needs a model trained with the log-variance head (net.log_var = true)",
            ));
        }
        Ok(())
    }

    /// `model` as this method runs it: without its log-variance head for the methods that
    /// do not use one.
    pub fn model(self, model: &Model) -> Model {
        if self.needs_log_var() {
            model.clone()
        } else {
            model.without_log_var()
        }
    }

    /// The method a model and MC setting amount to.
    pub fn of(net: &NetConfig, mc: &McConfig) -> Method {
        match (net.log_var, mc.placement) {
            (true, _) if mc.p == 0.0 || mc.samples == 1 => Method::Hetero,
            (true, _) => Method::HeteroMc,
            (false, DropoutPlacement::HeadOnly) => Method::AdfMcHead,
            (false, DropoutPlacement::Framework) => Method::AdfMcFramework,
            (false, DropoutPlacement::EveryBlock) => Method::AdfMcEveryBlock,
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Method::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Method::ALL.iter().map(|m| m.as_str()).collect();
                format!(
                    "unknown method '{s}' (expected one of {})",
                    names.join(", ")
                )
            })
    }
}

/// What [`tune_method`] sweeps.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodTuneSpec {
    pub method: Method,
    /// p_MC values (ignored for `hetero`, which uses p = 0 and one sample).
    pub ps: Vec<f64>,
    /// MC samples per prediction (paper 13).
    pub samples: usize,
    /// ADF input variances σ0² to sweep jointly with p (pixel/255)²; empty = the model's own.
    pub input_vars: Vec<f64>,
    /// Seed of the dropout masks (the same for every setting).
    pub seed: u64,
}

/// One (σ0², p_MC) point of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JointRow {
    pub input_var: f64,
    #[serde(flatten)]
    pub row: TuneRow,
}

/// The result of [`tune_method`].
#[derive(Debug, Clone, PartialEq)]
pub struct MethodTune {
    pub method: Method,
    /// Every point, σ0²-major.
    pub rows: Vec<JointRow>,
    /// The point with the lowest validation NLL.
    pub best: JointRow,
    /// The MC setting at `best`.
    pub mc: McConfig,
    /// Post-hoc recalibration at `best`: variance scales (x, yaw) minimising the validation
    /// NLL (1 = already calibrated).
    pub var_scale: [f64; 2],
    /// Validation NLL (x mm + yaw deg) after recalibration.
    pub nll_recalibrated: f64,
}

impl MethodTune {
    /// The `mc.json` contents: the method, its MC settings and σ0², the recalibration.
    pub fn tuned(&self) -> TunedMc {
        TunedMc {
            mc: self.mc,
            nll: self.best.row.nll,
            method: Some(self.method),
            input_var: Some(self.best.input_var),
            var_scale: Some(self.var_scale),
            nll_recalibrated: Some(self.nll_recalibrated),
        }
    }

    /// The ADF constants at `best` (the model's, with the tuned σ0²).
    pub fn adf(&self, model: &Model) -> AdfConfig {
        AdfConfig {
            input_var: self.best.input_var,
            ..model.info().adf
        }
    }
}

/// Tune `spec.method` on the dataset samples `idx` (normally the validation split): sweep
/// σ0² × p_MC by Gaussian NLL ([`tune`] for each σ0²), pick the minimum, and fit the
/// recalibration scales there. `progress(done, total)` counts sweep points.
pub fn tune_method(
    model: &Model,
    ds: &Dataset,
    idx: &[usize],
    spec: &MethodTuneSpec,
    mut progress: impl FnMut(usize, usize),
) -> Result<MethodTune> {
    spec.method.check(&model.info().net)?;
    let model = &spec.method.model(model);
    let (ps, samples) = if spec.method.samples_masks() {
        (spec.ps.clone(), spec.samples)
    } else {
        (vec![0.0], 1)
    };
    let ivs = if spec.input_vars.is_empty() {
        vec![model.info().adf.input_var]
    } else {
        spec.input_vars.clone()
    };
    let total = ivs.len() * ps.len();
    let placement = spec.method.placement();
    let mut rows = Vec::with_capacity(total);
    for (k, &iv) in ivs.iter().enumerate() {
        let m = model.with_adf(AdfConfig {
            input_var: iv,
            ..model.info().adf
        })?;
        let ts = TuneSpec {
            ps: ps.clone(),
            samples,
            placement,
            seed: spec.seed,
        };
        let done = k * ps.len();
        for row in tune(&m, ds, idx, &ts, |j, _| progress(done + j, total))? {
            rows.push(JointRow { input_var: iv, row });
        }
    }
    let best_p = best_row(&rows.iter().map(|r| r.row).collect::<Vec<_>>()).ok_or_else(|| {
        EstimatorError::Numerical("every tuning point gave a non-finite NLL".into())
    })?;
    let best = *rows
        .iter()
        .find(|r| r.row == best_p)
        .ok_or(EstimatorError::Internal(
            "the best tuning row is not among the rows",
        ))?;
    let mc = McConfig::new(samples, best.row.p, placement)?;
    let m = model.with_adf(AdfConfig {
        input_var: best.input_var,
        ..model.info().adf
    })?;
    let (var_scale, nll_recalibrated) = fit_var_scale(&m, mc, ds, idx, spec.seed)?;
    Ok(MethodTune {
        method: spec.method,
        rows,
        best,
        mc,
        var_scale,
        nll_recalibrated,
    })
}

/// One method's quality on a held-out split, raw and recalibrated (see [`assess`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Assessment {
    pub method: Method,
    pub mc: McConfig,
    /// ADF input variance σ0² used.
    pub input_var: f64,
    /// Recalibration scales (x, yaw) fitted on validation.
    pub var_scale: [f64; 2],
    /// Validation NLL (x mm + yaw deg, nats per sample), raw and recalibrated.
    pub val_nll: f64,
    pub val_nll_recalibrated: f64,
    /// Mean predicted variance on validation (mm², deg²): the R of `kalman-constant-r`.
    pub val_mean_var: [f64; 2],
    /// Quality on the held-out split, the constant-σ baseline fitted on validation errors.
    pub x: ParamQuality,
    pub yaw: ParamQuality,
    /// The same with the variances scaled by `var_scale`.
    pub x_recalibrated: ParamQuality,
    pub yaw_recalibrated: ParamQuality,
    /// Held-out predictions (raw), in the order of `test`.
    #[serde(skip)]
    pub predictions: Vec<PosePrediction>,
}

/// Errors (prediction − truth) and variances per parameter.
fn errors(ds: &Dataset, idx: &[usize], preds: &[PosePrediction]) -> ([Vec<f64>; 2], [Vec<f64>; 2]) {
    let mut e = [Vec::with_capacity(idx.len()), Vec::with_capacity(idx.len())];
    let mut v = [Vec::with_capacity(idx.len()), Vec::with_capacity(idx.len())];
    for (p, &i) in preds.iter().zip(idx) {
        let s = &ds.samples[i];
        e[0].push(p.x_mm - s.x_mm);
        e[1].push(p.yaw_deg - s.yaw_deg);
        v[0].push(p.var_x_mm2);
        v[1].push(p.var_yaw_deg2);
    }
    (e, v)
}

/// Predict `idx` with `mc` (masks seeded by `seed`).
fn predict_idx(
    model: &Model,
    mc: McConfig,
    ds: &Dataset,
    idx: &[usize],
    seed: u64,
) -> Result<Vec<PosePrediction>> {
    let px: Vec<&[u8]> = idx
        .iter()
        .map(|&i| ds.samples[i].pixels.as_slice())
        .collect();
    model.uncertain(mc, seed).predict_pixels(&px)
}

/// Assess a tuned method (`mc.json` contents, e.g. [`MethodTune::tuned`]): predict the
/// validation split `val` (for the constant-σ baseline and the constant R) and the held-out
/// split `test`, and compute every measure of [`crate::quality`] per parameter, raw and
/// recalibrated.
pub fn assess(
    model: &Model,
    tuned: &TunedMc,
    ds: &Dataset,
    val: &[usize],
    test: &[usize],
    seed: u64,
) -> Result<Assessment> {
    let method = tuned
        .method
        .unwrap_or_else(|| Method::of(&model.info().net, &tuned.mc));
    method.check(&model.info().net)?;
    let adf = AdfConfig {
        input_var: tuned.input_var.unwrap_or(model.info().adf.input_var),
        ..model.info().adf
    };
    let m = method.model(model).with_adf(adf)?;
    let (ev, vv) = errors(ds, val, &predict_idx(&m, tuned.mc, ds, val, seed)?);
    let preds = predict_idx(&m, tuned.mc, ds, test, seed.wrapping_add(1))?;
    let (et, vt) = errors(ds, test, &preds);
    let k = tuned.var_scale.unwrap_or([1.0, 1.0]);
    let q = |j: usize, scale: f64| -> Result<ParamQuality> {
        let sig: Vec<f64> = vt[j].iter().map(|v| (scale * v).sqrt()).collect();
        ParamQuality::compute(&et[j], &sig, fit_constant_var(&ev[j])?)
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    Ok(Assessment {
        method,
        mc: tuned.mc,
        input_var: adf.input_var,
        var_scale: k,
        val_nll: tuned.nll,
        val_nll_recalibrated: tuned.nll_recalibrated.unwrap_or(tuned.nll),
        val_mean_var: [mean(&vv[0]), mean(&vv[1])],
        x: q(0, 1.0)?,
        yaw: q(1, 1.0)?,
        x_recalibrated: q(0, k[0])?,
        yaw_recalibrated: q(1, k[1])?,
        predictions: preds,
    })
}

/// Predict the samples `idx` with `mc` (masks seeded by `seed`) and fit one variance scale
/// per parameter by NLL; returns the scales and the NLL (x mm + yaw deg, nats per sample)
/// after scaling.
pub fn fit_var_scale(
    model: &Model,
    mc: McConfig,
    ds: &Dataset,
    idx: &[usize],
    seed: u64,
) -> Result<([f64; 2], f64)> {
    let ([ex, ey], [vx, vy]) = errors(ds, idx, &predict_idx(model, mc, ds, idx, seed)?);
    let k = [
        recalibration_scale(&ex, &vx)?,
        recalibration_scale(&ey, &vy)?,
    ];
    let nll = |e: &[f64], v: &[f64], k: f64| -> f64 {
        e.iter()
            .zip(v)
            .map(|(e, v)| crate::tune::gaussian_nll(*e, 0.0, k * v))
            .sum::<f64>()
            / e.len().max(1) as f64
    };
    Ok((k, nll(&ex, &vx, k[0]) + nll(&ey, &vy, k[1])))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::write_synthetic;
    use crate::fused::{images_to_tensor, FusedNet};
    use crate::net::{fill_keep_mask, init_network, stage_widths};
    use crate::train::{train, TrainConfig};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    type R = std::result::Result<(), Box<dyn std::error::Error>>;

    fn tiny(placement: DropoutPlacement, log_var: bool) -> NetConfig {
        NetConfig {
            width: 2,
            stem_kernel: 5,
            stem_stride: 4,
            stem_pool: true,
            hidden: 16,
            p_tr: 0.1,
            train_dropout: placement,
            log_var,
        }
    }

    fn image(seed: u64) -> Vec<u8> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..crate::IMAGE_SIZE * crate::IMAGE_SIZE)
            .map(|_| if rng.random_bool(0.3) { 255 } else { 0 })
            .collect()
    }

    #[test]
    fn method_names_round_trip_and_match_models() -> R {
        for m in Method::ALL {
            assert_eq!(m.as_str().parse::<Method>()?, m);
            let net = m.net(&NetConfig::default());
            let mc = McConfig::new(if m == Method::Hetero { 1 } else { 13 }, 0.2, m.placement())?;
            assert_eq!(Method::of(&net, &mc), m);
            m.check(&net)?;
        }
        assert!("nope".parse::<Method>().is_err());
        assert!(Method::HeteroMc.check(&NetConfig::default()).is_err());
        Ok(())
    }

    #[test]
    fn framework_without_dropout_is_the_adf_pass() -> R {
        let cfg = tiny(DropoutPlacement::Framework, false);
        let (varmap, _) = init_network(&cfg, 2)?;
        let fused = FusedNet::from_varmap(&cfg, AdfConfig::default(), &varmap)?;
        let img = image(3);
        let x = images_to_tensor(&[img.as_slice()])?;
        let (am, av) = fused.adf_forward(&x)?;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (m, v) = fused.mc_trunk(&x, true, &mut rng, 0.0, 3)?;
        for k in 0..2 {
            assert!((m[k] - am[0][k]).abs() < 1e-6, "{} vs {}", m[k], am[0][k]);
            assert!((v[k] - av[0][k]).abs() < 1e-6 * av[0][k] + 1e-12);
        }
        Ok(())
    }

    /// The batched framework pass against n separate deterministic forwards with the same
    /// channel masks (no input noise: each sample's ADF mean is then that forward exactly).
    #[test]
    fn framework_samples_match_masked_deterministic_forwards() -> R {
        let cfg = tiny(DropoutPlacement::Framework, false);
        let (varmap, _) = init_network(&cfg, 5)?;
        let adf0 = AdfConfig {
            input_var: 0.0,
            var_floor: 0.0,
        };
        let fused = FusedNet::from_varmap(&cfg, adf0, &varmap)?;
        let img = image(6);
        let x = images_to_tensor(&[img.as_slice()])?;
        let (p, n) = (0.3, 5);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut rng_ref = rng.clone();
        let (m, v) = fused.mc_trunk(&x, true, &mut rng, p, n)?;
        // Channels at each dropout: the stem, then (conv1, add) of each of the 8 blocks.
        let w = stage_widths(&cfg);
        let mut chans = vec![w[0]];
        for c in w {
            chans.extend([c; 4]);
        }
        let layers: Vec<Vec<f32>> = chans
            .iter()
            .map(|&c| {
                let mut m = vec![0f32; n * c];
                fill_keep_mask(&mut rng_ref, p, &mut m);
                m
            })
            .collect();
        let mut outs = Vec::new();
        for s in 0..n {
            let masks: Vec<Vec<f32>> = layers
                .iter()
                .zip(&chans)
                .map(|(l, &c)| l[s * c..(s + 1) * c].to_vec())
                .collect();
            let y = fused.forward_channel_masked(&x, &masks)?.to_vec2::<f32>()?;
            outs.push([y[0][0] as f64, y[0][1] as f64]);
        }
        let (wm, wv) = crate::adf::combine_mc(&outs, &vec![[0.0; 2]; n]);
        assert!(wv[0] > 0.0 && wv[1] > 0.0, "masks made no difference");
        for k in 0..2 {
            assert!((m[k] - wm[k]).abs() < 1e-5, "{} vs {}", m[k], wm[k]);
            assert!(
                (v[k] - wv[k]).abs() < 1e-5 * wv[k] + 1e-9,
                "{} vs {}",
                v[k],
                wv[k]
            );
        }
        Ok(())
    }

    #[test]
    fn framework_trains_and_hetero_tunes_with_recalibration() -> R {
        let dir = tempfile::tempdir()?;
        write_synthetic(dir.path(), 60, 31)?;
        let ds = Dataset::load(dir.path())?;
        let base = TrainConfig {
            epochs: 1,
            batch_size: 8,
            lr: 0.003,
            seed: 2,
            val_fraction: 0.2,
            test_fraction: 0.2,
            ..Default::default()
        };
        let fw = tempfile::tempdir()?;
        let cfg = TrainConfig {
            net: tiny(DropoutPlacement::Framework, false),
            ..base.clone()
        };
        train(&ds, &cfg, fw.path(), false, |_| {})?;
        let model = Model::load(fw.path())?;
        let val = ds.indices_of(&model.split()?.val)?;
        let spec = MethodTuneSpec {
            method: Method::AdfMcFramework,
            ps: vec![0.05, 0.2],
            samples: 4,
            input_vars: vec![1e-4, 1e-2],
            seed: 1,
        };
        let t = tune_method(&model, &ds, &val, &spec, |_, _| {})?;
        assert_eq!(t.rows.len(), 4);
        assert_eq!(t.mc.placement, DropoutPlacement::Framework);
        assert!(t.rows.iter().all(|r| r.row.nll >= t.best.row.nll));
        // Recalibration minimises the validation NLL in closed form: never worse.
        assert!(t.nll_recalibrated <= t.best.row.nll + 1e-9);

        let he = tempfile::tempdir()?;
        let cfg = TrainConfig {
            net: tiny(DropoutPlacement::HeadOnly, true),
            ..base
        };
        train(&ds, &cfg, he.path(), false, |_| {})?;
        let model = Model::load(he.path())?;
        let spec = MethodTuneSpec {
            method: Method::Hetero,
            ps: vec![0.1, 0.2],
            samples: 13,
            input_vars: vec![],
            seed: 1,
        };
        let t = tune_method(&model, &ds, &val, &spec, |_, _| {})?;
        assert_eq!((t.mc.samples, t.mc.p, t.rows.len()), (1, 0.0, 1));
        assert!(t.var_scale.iter().all(|s| s.is_finite() && *s > 0.0));
        assert!(t.nll_recalibrated <= t.best.row.nll + 1e-9);
        let test = ds.indices_of(&model.split()?.test)?;
        let a = assess(&model, &t.tuned(), &ds, &val, &test, 3)?;
        assert_eq!(
            (a.method, a.predictions.len(), a.x.n),
            (Method::Hetero, test.len(), test.len())
        );
        assert!(a.val_mean_var.iter().all(|v| *v > 0.0));
        // Recalibration only rescales σ: the ranks, hence ρ and AUSE, stay.
        assert_eq!(a.x.spearman, a.x_recalibrated.spearman);
        assert_eq!(a.yaw.ause, a.yaw_recalibrated.ause);
        let want = a.var_scale[0].sqrt() * a.x.mean_sigma;
        assert!((a.x_recalibrated.mean_sigma - want).abs() < 1e-9 * want);
        // adf-mc-head on the same model ignores the log-variance head: smaller variances.
        let head = MethodTuneSpec {
            method: Method::AdfMcHead,
            ps: vec![0.0],
            samples: 1,
            ..spec.clone()
        };
        let th = tune_method(&model, &ds, &val, &head, |_, _| {})?;
        assert!(th.best.row.mean_sigma_x_mm < t.best.row.mean_sigma_x_mm);
        // mc.json records the method; loading applies it (and old files still load).
        crate::tune::write_tuned(he.path(), &t.tuned())?;
        let back = Model::load(he.path())?;
        assert_eq!(back.method(), Method::Hetero);
        // (JSON keeps the scales to within the last bit.)
        let k = back.var_scale();
        assert!((0..2).all(|j| (k[j] - t.var_scale[j]).abs() < 1e-12 * t.var_scale[j]));
        assert!(back.info().net.log_var);
        crate::tune::write_tuned(he.path(), &th.tuned())?;
        let back = Model::load(he.path())?;
        assert_eq!(back.method(), Method::AdfMcHead);
        assert!(
            !back.info().net.log_var,
            "adf-mc-head drops the log-variance head"
        );
        std::fs::write(
            he.path().join("mc.json"),
            r#"{"mc": {"samples": 13, "p": 0.2, "placement": "head_only"}, "nll": 1.0}"#,
        )?;
        let old = Model::load(he.path())?;
        assert_eq!(
            (old.method(), old.var_scale()),
            (Method::HeteroMc, [1.0, 1.0])
        );
        // An MSE-only model cannot run the hetero methods.
        let fwm = Model::load(fw.path())?;
        assert!(tune_method(&fwm, &ds, &val, &spec, |_, _| {}).is_err());
        Ok(())
    }
}
