//! The inference network: batch-norm folded into the convolutions (exact in eval mode), with a
//! deterministic forward pass and an ADF (mean + variance) forward pass over the same weights.
//!
//! The ADF stem variance does not depend on the image (the input variance σ0² is constant), so
//! it is computed once at construction: `(W⊙W) ∗ σ0²` is a fixed `[1, C, H, W]` map.

use crate::adf::{self, Gaussian};
use crate::config::{AdfConfig, NetConfig, IMAGE_SIZE};
use crate::error::{EstimatorError, Result};
use crate::net::fill_keep_mask;
use crate::net::{stage_widths, BN_EPS};
use candle_core::{Device, Tensor};
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::path::Path;

/// A convolution with its batch-norm folded in.
#[derive(Debug, Clone)]
pub(crate) struct FConv {
    w: Tensor,
    w2: Tensor,
    b: Tensor,
    stride: usize,
    pad: usize,
}

impl FConv {
    fn new(t: &Tensors, conv: &str, bn: &str, stride: usize) -> Result<Self> {
        let w = t.get(&format!("{conv}.weight"))?;
        let gamma = t.get(&format!("{bn}.weight"))?;
        let beta = t.get(&format!("{bn}.bias"))?;
        let rm = t.get(&format!("{bn}.running_mean"))?;
        let rv = t.get(&format!("{bn}.running_var"))?;
        let s = gamma.div(&(rv + BN_EPS)?.sqrt()?)?;
        let b = (beta - rm.mul(&s)?)?;
        let k = w.dim(2)?;
        let w = w.broadcast_mul(&s.reshape(((), 1, 1, 1))?)?.contiguous()?;
        let w2 = w.sqr()?;
        Ok(FConv {
            w,
            w2,
            b: b.reshape((1, (), 1, 1))?,
            stride,
            pad: k / 2,
        })
    }
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        Ok(crate::conv::conv2d(x, &self.w, self.stride, self.pad)?.broadcast_add(&self.b)?)
    }
    /// The mean and variance convolutions are independent: they run concurrently on the
    /// rayon pool (at batch 1 each is too small for gemm to use two threads by itself).
    fn adf(&self, g: &Gaussian) -> Result<Gaussian> {
        let (mean, var) = rayon::join(
            || self.fwd(&g.mean),
            || -> Result<Tensor> {
                Ok(crate::conv::conv2d(
                    &g.var,
                    &self.w2,
                    self.stride,
                    self.pad,
                )?)
            },
        );
        Ok(Gaussian {
            mean: mean?,
            var: var?,
        })
    }
}

#[derive(Debug, Clone)]
struct FBlock {
    c1: FConv,
    c2: FConv,
    down: Option<FConv>,
}

#[derive(Debug, Clone)]
struct FLinear {
    /// `[in, out]` (transposed, contiguous).
    wt: Tensor,
    w2t: Tensor,
    b: Tensor,
}

impl FLinear {
    fn new(t: &Tensors, name: &str) -> Result<Self> {
        let w = t.get(&format!("{name}.weight"))?;
        Ok(FLinear {
            wt: w.t()?.contiguous()?,
            w2t: w.sqr()?.t()?.contiguous()?,
            b: t.get(&format!("{name}.bias"))?,
        })
    }
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        Ok(x.matmul(&self.wt)?.broadcast_add(&self.b)?)
    }
    fn adf(&self, g: &Gaussian) -> Result<Gaussian> {
        Ok(Gaussian {
            mean: self.fwd(&g.mean)?,
            var: g.var.matmul(&self.w2t)?,
        })
    }
}

/// Per-image normalised output means and variances.
pub type MeanVar = (Vec<[f64; 2]>, Vec<[f64; 2]>);

/// Named tensors of a checkpoint.
pub(crate) struct Tensors<'a> {
    pub map: &'a HashMap<String, Tensor>,
    pub path: &'a Path,
}

impl Tensors<'_> {
    fn get(&self, name: &str) -> Result<Tensor> {
        self.map
            .get(name)
            .cloned()
            .ok_or_else(|| EstimatorError::Checkpoint {
                path: self.path.to_path_buf(),
                message: format!("tensor '{name}' is missing"),
            })
    }
}

/// The second (output) layer of the head, kept as plain arrays for the per-sample loop.
#[derive(Debug, Clone)]
pub(crate) struct Fc2Host {
    /// `[2][hidden]` row-major.
    pub w: Vec<f32>,
    pub b: [f32; 2],
    pub hidden: usize,
}

/// Inference network (eval mode, BN folded).
#[derive(Debug, Clone)]
pub struct FusedNet {
    pub(crate) config: NetConfig,
    adf_cfg: AdfConfig,
    stem: FConv,
    /// `[1, C, H, W]` stem output variance for the constant input variance, or None when σ0² = 0.
    stem_var: Option<Tensor>,
    blocks: Vec<FBlock>,
    fc1: FLinear,
    fc2: FLinear,
    pub(crate) fc2_host: Fc2Host,
}

