//! A trained model folder and the predictors built from it.
//!
//! Folder layout: `model.safetensors` (weights, names of `net.rs`), `model.json`
//! ([`ModelInfo`]), `split.json` ([`crate::Split`]), `train_log.csv`, and after tuning
//! `mc.json` ([`TunedMc`]).

use crate::config::{AdfConfig, DropoutPlacement, LabelRanges, McConfig, NetConfig};
use crate::data::{check_gray, Split};
use crate::error::{EstimatorError, Result};
use crate::fused::{images_to_tensor, FusedNet};
use crate::net::init_network;
use candle_core::{Device, Tensor};
use image::GrayImage;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Version of the model-folder format.
pub const MODEL_FORMAT: u32 = 1;

/// Contents of `model.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelInfo {
    /// [`MODEL_FORMAT`].
    pub format: u32,
    pub net: NetConfig,
    #[serde(default)]
    pub adf: AdfConfig,
    /// Label ranges mapped to [−1, 1] (from the training split).
    pub labels: LabelRanges,
    /// Epoch (1-based) of the saved (best-validation) weights.
    pub epoch: usize,
    /// Validation MSE (normalised units) of the saved weights; NaN (written as `null`) when
    /// not measured, e.g. for a network exported untrained from PyTorch.
    #[serde(deserialize_with = "nan_if_null")]
    pub val_loss: f64,
    /// The training schedule and how the run ended (absent in files written before it, or
    /// by other tools).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training: Option<crate::train::TrainingSummary>,
}

/// A number, or `null` as NaN (serde_json writes NaN as `null`).
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Contents of `mc.json`, written by `tune`. The fields after `nll` were added with the
/// uncertainty methods; folders tuned before them read as `adf-mc-*` with the model's σ0² and
/// no recalibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TunedMc {
    pub mc: McConfig,
    /// Validation Gaussian NLL per sample (nats, x in mm and yaw in degrees) at `mc`.
    pub nll: f64,
    /// The uncertainty method tuned (see [`crate::Method`]).
    #[serde(default)]
    pub method: Option<crate::Method>,
    /// The tuned ADF input variance σ0² (replaces model.json's when loading).
    #[serde(default)]
    pub input_var: Option<f64>,
    /// Post-hoc recalibration: variance scales (x, yaw) fitted on validation by NLL. Applied
    /// only where asked for ([`UncertainPredictor::with_var_scale`]).
    #[serde(default)]
    pub var_scale: Option<[f64; 2]>,
    /// Validation NLL after recalibration.
    #[serde(default)]
    pub nll_recalibrated: Option<f64>,
}

/// The range of each recalibration scale in `mc.json` (`var_scale`).
pub const VAR_SCALE_RANGE: (f64, f64) = (1e-6, 1e6);

impl TunedMc {
    /// Every value in range, as the flags' ranges: `mc` ([`McConfig::validate`]),
    /// `input_var` finite and ≥ 0 (as `--input-var`), each `var_scale` finite in
    /// [`VAR_SCALE_RANGE`] (a variance scale ≤ 0 would give negative variances).
    pub fn validate(&self) -> Result<()> {
        self.mc.validate()?;
        if let Some(v) = self.input_var {
            if !(v.is_finite() && v >= 0.0) {
                return Err(EstimatorError::invalid("input_var", v, "must be ≥ 0"));
            }
        }
        if let Some(k) = self.var_scale {
            let (lo, hi) = VAR_SCALE_RANGE;
            if k.iter().any(|v| !(v.is_finite() && *v >= lo && *v <= hi)) {
                return Err(EstimatorError::invalid(
                    "var_scale",
                    format!("{k:?}"),
                    "each scale must be in [1e-6, 1e6]",
                ));
            }
        }
        Ok(())
    }

    /// MC settings and their validation NLL only (an `adf-mc-*` tuning).
    pub fn new(mc: McConfig, nll: f64) -> Self {
        TunedMc {
            mc,
            nll,
            method: None,
            input_var: None,
            var_scale: None,
            nll_recalibrated: None,
        }
    }
}

