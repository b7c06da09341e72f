//! Training: Adam on the MSE of normalised targets (β-NLL with the heteroscedastic head,
//! see `hetero.rs`), seeded split, best-by-validation-MSE checkpoint, per-epoch log,
//! exact resume.
//!
//! **Weight decay.** The paper trains with PyTorch's `Adam(lr=0.01, weight_decay=0.001)`, whose
//! decay is *coupled* L2: `g ← g + wd·θ` before the moment updates. candle only ships AdamW
//! (decoupled decay `θ ← θ(1 − lr·wd)`, a different regulariser) and keeps its moments
//! private, which would make `--resume` inexact. So we implement Adam here (≈30 lines of
//! tensor ops) with the coupled L2 term, applied to every trainable tensor (batch-norm γ/β and
//! biases included, as PyTorch does with a single parameter group), and save its moments.
//!
//! **Determinism.** Initial weights, the split, the per-epoch shuffle and every dropout mask
//! come from ChaCha8 streams derived from the seed (epoch e uses stream e + 1), so a run is a
//! pure function of (data, config, seed, thread count); resuming after epoch k continues
//! exactly as the uninterrupted run would.

use crate::config::LOG_VAR_RANGE;
use crate::config::{AdfConfig, LabelRanges, NetConfig};
use crate::data::{Dataset, Split};
use crate::error::{EstimatorError, Result};
use crate::fused::images_to_tensor;
use crate::model::{read_json, ModelInfo, MODEL_FORMAT};
use crate::net::{init_network, is_trainable, DropoutCtx, ResNet};
use candle_core::{backprop::GradStore, Device, Tensor, Var};
use candle_nn::VarMap;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

/// Training configuration (a TOML/JSON file for `train --config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Network shape.
    pub net: NetConfig,
    /// ADF constants saved with the model.
    pub adf: AdfConfig,
    /// Most epochs to run (the cap; early stopping may end the run sooner). The cosine
    /// schedule decays over all of them. Default 40 (≈ 15 s an epoch on 8k training images
    /// at the default width, 2 cores).
    pub epochs: usize,
    /// Early stopping: end the run once this many epochs have passed without the validation
    /// loss improving by more than `min_improvement` (relative) on the best so far; 0 = never.
    /// The saved weights are the best epoch's either way. Default 8.
    pub patience: usize,
    /// The relative improvement of the validation loss that resets `patience`: an epoch
    /// counts as better when `val_loss < best · (1 − min_improvement)`. Default 0.002.
    pub min_improvement: f64,
    /// Linear learning-rate warm-up over this many epochs (capped at a fifth of the run),
    /// then the schedule. Default 1.
    pub warmup_epochs: usize,
    /// Minibatch size. Default 32.
    pub batch_size: usize,
    /// Adam learning rate at the start. Default 0.001: the paper's 0.01 made the first
    /// epoch diverge (train MSE 16.6 vs 0.64 at 0.001 on a 2k-sample dataset) and ended 2×
    /// worse after 5 epochs; `--lr 0.01` restores it.
    pub lr: f64,
    /// Learning-rate schedule over all steps of `epochs`. Default cosine.
    pub lr_schedule: LrSchedule,
    /// Coupled L2 weight decay (PyTorch Adam semantics; paper 0.001). Default 0.001.
    pub weight_decay: f64,
    /// Adam β1. Default 0.9.
    pub beta1: f64,
    /// Adam β2. Default 0.999.
    pub beta2: f64,
    /// Adam ε. Default 1e-8.
    pub eps: f64,
    /// Seed of the split, initial weights, shuffles and dropout masks. Default 0.
    pub seed: u64,
    /// Seed of the train/validation/test split alone, when it should differ from `seed`: the
    /// members of a deep ensemble share one split (so one test split is held out from all of
    /// them) and differ in `seed`. Default none (the split follows `seed`).
    pub split_seed: Option<u64>,
    /// Fraction of samples for validation (model selection, tuning). Default 0.1.
    pub val_fraction: f64,
    /// Fraction of samples for the test split (offline evaluation). Default 0.1.
    pub test_fraction: f64,
    /// Fraction of samples held out as a calibration split: the variance refit of the
    /// log-variance head ([`refit_log_var`]) fits on its residuals, which the mean never
    /// trained on. 0 = none (the refit then uses the training residuals, which a model that
    /// fits its training set makes too small). Default 0.
    pub cal_fraction: f64,
    /// β of the β-NLL loss of the heteroscedastic head (`net.log_var`; see
    /// `hetero.rs`): 0 = plain Gaussian NLL, 1 = the mean gets the MSE's gradient.
    /// Default 0.5. Unused without the head (the loss is then the MSE).
    pub beta_nll: f64,
    /// Train the log-variance layer on a stop-gradient of the hidden layer, so the trunk and
    /// the mean head learn from the mean's loss alone (with β = 1 exactly as with the MSE, up
    /// to Adam's scale invariance). Default true.
    pub log_var_detached: bool,
    /// Learning-rate multiplier of the log-variance layer's bias (`fc2_logvar.bias`). Adam
    /// moves a parameter by at most about `lr` per step, so at the base rate the bias can
    /// travel only ≈ 1 in log-variance over a 5-epoch run and stays near its initial value;
    /// 10× lets it reach the data's variance level. (The weights keep the base rate: their
    /// 8192 inputs would turn a faster rate into a diverging output.) Default 10. Unused
    /// without the head.
    pub log_var_lr_scale: f64,
    /// Epochs of the variance refit that follows training with the log-variance head (0 =
    /// none; see [`refit_log_var`]). Default 20.
    pub log_var_refit_epochs: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            net: NetConfig::default(),
            adf: AdfConfig::default(),
            epochs: 40,
            patience: 8,
            min_improvement: 0.002,
            warmup_epochs: 1,
            batch_size: 32,
            lr: 0.001,
            lr_schedule: LrSchedule::Cosine,
            weight_decay: 0.001,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            seed: 0,
            split_seed: None,
            val_fraction: 0.1,
            test_fraction: 0.1,
            cal_fraction: 0.0,
            beta_nll: 0.5,
            log_var_detached: true,
            log_var_lr_scale: 10.0,
            log_var_refit_epochs: 20,
        }
    }
}