impl FusedNet {
    /// Build from named tensors (the keys of `net.rs`).
    pub(crate) fn new(
        config: &NetConfig,
        adf_cfg: AdfConfig,
        map: &HashMap<String, Tensor>,
        path: &Path,
    ) -> Result<Self> {
        let t = Tensors { map, path };
        let stem = FConv::new(&t, "stem.conv", "stem.bn", config.stem_stride)?;
        let mut blocks = Vec::new();
        for s in 0..4 {
            for b in 0..2 {
                let p = format!("stage{}.block{}", s + 1, b + 1);
                let stride = if s > 0 && b == 0 { 2 } else { 1 };
                let down = if s > 0 && b == 0 {
                    Some(FConv::new(
                        &t,
                        &format!("{p}.downsample.conv"),
                        &format!("{p}.downsample.bn"),
                        stride,
                    )?)
                } else {
                    None
                };
                blocks.push(FBlock {
                    c1: FConv::new(&t, &format!("{p}.conv1"), &format!("{p}.bn1"), stride)?,
                    c2: FConv::new(&t, &format!("{p}.conv2"), &format!("{p}.bn2"), 1)?,
                    down,
                });
            }
        }
        let fc1 = FLinear::new(&t, "fc1")?;
        let fc2 = FLinear::new(&t, "fc2")?;
        let w2 = t.get("fc2.weight")?;
        let (o, hidden) = w2.dims2()?;
        if o != 2 || hidden != config.hidden {
            return Err(EstimatorError::Checkpoint {
                path: path.to_path_buf(),
                message: format!("fc2.weight is {o}×{hidden}, expected 2×{}", config.hidden),
            });
        }
        let fb = t.get("fc2.bias")?.to_vec1::<f32>()?;
        let fc2_host = Fc2Host {
            w: w2.flatten_all()?.to_vec1::<f32>()?,
            b: [fb[0], fb[1]],
            hidden,
        };
        let _ = stage_widths(config);
        let mut net = FusedNet {
            config: config.clone(),
            adf_cfg,
            stem,
            stem_var: None,
            blocks,
            fc1,
            fc2,
            fc2_host,
        };
        net.set_adf(adf_cfg)?;
        Ok(net)
    }

    /// Change the ADF constants (recomputes the stem variance map).
    pub fn set_adf(&mut self, adf_cfg: AdfConfig) -> Result<()> {
        adf_cfg.validate()?;
        self.adf_cfg = adf_cfg;
        self.stem_var = if adf_cfg.input_var > 0.0 {
            let ones = Tensor::full(
                adf_cfg.input_var as f32,
                (1, 1, IMAGE_SIZE, IMAGE_SIZE),
                &Device::Cpu,
            )?;
            Some(ones.conv2d(&self.stem.w2, self.stem.pad, self.stem.stride, 1, 1)?)
        } else {
            None
        };
        Ok(())
    }

    pub fn adf_config(&self) -> AdfConfig {
        self.adf_cfg
    }

    /// Deterministic forward `[B,1,128,128] → [B,2]` (dropout off).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = self.stem.fwd(x)?.relu()?;
        if self.config.stem_pool {
            h = h.max_pool2d(2)?;
        }
        for b in &self.blocks {
            let y = b.c1.fwd(&h)?.relu()?;
            let y = b.c2.fwd(&y)?;
            let s = match &b.down {
                Some(d) => d.fwd(&h)?,
                None => h.clone(),
            };
            h = (y + s)?.relu()?;
        }
        let f = h.flatten_from(2)?.mean(2)?;
        let z = self.fc1.fwd(&f)?.relu()?;
        self.fc2.fwd(&z)
    }

    /// ADF through the trunk and `fc1` + ReLU: the Gaussian hidden layer `[B, hidden]` that
    /// the head's dropout acts on. With `block_dropout` = Some((rng, p)), a fresh keep mask is
    /// applied after every residual block (the every-block placement).
    pub(crate) fn adf_hidden(
        &self,
        x: &Tensor,
        mut block_dropout: Option<(&mut ChaCha8Rng, f64)>,
    ) -> Result<Gaussian> {
        let floor = self.adf_cfg.var_floor;
        let mean = self.stem.fwd(x)?;
        let var = match &self.stem_var {
            Some(v) => v.broadcast_as(mean.shape())?.contiguous()?,
            None => mean.zeros_like()?,
        };
        let mut g = adf::relu(&Gaussian { mean, var }, floor)?;
        if self.config.stem_pool {
            g = adf::max_pool2x2(&g)?;
        }
        for b in &self.blocks {
            let y = adf::relu(&b.c1.adf(&g)?, floor)?;
            let y = b.c2.adf(&y)?;
            let s = match &b.down {
                Some(d) => d.adf(&g)?,
                None => g.clone(),
            };
            g = adf::relu(&adf::add(&y, &s)?, floor)?;
            if let Some((rng, p)) = block_dropout.as_mut() {
                if *p > 0.0 {
                    let mut m = vec![0f32; g.mean.elem_count()];
                    fill_keep_mask(rng, *p, &mut m);
                    let mask = Tensor::from_vec(m, g.mean.shape(), g.mean.device())?;
                    g = adf::dropout(&g, &mask)?;
                }
            }
        }
        let f = adf::global_avg_pool(&g)?;
        adf::relu(&self.fc1.adf(&f)?, floor)
    }

    /// One head sample: dropout mask `mask` (len hidden, values 0 or 1/(1−p); None = no
    /// dropout) on the hidden Gaussian (`hm`, `hv`), then `fc2`. Returns normalised
    /// (mean, variance) of the 2 outputs, variance floored.
    pub(crate) fn head_sample(
        &self,
        hm: &[f32],
        hv: &[f32],
        mask: Option<&[f32]>,
    ) -> ([f64; 2], [f64; 2]) {
        let h = self.fc2_host.hidden;
        let mut mean = [self.fc2_host.b[0] as f64, self.fc2_host.b[1] as f64];
        let mut var = [0.0f64; 2];
        for j in 0..2 {
            let w = &self.fc2_host.w[j * h..(j + 1) * h];
            let (sm, sv) = match mask {
                Some(mk) => dot2(w, hm, hv, Some(mk)),
                None => dot2(w, hm, hv, None),
            };
            mean[j] += sm as f64;
            var[j] = (sv as f64).max(self.adf_cfg.var_floor);
        }
        (mean, var)
    }
}