/// One pose estimate: edge-relative x (mm) and yaw (degrees) with variances (mm², deg²).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PosePrediction {
    pub x_mm: f64,
    pub yaw_deg: f64,
    pub var_x_mm2: f64,
    pub var_yaw_deg2: f64,
}

#[derive(Debug)]
struct Inner {
    dir: PathBuf,
    info: ModelInfo,
    net: FusedNet,
    tuned: Option<TunedMc>,
}

/// A loaded model (cheap to clone: shared, immutable).
#[derive(Debug, Clone)]
pub struct Model {
    inner: Arc<Inner>,
}

pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let s = std::fs::read_to_string(path).map_err(|e| EstimatorError::io(path, e))?;
    serde_json::from_str(&s).map_err(|e| EstimatorError::Config {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Check that `map` holds exactly the tensors (names and shapes) that `config` needs.
pub(crate) fn check_checkpoint(
    config: &NetConfig,
    map: &HashMap<String, Tensor>,
    path: &Path,
) -> Result<()> {
    check_named(config, map, path, &|n: &str| format!("'{n}'"))
}

/// [`check_checkpoint`], naming each tensor with `describe` (e.g. its PyTorch name too).
fn check_named(
    config: &NetConfig,
    map: &HashMap<String, Tensor>,
    path: &Path,
    describe: &dyn Fn(&str) -> String,
) -> Result<()> {
    let (varmap, _) = init_network(config, 0)?;
    let data = varmap.data().lock().map_err(|_| crate::net::poisoned())?;
    let err = |message: String| EstimatorError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let want = data[name].as_tensor().dims().to_vec();
        match map.get(name) {
            None => return Err(err(format!("tensor '{name}' is missing"))),
            Some(t) if t.dims() != want.as_slice() => {
                return Err(err(format!(
                    "tensor {} has shape {:?}, the config needs {:?}",
                    describe(name),
                    t.dims(),
                    want
                )))
            }
            Some(t) => {
                // A NaN or inf weight would quietly shift every prediction.
                let v = t
                    .to_dtype(candle_core::DType::F32)
                    .and_then(|t| t.flatten_all())
                    .and_then(|t| t.to_vec1::<f32>())
                    .map_err(|e| err(format!("tensor {}: {e}", describe(name))))?;
                if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                    return Err(err(format!(
                        "tensor {} holds a non-finite value ({} at element {i})",
                        describe(name),
                        v[i]
                    )));
                }
            }
        }
    }
    let mut extra: Vec<&String> = map.keys().filter(|k| !data.contains_key(*k)).collect();
    extra.sort();
    if let Some(extra) = extra.first() {
        return Err(err(format!("unexpected tensor {}", describe(extra))));
    }
    Ok(())
}

/// The mapped tensors by canonical name (cheap: tensors are reference-counted).
fn mapped_view(m: &crate::torch_names::Mapped) -> HashMap<String, Tensor> {
    m.tensors
        .iter()
        .map(|(k, (_, t))| (k.clone(), t.clone()))
        .collect()
}

impl Model {
    /// Load a model folder (`model.json` + `model.safetensors`, and `mc.json` if tuned).
    pub fn load(dir: &Path) -> Result<Model> {
        let info: ModelInfo = read_json(&dir.join("model.json"))?;
        let jp = dir.join("model.json");
        if info.format != MODEL_FORMAT {
            return Err(EstimatorError::Config {
                path: jp,
                message: format!("format {} (this build reads {MODEL_FORMAT})", info.format),
            });
        }
        info.net.validate().map_err(|e| EstimatorError::Config {
            path: jp.clone(),
            message: e.to_string(),
        })?;
        info.adf.validate().map_err(|e| EstimatorError::Config {
            path: jp.clone(),
            message: e.to_string(),
        })?;
        info.labels.validate().map_err(|e| EstimatorError::Config {
            path: jp.clone(),
            message: e.to_string(),
        })?;
        let wp = dir.join("model.safetensors");
        if !wp.exists() {
            return Err(EstimatorError::io(
                &wp,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
            ));
        }
        let raw = candle_core::safetensors::load(&wp, &Device::Cpu).map_err(|e| {
            EstimatorError::Checkpoint {
                path: wp.clone(),
                message: e.to_string().lines().next().unwrap_or("").to_string(),
            }
        })?;
        // PyTorch's names (python/tactile_net.py, torchvision style) or ours.
        let mapped = crate::torch_names::map_names(raw, &wp)?;
        let map = mapped_view(&mapped);
        check_named(&info.net, &map, &wp, &|n| mapped.describe(n))?;
        Self::assemble(dir, info, &map, &wp)
    }