impl TrainConfig {
    /// The seed the train/validation/test split is drawn from: `split_seed`, else `seed`.
    pub fn effective_split_seed(&self) -> u64 {
        self.split_seed.unwrap_or(self.seed)
    }

    /// Check every field.
    pub fn validate(&self) -> Result<()> {
        self.net.validate()?;
        self.adf.validate()?;
        if self.epochs == 0 {
            return Err(EstimatorError::invalid(
                "epochs",
                self.epochs,
                "must be ≥ 1",
            ));
        }
        if self.batch_size < 2 {
            return Err(EstimatorError::invalid(
                "batch_size",
                self.batch_size,
                "must be ≥ 2 (batch-norm needs two samples)",
            ));
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return Err(EstimatorError::invalid("lr", self.lr, "must be > 0"));
        }
        if !(0.0..0.5).contains(&self.min_improvement) {
            return Err(EstimatorError::invalid(
                "min_improvement",
                self.min_improvement,
                "must be in [0, 0.5)",
            ));
        }
        if !(0.0..0.5).contains(&self.cal_fraction) {
            return Err(EstimatorError::invalid(
                "cal_fraction",
                self.cal_fraction,
                "must be in [0, 0.5)",
            ));
        }
        let held_out = self.val_fraction + self.test_fraction + self.cal_fraction;
        if held_out.is_nan() || held_out >= 0.9 {
            return Err(EstimatorError::invalid(
                "cal_fraction",
                self.cal_fraction,
                "val_fraction + test_fraction + cal_fraction must leave at least 10 % for training",
            ));
        }
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            return Err(EstimatorError::invalid(
                "weight_decay",
                self.weight_decay,
                "must be ≥ 0",
            ));
        }
        for (n, b) in [("beta1", self.beta1), ("beta2", self.beta2)] {
            if !(0.0..1.0).contains(&b) {
                return Err(EstimatorError::invalid(n, b, "must be in [0, 1)"));
            }
        }
        if !(self.log_var_lr_scale > 0.0 && self.log_var_lr_scale.is_finite()) {
            return Err(EstimatorError::invalid(
                "log_var_lr_scale",
                self.log_var_lr_scale,
                "must be a finite number > 0",
            ));
        }
        if !(0.0..=1.0).contains(&self.beta_nll) {
            return Err(EstimatorError::invalid(
                "beta_nll",
                self.beta_nll,
                "must be in [0, 1]",
            ));
        }
        if self.eps.is_nan() || self.eps <= 0.0 {
            return Err(EstimatorError::invalid("eps", self.eps, "must be > 0"));
        }
        Ok(())
    }
}

/// How the learning rate evolves over the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// `lr` throughout (the paper).
    Constant,
    /// `lr · ½(1 + cos(π·t/T))` over the T steps of all epochs (reaches 0 at the end).
    Cosine,
}

impl LrSchedule {
    /// Learning rate at step `t` (0-based) of `total`, after a linear warm-up over the first
    /// `warmup` steps (`lr · (t + 1) / warmup`); the schedule then runs over the remaining
    /// `total − warmup` steps.
    pub fn with_warmup(self, lr: f64, t: usize, total: usize, warmup: usize) -> f64 {
        if t < warmup {
            return lr * (t + 1) as f64 / warmup as f64;
        }
        self.at(lr, t - warmup, total.saturating_sub(warmup))
    }

    /// Learning rate at step `t` (0-based) of `total`.
    pub fn at(self, lr: f64, t: usize, total: usize) -> f64 {
        match self {
            LrSchedule::Constant => lr,
            LrSchedule::Cosine => {
                let x = (t as f64 / total.max(1) as f64).min(1.0);
                lr * 0.5 * (1.0 + (std::f64::consts::PI * x).cos())
            }
        }
    }
}

/// Progress of one minibatch, for a progress bar.
#[derive(Debug, Clone, Copy)]
pub struct TrainProgress {
    /// 1-based epoch.
    pub epoch: usize,
    pub epochs: usize,
    /// Minibatches done in this epoch, of `batches`.
    pub batch: usize,
    pub batches: usize,
    /// Running mean training loss of this epoch (normalised MSE; β-NLL with the
    /// heteroscedastic head).
    pub loss: f64,
    /// Training images per second in this epoch.
    pub images_per_s: f64,
}

