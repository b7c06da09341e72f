//! The inference network: batch-norm folded into the convolutions (exact in eval mode), with a
//! deterministic forward pass and an ADF (mean + variance) forward pass over the same weights.
//!
//! The ADF stem variance does not depend on the image (the input variance σ0² is constant), so
//! it is computed once at construction: `(W⊙W) ∗ σ0²` is a fixed `[1, C, H, W]` map.

use crate::adf::{self, Gaussian};
use crate::config::{AdfConfig, NetConfig, IMAGE_SIZE};
use crate::conv::{sgemm, InferConv};
use crate::error::{EstimatorError, Result};
use crate::head::{Fc2Host, HeadTerms};
use crate::net::fill_keep_mask;
use crate::net::BN_EPS;
use candle_core::{Device, Tensor};
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::path::Path;

/// A convolution with its batch-norm folded in: `w` for the mean (with the folded bias),
/// `w ⊙ w` for the variance.
#[derive(Debug, Clone)]
pub(crate) struct FConv {
    mean: InferConv,
    var: InferConv,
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
        let (c_out, c_in, k, _) = w.dims4()?;
        let w = w.broadcast_mul(&s.reshape(((), 1, 1, 1))?)?;
        let w = w.flatten_all()?.to_vec1::<f32>()?;
        let mean = InferConv {
            w: w.clone(),
            bias: Some(b.to_vec1::<f32>()?),
            c_out,
            c_in,
            k,
            stride,
            pad: k / 2,
        };
        let var = InferConv {
            w: w.iter().map(|v| v * v).collect(),
            bias: None,
            ..mean.clone()
        };
        Ok(FConv { mean, var })
    }
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self.mean.forward(x)?)
    }
    /// The mean and variance convolutions are independent: they run concurrently on the
    /// rayon pool.
    fn adf(&self, g: &Gaussian) -> Result<Gaussian> {
        let (mean, var) = rayon::join(|| self.mean.forward(&g.mean), || self.var.forward(&g.var));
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

/// A linear layer with host weights, `[in, out]` row-major (transposed), for [`sgemm`].
#[derive(Debug, Clone)]
struct FLinear {
    wt: Vec<f32>,
    b: Vec<f32>,
    n_in: usize,
    n_out: usize,
}

impl FLinear {
    fn new(t: &Tensors, name: &str) -> Result<Self> {
        let w = t.get(&format!("{name}.weight"))?;
        let (n_out, n_in) = w.dims2()?;
        let wt = w.t()?.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
        Ok(FLinear {
            wt,
            b: t.get(&format!("{name}.bias"))?.to_vec1::<f32>()?,
            n_in,
            n_out,
        })
    }
    /// Add the bias to every row of `out` (`[B, out]`).
    fn add_bias(&self, out: &mut [f32]) {
        for row in out.chunks_exact_mut(self.n_out) {
            row.iter_mut().zip(&self.b).for_each(|(o, b)| *o += b);
        }
    }
    /// `x [B, in]` → `x·W + b`, `[B, out]`.
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n_in) = x.dims2()?;
        if n_in != self.n_in {
            return Err(EstimatorError::Numerical(format!(
                "linear layer: input has {n_in} features, expected {}",
                self.n_in
            )));
        }
        let xv = x.flatten_all()?.to_vec1::<f32>()?;
        let mut out = vec![0f32; b * self.n_out];
        sgemm(&xv, &self.wt, &mut out, b, n_in, self.n_out);
        self.add_bias(&mut out);
        Ok(Tensor::from_vec(out, (b, self.n_out), x.device())?)
    }
    /// ADF: mean `x·W + b` and variance `σ²·(W⊙W)` in one pass over the weights (the layer
    /// is memory-bound: `fc1` is 64 × 8192), the columns split between two tasks at batch 1
    /// and the images between tasks otherwise.
    fn adf(&self, g: &Gaussian) -> Result<Gaussian> {
        let (b, n_in) = g.mean.dims2()?;
        if n_in != self.n_in || g.var.dims2()? != (b, n_in) {
            return Err(EstimatorError::Numerical(format!(
                "linear layer: input is {:?}/{:?}, expected {} features",
                g.mean.dims(),
                g.var.dims(),
                self.n_in
            )));
        }
        let xm = g.mean.flatten_all()?.to_vec1::<f32>()?;
        let xv = g.var.flatten_all()?.to_vec1::<f32>()?;
        let n = self.n_out;
        let mut om = vec![0f32; b * n];
        let mut ov = vec![0f32; b * n];
        if b == 1 {
            let h = n / 32 * 16; // a multiple of the kernel's 16 columns
            let (m1, m2) = om.split_at_mut(h);
            let (v1, v2) = ov.split_at_mut(h);
            rayon::join(
                || adf_linear_row(&xm, &xv, &self.wt, n, 0, m1, v1),
                || adf_linear_row(&xm, &xv, &self.wt, n, h, m2, v2),
            );
        } else {
            use rayon::prelude::*;
            om.par_chunks_mut(n)
                .zip(ov.par_chunks_mut(n))
                .enumerate()
                .for_each(|(r, (m, v))| {
                    let x = r * n_in..(r + 1) * n_in;
                    adf_linear_row(&xm[x.clone()], &xv[x], &self.wt, n, 0, m, v)
                });
        }
        self.add_bias(&mut om);
        let dev = g.mean.device();
        Ok(Gaussian {
            mean: Tensor::from_vec(om, (b, n), dev)?,
            var: Tensor::from_vec(ov, (b, n), dev)?,
        })
    }
}