    /// Build from in-memory tensors (checked against the config).
    pub(crate) fn from_tensors(
        dir: &Path,
        info: ModelInfo,
        map: &HashMap<String, Tensor>,
        wp: &Path,
    ) -> Result<Model> {
        check_checkpoint(&info.net, map, wp)?;
        Self::assemble(dir, info, map, wp)
    }

    /// [`Self::from_tensors`] for tensors already checked against `info.net` (each check
    /// builds a whole network to compare shapes with).
    fn assemble(
        dir: &Path,
        info: ModelInfo,
        map: &HashMap<String, Tensor>,
        wp: &Path,
    ) -> Result<Model> {
        let mut info = info;
        let mut net = FusedNet::new(&info.net, info.adf, map, wp)?;
        let mp = dir.join("mc.json");
        let tuned = if mp.exists() {
            let t: TunedMc = read_json(&mp)?;
            let bad = |e: EstimatorError| EstimatorError::Config {
                path: mp.clone(),
                message: e.to_string(),
            };
            t.validate().map_err(bad)?;
            if let Some(m) = t.method {
                m.check(&info.net).map_err(bad)?;
                if !m.needs_log_var() {
                    // The recorded method does not use the log-variance head.
                    net.logvar = None;
                    info.net.log_var = false;
                }
            }
            if let Some(iv) = t.input_var {
                info.adf.input_var = iv;
                net.set_adf(info.adf).map_err(bad)?;
            }
            Some(t)
        } else {
            None
        };
        Ok(Model {
            inner: Arc::new(Inner {
                dir: dir.to_path_buf(),
                info,
                net,
                tuned,
            }),
        })
    }

    /// The folder it was loaded from.
    pub fn dir(&self) -> &Path {
        &self.inner.dir
    }
    pub fn info(&self) -> &ModelInfo {
        &self.inner.info
    }
    pub fn net(&self) -> &FusedNet {
        &self.inner.net
    }
    /// The tuned MC settings from `mc.json`, or the paper's (n = 13, p = 0.11, head-only).
    pub fn tuned_mc(&self) -> McConfig {
        self.inner.tuned.as_ref().map(|t| t.mc).unwrap_or_default()
    }
    /// Whether `mc.json` exists.
    pub fn is_tuned(&self) -> bool {
        self.inner.tuned.is_some()
    }
    /// The contents of `mc.json`, if tuned.
    pub fn tuned(&self) -> Option<&TunedMc> {
        self.inner.tuned.as_ref()
    }
    /// The uncertainty method: the one recorded in `mc.json`, else what the network and the
    /// tuned MC settings amount to.
    pub fn method(&self) -> crate::Method {
        self.tuned()
            .and_then(|t| t.method)
            .unwrap_or_else(|| crate::Method::of(&self.inner.info.net, &self.tuned_mc()))
    }
    /// The recalibration scales from `mc.json` ([1, 1] when there are none).
    pub fn var_scale(&self) -> [f64; 2] {
        self.tuned().and_then(|t| t.var_scale).unwrap_or([1.0, 1.0])
    }

    /// The split recorded at training time.
    pub fn split(&self) -> Result<Split> {
        read_json(&self.inner.dir.join("split.json"))
    }

    /// Deterministic predictions (dropout off; variances 0).
    pub fn predict(&self, images: &[GrayImage]) -> Result<Vec<PosePrediction>> {
        for (i, im) in images.iter().enumerate() {
            check_gray(im, &format!("image {i}"))?;
        }
        let px: Vec<&[u8]> = images.iter().map(|i| i.as_raw().as_slice()).collect();
        self.predict_pixels(&px)
    }

    /// Deterministic predictions from raw 128·128 pixel slices.
    pub fn predict_pixels(&self, pixels: &[&[u8]]) -> Result<Vec<PosePrediction>> {
        on_pool(|| self.predict_pixels_here(pixels))
    }