/// One row of `train_log.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochLog {
    pub epoch: usize,
    pub train_loss: f64,
    pub val_loss: f64,
    pub val_mae_x_mm: f64,
    pub val_mae_yaw_deg: f64,
    pub seconds: f64,
    pub images_per_s: f64,
    /// Validation Gaussian NLL per label (normalised units, nats) with the heteroscedastic
    /// head's variance; None without the head.
    #[serde(default)]
    pub val_nll: Option<f64>,
    /// Learning rate of the epoch's last step.
    #[serde(default)]
    pub lr: f64,
}

/// What `train` returns.
#[derive(Debug, Clone)]
pub struct TrainReport {
    pub log: Vec<EpochLog>,
    pub best_epoch: usize,
    pub best_val_loss: f64,
    /// Epochs skipped because `resume` found them done.
    pub resumed_from: usize,
    /// The variance refit's validation NLL per label (normalised units) before and after,
    /// when it ran.
    pub log_var_refit: Option<(f64, f64)>,
    /// Whether early stopping ended the run before `epochs`.
    pub stopped_early: bool,
}

/// How a model was trained: its schedule and how the run ended (`model.json`'s `training`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingSummary {
    /// Base learning rate, the schedule after the warm-up, and the warm-up in epochs.
    pub lr: f64,
    pub lr_schedule: LrSchedule,
    pub warmup_epochs: usize,
    /// The epoch cap and the epochs run.
    pub epochs: usize,
    pub epochs_run: usize,
    /// Early stopping's patience and relative minimum improvement; whether it ended the run.
    pub patience: usize,
    pub min_improvement: f64,
    pub stopped_early: bool,
    /// Learning rate of the first and of the last step run.
    pub first_lr: f64,
    pub last_lr: f64,
    /// Where the log-variance head's refit took its residuals: `calibration` (held out),
    /// `training`, or `none`.
    pub variance_fit: String,
}

/// Adam with coupled L2 decay (see module docs).
struct Adam {
    vars: Vec<(String, Var)>,
    /// The first and second moments of each variable, flat, on the host.
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    t: usize,
}

/// Adam's per-step constants, as f32 (the values candle's scalar ops would use).
#[derive(Clone, Copy)]
struct AdamStep {
    beta1: f32,
    one_minus_beta1: f32,
    beta2: f32,
    one_minus_beta2: f32,
    inv_bc1: f32,
    inv_bc2: f32,
    eps: f32,
    lr: f32,
    weight_decay: Option<f32>,
}

impl AdamStep {
    /// One element: (θ, g, m, v) → (θ', m', v'). The operations and roundings of candle's
    /// tensor ops that this replaces, one by one (a tensor × scalar is `x·s + 0`, a tensor
    /// ÷ scalar is `x·(1/s) + 0`), so the result is the same bits.
    #[inline(always)]
    fn apply(self, theta: f32, g: f32, m: f32, v: f32) -> (f32, f32, f32) {
        let g = match self.weight_decay {
            Some(wd) => g + (theta * wd + 0.0),
            None => g,
        };
        let m = (m * self.beta1 + 0.0) + (g * self.one_minus_beta1 + 0.0);
        let v = (v * self.beta2 + 0.0) + ((g * g) * self.one_minus_beta2 + 0.0);
        let denom = (v * self.inv_bc2 + 0.0).sqrt() + self.eps;
        let upd = ((m * self.inv_bc1 + 0.0) / denom) * self.lr + 0.0;
        (theta - upd, m, v)
    }
}

/// One Adam step of one variable, applied in place to its storage (candle's `InplaceOp2`,
/// the variable's tensor and its gradient); its moments are updated beside it.
struct AdamInPlace<'a> {
    k: AdamStep,
    name: &'a str,
    moments: std::cell::RefCell<(&'a mut Vec<f32>, &'a mut Vec<f32>)>,
}

impl candle_core::InplaceOp2 for AdamInPlace<'_> {
    fn name(&self) -> &'static str {
        "tactile-adam"
    }

    fn cpu_fwd(
        &self,
        s1: &mut candle_core::CpuStorage,
        l1: &candle_core::Layout,
        s2: &candle_core::CpuStorage,
        l2: &candle_core::Layout,
    ) -> candle_core::Result<()> {
        let name = self.name;
        let g = crate::ops::contiguous_f32(s2, l2, "adam: gradient")?;
        let (Some((a, b)), candle_core::CpuStorage::F32(data)) = (l1.contiguous_offsets(), s1)
        else {
            candle_core::bail!("adam: {name} must be contiguous f32");
        };
        let theta = &mut data[a..b];
        let mut moments = self.moments.borrow_mut();
        let (m, v) = &mut *moments;
        if g.len() != theta.len() || m.len() != theta.len() || v.len() != theta.len() {
            candle_core::bail!(
                "adam: {name} has {} values, its gradient {}, its moments {}",
                theta.len(),
                g.len(),
                m.len()
            );
        }
        use rayon::prelude::*;
        const CHUNK: usize = 1 << 14;
        let k = self.k;
        theta
            .par_chunks_mut(CHUNK)
            .zip(g.par_chunks(CHUNK))
            .zip(m.par_chunks_mut(CHUNK))
            .zip(v.par_chunks_mut(CHUNK))
            .for_each(|(((th, g), m), v)| {
                for j in 0..th.len() {
                    (th[j], m[j], v[j]) = k.apply(th[j], g[j], m[j], v[j]);
                }
            });
        Ok(())
    }
}