/// Columns `j0..j0 + om.len()` of one ADF linear row: `om[j] = Σₖ xm[k]·W[k, j]`,
/// `ov[j] = Σₖ xv[k]·W[k, j]²` for `wt` = W row-major `[in, n]`.
fn adf_linear_row(
    xm: &[f32],
    xv: &[f32],
    wt: &[f32],
    n: usize,
    j0: usize,
    om: &mut [f32],
    ov: &mut [f32],
) {
    pulp::Arch::new().dispatch(AdfLinearRow {
        xm,
        xv,
        wt,
        n,
        j0,
        om,
        ov,
    })
}

struct AdfLinearRow<'a> {
    xm: &'a [f32],
    xv: &'a [f32],
    wt: &'a [f32],
    n: usize,
    j0: usize,
    om: &'a mut [f32],
    ov: &'a mut [f32],
}

impl pulp::WithSimd for AdfLinearRow<'_> {
    type Output = ();
    // inline(always) so the loops are compiled inside pulp's `#[target_feature]` wrapper.
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        let AdfLinearRow {
            xm,
            xv,
            wt,
            n,
            j0,
            om,
            ov,
        } = self;
        let width = om.len().min(ov.len());
        let mut j = 0;
        while j < width {
            let w16 = (width - j).min(16);
            let (mut am, mut av) = ([0f32; 16], [0f32; 16]);
            for (k, (&m, &v)) in xm.iter().zip(xv).enumerate() {
                let row = &wt[k * n + j0 + j..k * n + j0 + j + w16];
                if w16 == 16 {
                    let row: &[f32; 16] = row.try_into().expect("16 columns");
                    for l in 0..16 {
                        am[l] = m.mul_add(row[l], am[l]);
                        av[l] = v.mul_add(row[l] * row[l], av[l]);
                    }
                } else {
                    for l in 0..w16 {
                        am[l] = m.mul_add(row[l], am[l]);
                        av[l] = v.mul_add(row[l] * row[l], av[l]);
                    }
                }
            }
            om[j..j + w16].copy_from_slice(&am[..w16]);
            ov[j..j + w16].copy_from_slice(&av[..w16]);
            j += w16;
        }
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
    /// The heteroscedastic head's log-variance layer (when `config.log_var`).
    pub(crate) logvar: Option<crate::hetero::LogVarHead>,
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
        let logvar = crate::hetero::LogVarHead::load(config, map, path)?;
        let mut net = FusedNet {
            config: config.clone(),
            adf_cfg,
            stem,
            stem_var: None,
            blocks,
            fc1,
            fc2,
            fc2_host,
            logvar,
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
            Some(self.stem.var.forward(&ones)?)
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

    /// The mask-independent `fc2` terms of one image's hidden Gaussian (`hm`, `hv`, length
    /// `hidden`), for head sampling.
    pub(crate) fn head_terms(&self, hm: &[f32], hv: &[f32]) -> HeadTerms {
        HeadTerms::new(&self.fc2_host, hm, hv, self.adf_cfg.var_floor)
    }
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
        let map = crate::net::weights_map(varmap)?;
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
            let r = i * h..(i + 1) * h;
            let (m, mut v) = self.head_terms(&hm[r.clone()], &hv[r.clone()]).full();
            if let Some(lv) = &self.logvar {
                let d = lv.terms(&hm[r]).full();
                v = [v[0] + d[0], v[1] + d[1]];
            }
            means.push(m);
            vars.push(v);
        }
        Ok((means, vars))
    }

    /// The framework placement's ADF pass for one image `x` `[1, 1, 128, 128]` and `n` MC
    /// samples: the stem runs once, then the batch of `n` copies gets a fresh channel keep
    /// mask (values 0 or 1/(1 − p), from `rng`) after the stem, after every block's
    /// conv1-bn-relu and after every residual add + relu; no dropout in the head. Returns
    /// the hidden Gaussians `[n, hidden]`.
    pub(crate) fn adf_hidden_framework(
        &self,
        x: &Tensor,
        n: usize,
        rng: &mut ChaCha8Rng,
        p: f64,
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
        let mut drop = |g: &Gaussian| -> Result<Gaussian> {
            let (b, c, _, _) = g.mean.dims4()?;
            let mut m = vec![0f32; b * c];
            fill_keep_mask(rng, p, &mut m);
            let mask = Tensor::from_vec(m, (b, c, 1, 1), g.mean.device())?;
            Ok(Gaussian {
                mean: g.mean.broadcast_mul(&mask)?,
                var: g.var.broadcast_mul(&mask.sqr()?)?,
            })
        };
        let (_, c, hh, ww) = g.mean.dims4()?;
        let rep =
            |t: &Tensor| -> Result<Tensor> { Ok(t.broadcast_as((n, c, hh, ww))?.contiguous()?) };
        g = drop(&Gaussian {
            mean: rep(&g.mean)?,
            var: rep(&g.var)?,
        })?;
        for b in &self.blocks {
            let y = drop(&adf::relu(&b.c1.adf(&g)?, floor)?)?;
            let y = b.c2.adf(&y)?;
            let s = match &b.down {
                Some(d) => d.adf(&g)?,
                None => g.clone(),
            };
            g = drop(&adf::relu(&adf::add(&y, &s)?, floor)?)?;
        }
        let f = adf::global_avg_pool(&g)?;
        adf::relu(&self.fc1.adf(&f)?, floor)
    }

    /// `n` head-dropout samples of one image's hidden Gaussian (`hm`, `hv`) at rate `p`, as
    /// normalised (mean, total variance), the log-variance head's data variance (if any)
    /// added to each sample's variance.
    pub(crate) fn mc_head(
        &self,
        hm: &[f32],
        hv: &[f32],
        rng: &mut ChaCha8Rng,
        p: f64,
        n: usize,
    ) -> ([f64; 2], [f64; 2]) {
        let terms = self.head_terms(hm, hv);
        let lv = self.logvar.as_ref().map(|l| l.terms(hm));
        crate::hetero::head_mc(&terms, lv.as_ref(), rng, p, n)
    }

    /// `n` MC samples of one image `x` `[1, 1, 128, 128]` with dropout in the trunk
    /// (`EveryBlock`: element masks after every block and in the head, the samples as one
    /// batch from the input; `Framework`: see [`FusedNet::adf_hidden_framework`]), as
    /// normalised (mean, total variance).
    pub(crate) fn mc_trunk(
        &self,
        x: &Tensor,
        framework: bool,
        rng: &mut ChaCha8Rng,
        p: f64,
        n: usize,
    ) -> Result<([f64; 2], [f64; 2])> {
        let h = self.config.hidden;
        let g = if framework {
            self.adf_hidden_framework(x, n, rng, p)?
        } else {
            let xs = x.repeat((n, 1, 1, 1))?;
            self.adf_hidden(&xs, Some((&mut *rng, p)))?
        };
        let hm = g.mean.flatten_all()?.to_vec1::<f32>()?;
        let hv = g.var.flatten_all()?.to_vec1::<f32>()?;
        let mut means = Vec::with_capacity(n);
        let mut vars = Vec::with_capacity(n);
        for s in 0..n {
            let r = s * h..(s + 1) * h;
            let (m, v) = if framework {
                // No dropout in the head.
                let (m, mut v) = self.head_terms(&hm[r.clone()], &hv[r.clone()]).full();
                if let Some(lv) = &self.logvar {
                    let d = lv.terms(&hm[r]).full();
                    v = [v[0] + d[0], v[1] + d[1]];
                }
                (m, v)
            } else {
                self.mc_head(&hm[r.clone()], &hv[r], rng, p, 1)
            };
            means.push(m);
            vars.push(v);
        }
        Ok(crate::adf::combine_mc(&means, &vars))
    }

    /// Test reference: the deterministic forward of one image with the framework's channel
    /// masks given explicitly (`masks[k]`, one value per channel, in the order the dropout
    /// layers run: stem, then conv1 and add of each block), `[1, 2]` normalised outputs.
    #[cfg(test)]
    pub(crate) fn forward_channel_masked(&self, x: &Tensor, masks: &[Vec<f32>]) -> Result<Tensor> {
        let mut k = 0;
        let mut apply = |h: Tensor| -> Result<Tensor> {
            let m = &masks[k];
            k += 1;
            let t = Tensor::from_vec(m.clone(), (1, m.len(), 1, 1), h.device())?;
            Ok(h.broadcast_mul(&t)?)
        };
        let mut h = self.stem.fwd(x)?.relu()?;
        if self.config.stem_pool {
            h = h.max_pool2d(2)?;
        }
        h = apply(h)?;
        for b in &self.blocks {
            let y = apply(b.c1.fwd(&h)?.relu()?)?;
            let y = b.c2.fwd(&y)?;
            let s = match &b.down {
                Some(d) => d.fwd(&h)?,
                None => h.clone(),
            };
            h = apply((y + s)?.relu()?)?;
        }
        let f = h.flatten_from(2)?.mean(2)?;
        let z = self.fc1.fwd(&f)?.relu()?;
        self.fc2.fwd(&z)
    }
}