    fn predict_pixels_here(&self, pixels: &[&[u8]]) -> Result<Vec<PosePrediction>> {
        let mut out = Vec::with_capacity(pixels.len());
        for chunk in pixels.chunks(64) {
            let y = self.inner.net.forward(&images_to_tensor(chunk)?)?;
            let y = y.to_vec2::<f32>()?;
            for r in y {
                out.push(self.to_physical([r[0] as f64, r[1] as f64], [0.0, 0.0])?);
            }
        }
        Ok(out)
    }

    /// Normalised (mean, var) → physical units; errors on non-finite output.
    pub(crate) fn to_physical(&self, m: [f64; 2], v: [f64; 2]) -> Result<PosePrediction> {
        let l = &self.inner.info.labels;
        let p = PosePrediction {
            x_mm: l.x_mm.denormalise(m[0]),
            yaw_deg: l.yaw_deg.denormalise(m[1]),
            var_x_mm2: v[0] * l.x_mm.scale().powi(2),
            var_yaw_deg2: v[1] * l.yaw_deg.scale().powi(2),
        };
        if ![p.x_mm, p.yaw_deg, p.var_x_mm2, p.var_yaw_deg2]
            .iter()
            .all(|v| v.is_finite())
        {
            return Err(EstimatorError::Numerical(format!(
                "non-finite prediction {p:?}"
            )));
        }
        Ok(p)
    }

    /// An uncertainty-aware predictor (ADF + MC dropout). `seed` drives the dropout masks.
    pub fn uncertain(&self, mc: McConfig, seed: u64) -> UncertainPredictor {
        UncertainPredictor {
            model: self.clone(),
            mc,
            rng: ChaCha8Rng::seed_from_u64(seed),
            var_scale: [1.0, 1.0],
        }
    }
}

/// Run `f` on a thread of the current rayon pool: directly when already on one, else handed
/// to the global pool once (the caller blocks). The prediction passes fork small tasks tens
/// of times; forked from a thread outside the pool, each fork would be a cross-thread
/// hand-off (a servo loop on the main thread measured ≈ 1.5× slower that way).
fn on_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() {
        f()
    } else {
        rayon::scope(|_| f())
    }
}

/// ADF + MC-dropout predictor. Each call draws fresh masks from its seeded RNG.
#[derive(Debug, Clone)]
pub struct UncertainPredictor {
    model: Model,
    mc: McConfig,
    rng: ChaCha8Rng,
    var_scale: [f64; 2],
}

impl UncertainPredictor {
    pub fn mc(&self) -> McConfig {
        self.mc
    }
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// One image → mean and total variance.
    pub fn predict(&mut self, image: &GrayImage) -> Result<PosePrediction> {
        let mut v = self.predict_batch(std::slice::from_ref(image))?;
        v.pop().ok_or(EstimatorError::Internal(
            "a batch of one image gave no prediction",
        ))
    }

    /// A batch of images.
    pub fn predict_batch(&mut self, images: &[GrayImage]) -> Result<Vec<PosePrediction>> {
        for (i, im) in images.iter().enumerate() {
            check_gray(im, &format!("image {i}"))?;
        }
        let px: Vec<&[u8]> = images.iter().map(|i| i.as_raw().as_slice()).collect();
        self.predict_pixels(&px)
    }

    /// Raw 128·128 pixel slices.
    pub fn predict_pixels(&mut self, pixels: &[&[u8]]) -> Result<Vec<PosePrediction>> {
        on_pool(|| self.predict_pixels_here(pixels))
    }

    fn predict_pixels_here(&mut self, pixels: &[&[u8]]) -> Result<Vec<PosePrediction>> {
        self.mc.validate()?;
        let mut out = Vec::with_capacity(pixels.len());
        for chunk in pixels.chunks(32) {
            for (m, v) in self.normalised(chunk)? {
                out.push(self.model.to_physical(m, v)?);
            }
        }
        Ok(out)
    }