/// `(Σ wᵢmᵢμᵢ, Σ (wᵢmᵢ)²σᵢ²)` with eight partial sums (so the loop vectorises).
#[inline]
fn dot2(w: &[f32], hm: &[f32], hv: &[f32], mask: Option<&[f32]>) -> (f32, f32) {
    let mut am = [0f32; 8];
    let mut av = [0f32; 8];
    let n8 = w.len() / 8 * 8;
    match mask {
        Some(mk) => {
            for i in (0..n8).step_by(8) {
                for l in 0..8 {
                    let wm = w[i + l] * mk[i + l];
                    am[l] += wm * hm[i + l];
                    av[l] += wm * wm * hv[i + l];
                }
            }
        }
        None => {
            for i in (0..n8).step_by(8) {
                for l in 0..8 {
                    am[l] += w[i + l] * hm[i + l];
                    av[l] += w[i + l] * w[i + l] * hv[i + l];
                }
            }
        }
    }
    let (mut sm, mut sv) = (am.iter().sum::<f32>(), av.iter().sum::<f32>());
    for i in n8..w.len() {
        let wm = w[i] * mask.map_or(1.0, |m| m[i]);
        sm += wm * hm[i];
        sv += wm * wm * hv[i];
    }
    (sm, sv)
}

/// Convert images to the network input `[B, 1, 128, 128]` (pixel/255). Each image must be
/// 128×128; `name(i)` names image i in the error.
pub(crate) fn images_to_tensor(pixels: &[&[u8]]) -> Result<Tensor> {
    let n = IMAGE_SIZE * IMAGE_SIZE;
    let mut data = Vec::with_capacity(pixels.len() * n);
    for p in pixels {
        data.extend(p.iter().map(|&v| v as f32 / 255.0));
    }
    Ok(Tensor::from_vec(
        data,
        (pixels.len(), 1, IMAGE_SIZE, IMAGE_SIZE),
        &Device::Cpu,
    )?)
}

impl FusedNet {
    /// Build from the live variables of a training network (eval-mode semantics).
    pub fn from_varmap(
        config: &NetConfig,
        adf_cfg: AdfConfig,
        varmap: &candle_nn::VarMap,
    ) -> Result<Self> {
        let data = varmap.data().lock().map_err(|_| crate::net::poisoned())?;
        let map: HashMap<String, Tensor> = data
            .iter()
            .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
            .collect();
        drop(data);
        FusedNet::new(config, adf_cfg, &map, Path::new("<memory>"))
    }

    /// ADF pass of the whole network without dropout: normalised output (mean, variance)
    /// `[B, 2]` each. With σ0² = 0 and a zero floor the mean equals [`FusedNet::forward`].
    pub fn adf_forward(&self, x: &Tensor) -> Result<MeanVar> {
        let g = self.adf_hidden(x, None)?;
        let h = self.config.hidden;
        let hm = g.mean.flatten_all()?.to_vec1::<f32>()?;
        let hv = g.var.flatten_all()?.to_vec1::<f32>()?;
        let b = hm.len() / h;
        let mut means = Vec::with_capacity(b);
        let mut vars = Vec::with_capacity(b);
        for i in 0..b {
            let (m, v) = self.head_sample(&hm[i * h..(i + 1) * h], &hv[i * h..(i + 1) * h], None);
            means.push(m);
            vars.push(v);
        }
        Ok((means, vars))
    }
}