#[cfg(test)]
mod tests {
    use crate::config::*;
    use crate::fused::{images_to_tensor, FusedNet};
    use crate::net::init_network;
    use crate::test_util::{perturb_bn, random_images, tiny_net, R};

    #[test]
    fn adf_without_noise_equals_deterministic_forward() -> R {
        let cfg = tiny_net();
        let (varmap, net) = init_network(&cfg, 7)?;
        perturb_bn(&varmap, 8)?;
        let adf0 = AdfConfig {
            input_var: 0.0,
            var_floor: 0.0,
        };
        let fused = FusedNet::from_varmap(&cfg, adf0, &varmap)?;
        let imgs = random_images(3, 9);
        let px: Vec<&[u8]> = imgs.iter().map(|v| v.as_slice()).collect();
        let x = images_to_tensor(&px)?;
        let det = fused.forward(&x)?.to_vec2::<f32>()?;
        let eval = net.forward_t(&x, false, None)?.to_vec2::<f32>()?;
        let (am, av) = fused.adf_forward(&x)?;
        for b in 0..3 {
            for j in 0..2 {
                // Folding BN into the conv only reorders float operations.
                assert!(
                    (det[b][j] - eval[b][j]).abs() < 1e-4,
                    "fused {} vs bn {}",
                    det[b][j],
                    eval[b][j]
                );
                assert!(
                    (am[b][j] - det[b][j] as f64).abs() < 1e-5,
                    "adf {} vs det {}",
                    am[b][j],
                    det[b][j]
                );
                assert!(av[b][j].abs() < 1e-12, "variance {} should be 0", av[b][j]);
            }
        }
        // With input noise the mean moves only slightly and the variance becomes positive.
        let fused_n = FusedNet::from_varmap(&cfg, AdfConfig::default(), &varmap)?;
        let (_, vn) = fused_n.adf_forward(&x)?;
        assert!(vn.iter().all(|v| v[0] > 0.0 && v[1] > 0.0));
        Ok(())
    }
}