impl Adam {
    fn new(varmap: &VarMap) -> Result<Self> {
        let data = varmap.data().lock().map_err(|_| crate::net::poisoned())?;
        let mut vars: Vec<(String, Var)> = data
            .iter()
            .filter(|(n, _)| is_trainable(n))
            .map(|(n, v)| (n.clone(), v.clone()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let m: Vec<Vec<f32>> = vars
            .iter()
            .map(|(_, v)| vec![0f32; v.elem_count()])
            .collect();
        let v = m.clone();
        Ok(Adam { vars, m, v, t: 0 })
    }

    /// Moment `i` (`m` or `v`) as a tensor of its variable's shape, for the checkpoint.
    fn moment(&self, i: usize, second: bool) -> Result<Tensor> {
        let data = if second { &self.v[i] } else { &self.m[i] };
        let var = self.vars[i].1.as_tensor();
        Ok(Tensor::from_slice(data, var.shape(), var.device())?)
    }

    /// Set moment `i` from a checkpoint tensor; an error when it does not fit the variable.
    fn load_moment(&mut self, i: usize, second: bool, t: &Tensor, path: &Path) -> Result<()> {
        let (name, var) = &self.vars[i];
        if t.dims() != var.dims() {
            return Err(EstimatorError::Checkpoint {
                path: path.to_path_buf(),
                message: format!(
                    "adam.{}.{name} is {:?}, the variable is {:?}",
                    if second { "v" } else { "m" },
                    t.dims(),
                    var.dims()
                ),
            });
        }
        let data = t
            .to_dtype(candle_core::DType::F32)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        if second {
            self.v[i] = data;
        } else {
            self.m[i] = data;
        }
        Ok(())
    }

    fn step(&mut self, grads: &GradStore, c: &TrainConfig, lr: f64) -> Result<()> {
        self.t += 1;
        let bc1 = 1.0 - c.beta1.powi(self.t as i32);
        let bc2 = 1.0 - c.beta2.powi(self.t as i32);
        for (i, (name, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let lr = if name == "fc2_logvar.bias" {
                lr * c.log_var_lr_scale
            } else {
                lr
            };
            let k = AdamStep {
                beta1: c.beta1 as f32,
                one_minus_beta1: (1.0 - c.beta1) as f32,
                beta2: c.beta2 as f32,
                one_minus_beta2: (1.0 - c.beta2) as f32,
                inv_bc1: (1.0 / bc1) as f32,
                inv_bc2: (1.0 / bc2) as f32,
                eps: c.eps as f32,
                lr: lr as f32,
                weight_decay: (c.weight_decay > 0.0).then_some(c.weight_decay as f32),
            };
            // One pass, in place in the variable's own storage, instead of a dozen tensor ops
            // (each a fresh tensor, and for the large ones a hand-off to candle's own thread
            // pool) or copies of θ and g out to the host and θ' back in.
            let (m, v) = (&mut self.m[i], &mut self.v[i]);
            let step = AdamInPlace {
                k,
                name,
                moments: std::cell::RefCell::new((m, v)),
            };
            var.as_tensor().inplace_op2(&g.contiguous()?, &step)?;
        }
        Ok(())
    }
}

/// State of the last finished epoch, for `--resume` (`last.json` beside `last.safetensors`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ResumeState {
    epochs_done: usize,
    adam_t: usize,
    best_epoch: usize,
    best_val_loss: f64,
    /// The last epoch that improved on the best by more than `min_improvement` (early
    /// stopping's reference; files written before it: the best epoch).
    #[serde(default)]
    improved_epoch: Option<usize>,
    config: TrainConfig,
    log: Vec<EpochLog>,
}

/// Write `bytes` to `path` through the workspace's one atomic write (synced, renamed).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    atomic_file::write(path, bytes, atomic_file::Durability::Synced)
        .map_err(|e| EstimatorError::io(e.path, e.source))
}

/// Save `map` as safetensors to `path`, atomically as [`write_atomic`].
fn save_tensors(map: &HashMap<String, Tensor>, path: &Path) -> Result<()> {
    atomic_file::write_with(path, atomic_file::Durability::Synced, |tmp| {
        candle_core::safetensors::save(map, tmp).map_err(|e| {
            atomic_file::WriteError::new("writing", tmp, std::io::Error::other(e.to_string()))
        })
    })
    .map_err(|e| EstimatorError::io(e.path, e.source))
}

/// `v` as pretty JSON for the file `path`.
fn json<T: Serialize>(v: &T, path: &Path) -> Result<Vec<u8>> {
    serde_json::to_vec_pretty(v).map_err(|source| EstimatorError::Json {
        what: path.display().to_string(),
        source,
    })
}

/// Normalised targets `[B, 2]`.
fn targets(ds: &Dataset, idx: &[usize], labels: &LabelRanges) -> Result<Tensor> {
    let mut t = Vec::with_capacity(idx.len() * 2);
    for &i in idx {
        let s = &ds.samples[i];
        t.push(labels.x_mm.normalise(s.x_mm) as f32);
        t.push(labels.yaw_deg.normalise(s.yaw_deg) as f32);
    }
    Ok(Tensor::from_vec(t, (idx.len(), 2), &Device::Cpu)?)
}

/// Validation: (MSE normalised, MAE x mm, MAE yaw deg), eval mode.
pub fn evaluate_loss(
    net: &ResNet,
    ds: &Dataset,
    idx: &[usize],
    labels: &LabelRanges,
) -> Result<(f64, f64, f64)> {
    let (mse, mx, my, _) = evaluate_val(net, ds, idx, labels)?;
    Ok((mse, mx, my))
}

/// [`evaluate_loss`] and, with the heteroscedastic head, the mean Gaussian NLL per label
/// (normalised units) under its variance.
pub(crate) fn evaluate_val(
    net: &ResNet,
    ds: &Dataset,
    idx: &[usize],
    labels: &LabelRanges,
) -> Result<(f64, f64, f64, Option<f64>)> {
    let (mut se, mut ax, mut ay, mut nll) = (0.0, 0.0, 0.0, 0.0);
    for chunk in idx.chunks(64) {
        let px: Vec<&[u8]> = chunk
            .iter()
            .map(|&i| ds.samples[i].pixels.as_slice())
            .collect();
        let (y, lv) = net.forward_heads(&images_to_tensor(&px)?, false, None, false)?;
        let y = y.to_vec2::<f32>()?;
        let lv = lv.map(|t| t.to_vec2::<f32>()).transpose()?;
        for (b, (r, &i)) in y.iter().zip(chunk).enumerate() {
            let s = &ds.samples[i];
            let tx = labels.x_mm.normalise(s.x_mm);
            let ty = labels.yaw_deg.normalise(s.yaw_deg);
            se += (r[0] as f64 - tx).powi(2) + (r[1] as f64 - ty).powi(2);
            ax += (labels.x_mm.denormalise(r[0] as f64) - s.x_mm).abs();
            ay += (labels.yaw_deg.denormalise(r[1] as f64) - s.yaw_deg).abs();
            if let Some(lv) = &lv {
                for (k, t) in [tx, ty].into_iter().enumerate() {
                    let v = crate::hetero::variance_of(lv[b][k] as f64);
                    nll += crate::tune::gaussian_nll(t, r[k] as f64, v);
                }
            }
        }
    }
    let n = idx.len().max(1) as f64;
    let nll = net.fc2_logvar.is_some().then_some(nll / (2.0 * n));
    Ok((se / (2.0 * n), ax / n, ay / n, nll))
}

/// The training loss of one batch: β-NLL with the heteroscedastic head, else the MSE.
fn batch_loss(
    net: &ResNet,
    x: &Tensor,
    y: &Tensor,
    ctx: &mut DropoutCtx,
    config: &TrainConfig,
) -> Result<Tensor> {
    let beta = config.beta_nll;
    match net.forward_heads(x, true, Some(ctx), config.log_var_detached)? {
        (pred, Some(lv)) => crate::hetero::beta_nll_loss(&pred, &lv, y, beta),
        (pred, None) => Ok((pred - y)?.sqr()?.mean_all()?),
    }
}

/// Train on `ds`, writing the model folder `out` (see [`crate::model`] for its files).
/// With `resume`, continue from `out/last.safetensors` (the config must equal the saved one,
/// except that `epochs` may grow; with the cosine schedule a changed `epochs` re-times the
/// remaining decay, so only a resume with unchanged `epochs` is bit-identical to an
/// uninterrupted run). `progress` is called after every minibatch.
pub fn train(
    ds: &Dataset,
    config: &TrainConfig,
    out: &Path,
    resume: bool,
    mut progress: impl FnMut(TrainProgress),
) -> Result<TrainReport> {
    config.validate()?;
    std::fs::create_dir_all(out).map_err(|e| EstimatorError::io(out, e))?;
    let last_w = out.join("last.safetensors");
    let last_j = out.join("last.json");
    let split_path = out.join("split.json");

    let state: Option<ResumeState> = if resume && last_j.exists() && last_w.exists() {
        let s: ResumeState = read_json(&last_j)?;
        let mut a = s.config.clone();
        a.epochs = config.epochs;
        if a != *config {
            return Err(EstimatorError::Config {
                path: last_j.clone(),
                message: "the saved training config differs from this one (only epochs may change on --resume)".into(),
            });
        }
        Some(s)
    } else {
        None
    };

    let split = if state.is_some() {
        read_json::<Split>(&split_path)?
    } else {
        let s = Split::with_calibration(
            ds,
            config.effective_split_seed(),
            config.val_fraction,
            config.test_fraction,
            config.cal_fraction,
        )?;
        write_atomic(&split_path, &json(&s, &split_path)?)?;
        s
    };
    let train_idx = ds.indices_of(&split.train)?;
    let val_idx = ds.indices_of(&split.val)?;
    let cal_idx = ds.indices_of(&split.cal)?;
    let labels = LabelRanges::from_labels(
        train_idx
            .iter()
            .map(|&i| (ds.samples[i].x_mm, ds.samples[i].yaw_deg)),
    );

    let (varmap, net) = init_network(&config.net, config.seed)?;
    let mut adam = Adam::new(&varmap)?;
    let mut log = Vec::new();
    let mut best = (0usize, f64::INFINITY);
    // Early stopping's reference: (epoch, loss) of the last epoch that beat the best by more
    // than `min_improvement`.
    let mut improved = (0usize, f64::INFINITY);
    let mut start = 0;
    if let Some(s) = &state {
        let map = candle_core::safetensors::load(&last_w, &Device::Cpu)?;
        load_weights(&varmap, &map, &last_w)?;
        let names: Vec<String> = adam.vars.iter().map(|(n, _)| n.clone()).collect();
        for (i, name) in names.iter().enumerate() {
            let get = |k: String| {
                map.get(&k)
                    .cloned()
                    .ok_or_else(|| EstimatorError::Checkpoint {
                        path: last_w.clone(),
                        message: format!("tensor '{k}' is missing"),
                    })
            };
            let (m, v) = (
                get(format!("adam.m.{name}"))?,
                get(format!("adam.v.{name}"))?,
            );
            adam.load_moment(i, false, &m, &last_w)?;
            adam.load_moment(i, true, &v, &last_w)?;
        }
        adam.t = s.adam_t;
        log = s.log.clone();
        best = (s.best_epoch, s.best_val_loss);
        let ie = s.improved_epoch.unwrap_or(s.best_epoch);
        let il = log
            .iter()
            .find(|r| r.epoch == ie)
            .map_or(s.best_val_loss, |r| r.val_loss);
        improved = (ie, il);
        start = s.epochs_done;
    }
    let resumed_from = start;
    let patience_spent = |epochs_done: usize, improved: usize| {
        config.patience > 0 && epochs_done >= improved + config.patience
    };
    // A resumed run that had already stopped early stays stopped.
    let mut stopped_early = state.is_some() && patience_spent(start, improved.0);

    let bs = config.batch_size;
    let batches = train_idx.len().div_ceil(bs);
    // Steps per epoch (a final batch of one sample is skipped).
    let steps_per_epoch = train_idx.len() / bs + usize::from(train_idx.len() % bs >= 2);
    let total_steps = steps_per_epoch * config.epochs;
    let warmup_steps = (config.warmup_epochs * steps_per_epoch).min(total_steps / 5);
    let lr_at = |t: usize| {
        config
            .lr_schedule
            .with_warmup(config.lr, t, total_steps, warmup_steps)
    };
    let mut last_lr = log.last().map_or(f64::NAN, |r: &EpochLog| r.lr);
    for epoch in start..config.epochs {
        if stopped_early {
            break;
        }
        let t0 = Instant::now();
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        rng.set_stream(epoch as u64 + 1);
        let mut order = train_idx.clone();
        order.shuffle(&mut rng);
        let (mut loss_sum, mut seen) = (0.0, 0usize);
        for (b, chunk) in order.chunks(bs).enumerate() {
            if chunk.len() < 2 {
                continue; // batch-norm needs two samples
            }
            let px: Vec<&[u8]> = chunk
                .iter()
                .map(|&i| ds.samples[i].pixels.as_slice())
                .collect();
            let x = images_to_tensor(&px)?;
            let y = targets(ds, chunk, &labels)?;
            let mut ctx = DropoutCtx {
                rng: &mut rng,
                p: config.net.p_tr,
            };
            let loss = batch_loss(&net, &x, &y, &mut ctx, config)?;
            let lv = loss.to_scalar::<f32>()? as f64;
            if !lv.is_finite() {
                return Err(EstimatorError::Numerical(format!(
                    "training loss became {lv} in epoch {} (try a lower lr)",
                    epoch + 1
                )));
            }
            let grads = loss.backward()?;
            let lr = lr_at(adam.t);
            last_lr = lr;
            adam.step(&grads, config, lr)?;
            loss_sum += lv * chunk.len() as f64;
            seen += chunk.len();
            progress(TrainProgress {
                epoch: epoch + 1,
                epochs: config.epochs,
                batch: b + 1,
                batches,
                loss: loss_sum / seen as f64,
                images_per_s: seen as f64 / t0.elapsed().as_secs_f64().max(1e-9),
            });
        }
        let train_secs = t0.elapsed().as_secs_f64();
        let (val_loss, mx, my, val_nll) = evaluate_val(&net, ds, &val_idx, &labels)?;
        let row = EpochLog {
            epoch: epoch + 1,
            train_loss: loss_sum / seen.max(1) as f64,
            val_loss,
            val_mae_x_mm: mx,
            val_mae_yaw_deg: my,
            seconds: t0.elapsed().as_secs_f64(),
            images_per_s: seen as f64 / train_secs.max(1e-9),
            val_nll,
            lr: last_lr,
        };
        log.push(row);
        if val_loss < improved.1 * (1.0 - config.min_improvement) || improved.0 == 0 {
            improved = (epoch + 1, val_loss);
        }
        stopped_early = patience_spent(epoch + 1, improved.0) && epoch + 1 < config.epochs;
        let weights = crate::net::weights_map(&varmap)?;
        if val_loss < best.1 || best.0 == 0 {
            best = (epoch + 1, val_loss);
            save_tensors(&weights, &out.join("model.safetensors"))?;
            let info = ModelInfo {
                format: MODEL_FORMAT,
                net: config.net.clone(),
                adf: config.adf,
                labels,
                epoch: epoch + 1,
                val_loss,
                training: None,
            };
            let model_json = out.join("model.json");
            write_atomic(&model_json, &json(&info, &model_json)?)?;
        }
        // Last-epoch checkpoint with the optimiser state, for --resume.
        let mut full = weights;
        for (i, (name, _)) in adam.vars.iter().enumerate() {
            full.insert(format!("adam.m.{name}"), adam.moment(i, false)?);
            full.insert(format!("adam.v.{name}"), adam.moment(i, true)?);
        }
        save_tensors(&full, &last_w)?;
        write_atomic(&out.join("train_log.csv"), log_csv(&log).as_bytes())?;
        let st = ResumeState {
            epochs_done: epoch + 1,
            adam_t: adam.t,
            best_epoch: best.0,
            best_val_loss: best.1,
            improved_epoch: Some(improved.0),
            config: config.clone(),
            log: log.clone(),
        };
        write_atomic(&last_j, &json(&st, &last_j)?)?;
    }
    if stopped_early {
        let last = log.last().map_or(0, |r| r.epoch);
        eprintln!(
            "early stopping after epoch {last}: no validation improvement above {} % in {} epochs (best epoch {})",
            config.min_improvement * 100.0,
            config.patience,
            best.0
        );
    }
    // The refit runs once, after the last epoch of a run that trained (a resume that found
    // every epoch done leaves the model as it is).
    // The variance refit fits on the calibration split when there is one: residuals the mean
    // never trained on.
    let refit = config.net.log_var && config.log_var_refit_epochs > 0;
    let fit_idx = if cal_idx.is_empty() {
        &train_idx
    } else {
        &cal_idx
    };
    let log_var_refit = if refit && resumed_from < log.last().map_or(0, |r| r.epoch) {
        Some(refit_log_var(ds, fit_idx, &val_idx, &labels, config, out)?)
    } else {
        None
    };
    // model.json records the schedule and how the run ended.
    let model_json = out.join("model.json");
    let mut info: ModelInfo = read_json(&model_json)?;
    info.training = Some(TrainingSummary {
        lr: config.lr,
        lr_schedule: config.lr_schedule,
        warmup_epochs: config.warmup_epochs,
        epochs: config.epochs,
        epochs_run: log.last().map_or(0, |r| r.epoch),
        patience: config.patience,
        min_improvement: config.min_improvement,
        stopped_early,
        first_lr: lr_at(0),
        last_lr: log.last().map_or(f64::NAN, |r| r.lr),
        variance_fit: match (refit, cal_idx.is_empty()) {
            (false, _) => "none",
            (true, true) => "training",
            (true, false) => "calibration",
        }
        .into(),
    });
    write_atomic(&model_json, &json(&info, &model_json)?)?;
    Ok(TrainReport {
        log,
        best_epoch: best.0,
        best_val_loss: best.1,
        resumed_from,
        log_var_refit,
        stopped_early,
    })
}

/// Refit the log-variance layer of the saved (best) model on the **eval-mode** residuals of
/// `fit_idx` (the calibration split when the run has one, else the training split), with the trunk and the mean head frozen; rewrites
/// `model.safetensors` and returns the validation NLL per label before and after.
///
/// Why: during training the layer learns the residuals of the *training-mode* forward pass,
/// which carry the head's dropout and batch-norm's batch statistics — a roughly uniform
/// noise that is larger than the eval-mode error and drowns the inputs' own difficulty
/// (measured: σ_x almost constant across press depths whose x error differs 1.7×). The
/// refit sees the network as it predicts: features and means in eval mode, cached once,
/// then Adam on the plain Gaussian NLL (the mean is fixed, so β plays no part) for
/// `log_var_refit_epochs` passes, minibatch 64, the base learning rate with the cosine
/// schedule. Training residuals are smaller than held-out ones; the validation-fitted
/// recalibration scale ([`crate::quality::recalibration_scale`]) corrects the level.
pub fn refit_log_var(
    ds: &Dataset,
    fit_idx: &[usize],
    val_idx: &[usize],
    labels: &LabelRanges,
    config: &TrainConfig,
    out: &Path,
) -> Result<(f64, f64)> {
    let path = out.join("model.safetensors");
    let (varmap, net) = init_network(&config.net, config.seed)?;
    let mut saved = candle_core::safetensors::load(&path, &Device::Cpu)?;
    load_weights(&varmap, &saved, &path)?;
    let (_, _, _, before) = evaluate_val(&net, ds, val_idx, labels)?;
    let Some(layer) = &net.fc2_logvar else {
        return Err(EstimatorError::NoLogVarHead("refit_log_var"));
    };
    // Eval-mode hidden features and squared residuals of the training split, cached.
    let (mut hs, mut e2s) = (Vec::new(), Vec::new());
    for chunk in fit_idx.chunks(64) {
        let px: Vec<&[u8]> = chunk
            .iter()
            .map(|&i| ds.samples[i].pixels.as_slice())
            .collect();
        // Detached: the cache must not keep each batch's graph (the trunk's activations).
        let h = net.hidden(&images_to_tensor(&px)?, false, None)?.detach();
        let mu = net.fc2.forward(&h)?.detach();
        e2s.push((mu - targets(ds, chunk, labels)?)?.sqr()?);
        hs.push(h);
    }
    let h_all = Tensor::cat(&hs, 0)?;
    let e2_all = Tensor::cat(&e2s, 0)?;
    drop((hs, e2s));
    let fit = VarMap::new();
    {
        let mut data = fit.data().lock().map_err(|_| crate::net::poisoned())?;
        data.insert(
            "fc2_logvar.weight".into(),
            Var::from_tensor(&layer.weight().copy()?)?,
        );
        let b = layer.bias().ok_or(EstimatorError::Internal(
            "the log-variance layer has no bias",
        ))?;
        data.insert("fc2_logvar.bias".into(), Var::from_tensor(&b.copy()?)?);
    }
    let mut adam = Adam::new(&fit)?;
    let (w, b) = (adam.vars[1].1.clone(), adam.vars[0].1.clone());
    let n = fit_idx.len();
    let bs = 64;
    let steps = config.log_var_refit_epochs * n.div_ceil(bs);
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    rng.set_stream(1 << 32);
    let (lo, hi) = (LOG_VAR_RANGE.0 as f32, LOG_VAR_RANGE.1 as f32);
    for _ in 0..config.log_var_refit_epochs {
        let mut order: Vec<u32> = (0..n as u32).collect();
        order.shuffle(&mut rng);
        for chunk in order.chunks(bs) {
            let ix = Tensor::from_slice(chunk, chunk.len(), &Device::Cpu)?;
            let h = h_all.index_select(&ix, 0)?;
            let e2 = e2_all.index_select(&ix, 0)?;
            let s = crate::linear::linear(&h, w.as_tensor())?
                .broadcast_add(b.as_tensor())?
                .clamp(lo, hi)?;
            let nll = ((&s + e2.mul(&s.neg()?.exp()?)?)? * 0.5)?;
            let loss = (nll.mean_all()? * 2.0)?;
            let grads = loss.backward()?;
            let lr = config.lr_schedule.at(config.lr, adam.t, steps);
            adam.step(&grads, config, lr)?;
        }
    }
    saved.insert("fc2_logvar.weight".into(), w.as_tensor().copy()?);
    saved.insert("fc2_logvar.bias".into(), b.as_tensor().copy()?);
    save_tensors(&saved, &path)?;
    load_weights(&varmap, &saved, &path)?;
    let (_, _, _, after) = evaluate_val(&net, ds, val_idx, labels)?;
    match (before, after) {
        (Some(a), Some(b)) => Ok((a, b)),
        _ => Err(EstimatorError::NoLogVarHead("the refit model")),
    }
}

/// Set every tensor of `varmap` from `map` (a checkpoint read from `path`).
fn load_weights(varmap: &VarMap, map: &HashMap<String, Tensor>, path: &Path) -> Result<()> {
    let data = varmap.data().lock().map_err(|_| crate::net::poisoned())?;
    for (name, var) in data.iter() {
        let t = map.get(name).ok_or_else(|| EstimatorError::Checkpoint {
            path: path.to_path_buf(),
            message: format!("tensor '{name}' is missing"),
        })?;
        var.set(t)?;
    }
    Ok(())
}

fn log_csv(log: &[EpochLog]) -> String {
    let mut s = String::from(
        "epoch,train_loss,val_loss,val_mae_x_mm,val_mae_yaw_deg,seconds,images_per_s,val_nll,lr\n",
    );
    for r in log {
        s.push_str(&format!(
            "{},{:.6},{:.6},{:.4},{:.4},{:.2},{:.1},{},{:.6e}\n",
            r.epoch,
            r.train_loss,
            r.val_loss,
            r.val_mae_x_mm,
            r.val_mae_yaw_deg,
            r.seconds,
            r.images_per_s,
            r.val_nll.map(|v| format!("{v:.6}")).unwrap_or_default(),
            r.lr
        ));
    }
    s
}

/// Time `steps` training steps on random images (for benchmarks): images per second.
pub fn training_throughput(config: &NetConfig, batch_size: usize, steps: usize) -> Result<f64> {
    let tc = TrainConfig {
        net: config.clone(),
        batch_size,
        ..Default::default()
    };
    tc.validate()?;
    let (varmap, net) = init_network(config, 1)?;
    let mut adam = Adam::new(&varmap)?;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let n = crate::config::IMAGE_SIZE * crate::config::IMAGE_SIZE;
    let px: Vec<Vec<u8>> = (0..batch_size)
        .map(|_| {
            (0..n)
                .map(|_| {
                    if rand::Rng::random_bool(&mut rng, 0.3) {
                        255
                    } else {
                        0
                    }
                })
                .collect()
        })
        .collect();
    let refs: Vec<&[u8]> = px.iter().map(|p| p.as_slice()).collect();
    let x = images_to_tensor(&refs)?;
    let y = Tensor::zeros((batch_size, 2), candle_core::DType::F32, &Device::Cpu)?;
    let run = |adam: &mut Adam, rng: &mut ChaCha8Rng| -> Result<()> {
        let mut ctx = DropoutCtx {
            rng,
            p: config.p_tr,
        };
        let pred = net.forward_t(&x, true, Some(&mut ctx))?;
        let loss = (pred - &y)?.sqr()?.mean_all()?;
        let grads = loss.backward()?;
        adam.step(&grads, &tc, tc.lr)
    };
    run(&mut adam, &mut rng)?; // warm-up
    let t0 = Instant::now();
    for _ in 0..steps {
        run(&mut adam, &mut rng)?;
    }
    Ok((steps * batch_size) as f64 / t0.elapsed().as_secs_f64().max(1e-9))
}

#[cfg(test)]
mod tests;