    /// Normalised-unit (mean, total variance) per image.
    fn normalised(&mut self, pixels: &[&[u8]]) -> Result<Vec<([f64; 2], [f64; 2])>> {
        let net = &self.model.inner.net;
        let n = self.mc.samples;
        let p = self.mc.p;
        let hidden = net.config.hidden;
        let mut out = Vec::with_capacity(pixels.len());
        match self.mc.placement {
            DropoutPlacement::HeadOnly if pixels.len() == 1 => {
                let x = images_to_tensor(pixels)?;
                out.push(net.mc_head_image(&x, &mut self.rng, p, n)?);
            }
            DropoutPlacement::HeadOnly => {
                let g = net.adf_hidden(&images_to_tensor(pixels)?, None)?;
                let hm = g.mean.flatten_all()?.to_vec1::<f32>()?;
                let hv = g.var.flatten_all()?.to_vec1::<f32>()?;
                for b in 0..pixels.len() {
                    let r = b * hidden..(b + 1) * hidden;
                    out.push(net.mc_head(&hm[r.clone()], &hv[r], &mut self.rng, p, n));
                }
            }
            DropoutPlacement::EveryBlock | DropoutPlacement::Framework => {
                for px in pixels {
                    let x = images_to_tensor(&[px])?;
                    let fw = self.mc.placement == DropoutPlacement::Framework;
                    out.push(net.mc_trunk(&x, fw, &mut self.rng, p, n)?);
                }
            }
        }
        let k = self.var_scale;
        Ok(out
            .into_iter()
            .map(|(m, v)| (m, [v[0] * k[0], v[1] * k[1]]))
            .collect())
    }

    /// Multiply the predicted variances by `scale` (x, yaw): post-hoc recalibration, e.g.
    /// with [`TunedMc::var_scale`]. Default [1, 1] (the raw method).
    pub fn with_var_scale(mut self, scale: [f64; 2]) -> Self {
        self.var_scale = scale;
        self
    }
}

impl Model {
    /// The same weights with other ADF constants (e.g. a tuned input variance σ0²).
    pub fn with_adf(&self, adf: AdfConfig) -> Result<Model> {
        let mut net = self.inner.net.clone();
        net.set_adf(adf)?;
        let mut info = self.inner.info.clone();
        info.adf = adf;
        Ok(Model {
            inner: Arc::new(Inner {
                dir: self.inner.dir.clone(),
                info,
                net,
                tuned: self.inner.tuned.clone(),
            }),
        })
    }

    /// The same model without its log-variance head (if it has one): predictions carry only
    /// the ADF and MC variances, as a model trained with the MSE alone would. Lets the
    /// MSE-era methods (`adf-mc-head`, ...) run on a heteroscedastic model.
    pub fn without_log_var(&self) -> Model {
        let mut net = self.inner.net.clone();
        net.logvar = None;
        let mut info = self.inner.info.clone();
        info.net.log_var = false;
        Model {
            inner: Arc::new(Inner {
                dir: self.inner.dir.clone(),
                info,
                net,
                tuned: self.inner.tuned.clone(),
            }),
        }
    }

    /// An untrained model with seeded initial weights and labels in [−1, 1] (for benchmarks
    /// and tests of the plumbing; its predictions are meaningless).
    pub fn untrained(net: &NetConfig, adf: AdfConfig, seed: u64) -> Result<Model> {
        let (varmap, _) = init_network(net, seed)?;
        let map = crate::net::weights_map(&varmap)?;
        let r = crate::config::Range {
            min: -1.0,
            max: 1.0,
        };
        let info = ModelInfo {
            format: MODEL_FORMAT,
            net: net.clone(),
            adf,
            labels: LabelRanges {
                x_mm: r,
                yaw_deg: r,
            },
            epoch: 0,
            val_loss: f64::NAN,
            training: None,
        };
        let p = Path::new("<untrained>");
        Model::from_tensors(p, info, &map, p)
    }
}

#[cfg(test)]
mod tests {
    use crate::config::*;
    use crate::fused::images_to_tensor;
    use crate::head::sample_uniforms;
    use crate::model::Model;
    use crate::net::KeepRule;
    use crate::test_util::{err_string, synth, tiny_train_config, R};
    use crate::train::train;
    use rand::{RngCore, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn uncertain_predictor_combines_head_samples() -> R {
        let (_d, ds) = synth(30, 13)?;
        let out = tempfile::tempdir()?;
        train(&ds, &tiny_train_config(1), out.path(), false, |_| {})?;
        let model = Model::load(out.path())?;
        let px = [ds.samples[0].pixels.as_slice()];
        let mc = McConfig::new(5, 0.3, DropoutPlacement::HeadOnly)?;
        let got = model.uncertain(mc, 42).predict_pixels(&px)?[0];
        // Recompute by hand, in f64, from the same per-sample uniforms.
        let net = model.net();
        let g = net.adf_hidden(&images_to_tensor(&px)?, None)?;
        let hm = g.mean.flatten_all()?.to_vec1::<f32>()?;
        let hv = g.var.flatten_all()?.to_vec1::<f32>()?;
        let (w, b, h) = (&net.fc2_host.w, net.fc2_host.b, net.fc2_host.hidden);
        let rule = KeepRule::new(0.3);
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let mut bits = vec![0u16; h];
        let (mut ms, mut vs) = (vec![], vec![]);
        for _ in 0..5 {
            sample_uniforms(rng.next_u64(), &mut bits);
            let (mut m, mut v) = ([b[0] as f64, b[1] as f64], [0.0f64; 2]);
            for i in 0..h {
                if bits[i] as u32 >= rule.threshold {
                    let s = rule.scale as f64;
                    for k in 0..2 {
                        let wk = w[k * h + i] as f64 * s;
                        m[k] += wk * hm[i] as f64;
                        v[k] += wk * wk * hv[i] as f64;
                    }
                }
            }
            ms.push(m);
            vs.push(v);
        }
        let n = 5.0;
        let mu: f64 = ms.iter().map(|m| m[0]).sum::<f64>() / n;
        let dv: f64 = vs.iter().map(|v| v[0]).sum::<f64>() / n;
        let mv: f64 = ms.iter().map(|m| (m[0] - mu).powi(2)).sum::<f64>() / n;
        let l = model.info().labels.x_mm;
        assert!((got.x_mm - l.denormalise(mu)).abs() < 1e-5 * l.scale());
        let want_var = (dv + mv) * l.scale().powi(2);
        assert!(
            (got.var_x_mm2 - want_var).abs() < 1e-4 * want_var,
            "{} vs {want_var}",
            got.var_x_mm2
        );
        assert!(mv > 0.0, "p = 0.3 dropout should spread the sample means");
        // Every-block placement runs too and gives a positive variance.
        let eb = McConfig::new(3, 0.1, DropoutPlacement::EveryBlock)?;
        let p = model.uncertain(eb, 1).predict_pixels(&px)?[0];
        assert!(p.var_x_mm2 > 0.0 && p.var_yaw_deg2 > 0.0);
        Ok(())
    }

    #[test]
    fn checkpoint_config_mismatch_and_bad_mc_are_errors() -> R {
        let (_d, ds) = synth(20, 17)?;
        let out = tempfile::tempdir()?;
        train(&ds, &tiny_train_config(1), out.path(), false, |_| {})?;
        let model = Model::load(out.path())?;
        let px = [ds.samples[0].pixels.as_slice()];
        let e = err_string(
            model
                .uncertain(
                    McConfig {
                        samples: 0,
                        ..Default::default()
                    },
                    0,
                )
                .predict_pixels(&px),
        );
        assert!(e.contains("samples"), "{e}");
        for p in [1.0, -0.1, 1.5] {
            let e = err_string(McConfig::new(13, p, DropoutPlacement::HeadOnly));
            assert!(e.contains("p_MC") && e.contains("[0, 1)"), "{e}");
        }
        let e = err_string(model.predict(&[image::GrayImage::new(64, 64)]));
        assert!(e.contains("64×64"), "{e}");
        // model.json says width 5, the weights are width 4.
        let j = out.path().join("model.json");
        let s = std::fs::read_to_string(&j)?;
        std::fs::write(&j, s.replace("\"width\": 4", "\"width\": 5"))?;
        let e = err_string(Model::load(out.path()));
        assert!(
            e.contains("model.safetensors") && e.contains("shape"),
            "{e}"
        );
        Ok(())
    }
}
