//! The trainable ResNet (candle `Var`s in a `VarMap`, batch-norm in train or eval mode).
//!
//! Shapes: input `[B, 1, 128, 128]` f32 (pixel/255); output `[B, 2]` (x, yaw in [−1, 1]).
//! Layer names (safetensors keys): `stem.conv.weight`, `stem.bn.{weight,bias,running_mean,
//! running_var}`, `stage{1..4}.block{1,2}.{conv1,bn1,conv2,bn2}`,
//! `stage{2..4}.block1.downsample.{conv,bn}`, `fc1.{weight,bias}`, `fc2.{weight,bias}`.
//!
//! One `train` flag drives both dropout (masks drawn from the caller's seeded RNG, since
//! candle's CPU RNG cannot be seeded) and batch-norm (batch statistics + running-average
//! update vs. running statistics).

use crate::config::{DropoutPlacement, NetConfig};
use crate::error::Result;
use crate::linear::Linear;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{BatchNorm, Conv2d, Conv2dConfig, VarBuilder, VarMap};
use rand::RngCore;
use rand_chacha::ChaCha8Rng;

/// Initial bias of the log-variance layer (normalised units).
pub(crate) const INIT_LOG_VAR: f32 = -4.0;

/// Batch-norm epsilon (PyTorch default).
pub(crate) const BN_EPS: f64 = 1e-5;

/// Fill `out` with an inverted-dropout keep mask: 0 with probability p, else 1/(1−p).
///
/// Uniforms are 16-bit (four per `u64`), so p is effectively rounded to a multiple of
/// 1/65536; the keep scale uses that rounded p so the mask's expectation is exactly 1.
/// For a fixed RNG state the same uniforms are used for every p ("common random numbers"),
/// which keeps p sweeps smooth.
///
/// Value i takes bits `16·(i mod 4)..` of the `(i / 4)`-th `u64` the RNG gives: the RNG's
/// bytes are read in blocks (`fill_bytes`, the same stream as `next_u64`, whose value is
/// its eight bytes little-endian) and each little-endian pair is one uniform, so the
/// compare runs over whole vectors instead of one `u64` at a time: 1.4 → 0.55 ns a value
/// on the AVX2 EPYC, where the masks were 7 % of the every-block MC pass's profile.
pub fn fill_keep_mask(rng: &mut ChaCha8Rng, p: f64, out: &mut [f32]) {
    /// Values per block: a multiple of 4, so only the last block ends inside a `u64`.
    const BLOCK: usize = 512;
    let rule = KeepRule::new(p);
    let mut bytes = [0u8; 2 * BLOCK];
    for chunk in out.chunks_mut(BLOCK) {
        // Whole `u64`s, as `next_u64` per four values draws.
        let bytes = &mut bytes[..chunk.len().div_ceil(4) * 8];
        rng.fill_bytes(bytes);
        for (o, u) in chunk.iter_mut().zip(bytes.chunks_exact(2)) {
            let u = u16::from_le_bytes([u[0], u[1]]);
            *o = if rule.keeps(u) { rule.scale } else { 0.0 };
        }
    }
}

/// The dropout rule for rate p on 16-bit uniforms: unit kept iff `u ≥ threshold`, kept
/// values scaled by `scale` = 1/(1 − p′), where p′ = threshold/65536 is p rounded to a
/// multiple of 1/65536 (so the mask's expectation is exactly 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeepRule {
    pub threshold: u32,
    pub scale: f32,
}

impl KeepRule {
    pub fn new(p: f64) -> Self {
        let threshold = (p.clamp(0.0, 1.0) * 65536.0).round() as u32;
        let p_eff = threshold as f64 / 65536.0;
        let scale = if threshold >= 65536 {
            0.0
        } else {
            (1.0 / (1.0 - p_eff)) as f32
        };
        KeepRule { threshold, scale }
    }

    /// Whether a unit with uniform `u` is kept.
    #[inline(always)]
    pub fn keeps(&self, u: u16) -> bool {
        u as u32 >= self.threshold
    }
}

/// The network's named tensors (a snapshot of the variables' current values).
pub(crate) fn weights_map(varmap: &VarMap) -> Result<std::collections::HashMap<String, Tensor>> {
    let data = varmap.data().lock().map_err(|_| poisoned())?;
    Ok(data
        .iter()
        .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
        .collect())
}

/// Dropout state for one forward pass in training mode.
pub struct DropoutCtx<'a> {
    pub rng: &'a mut ChaCha8Rng,
    pub p: f64,
}

impl DropoutCtx<'_> {
    fn apply(&mut self, x: &Tensor) -> Result<Tensor> {
        if self.p <= 0.0 {
            return Ok(x.clone());
        }
        let mut m = vec![0f32; x.elem_count()];
        fill_keep_mask(self.rng, self.p, &mut m);
        let mask = Tensor::from_vec(m, x.shape(), x.device())?;
        Ok(x.mul(&mask)?)
    }

    /// Element dropout on training activations `[C, B, H, W]` (channels first, see
    /// [`ResNet::hidden`]): the mask is drawn in `[B, C, H, W]` order, so a seed gives the
    /// same mask as on the batch-first tensor.
    fn apply_activations(&mut self, x: &Tensor) -> Result<Tensor> {
        if self.p <= 0.0 {
            return Ok(x.clone());
        }
        let (c, b, h, w) = x.dims4()?;
        let mut m = vec![0f32; x.elem_count()];
        fill_keep_mask(self.rng, self.p, &mut m);
        let t = kernels::layout::to_channels_first(&m, b, c, h * w);
        let mask = Tensor::from_vec(t, x.shape(), x.device())?;
        Ok(x.mul(&mask)?)
    }

    /// Channel dropout (Dropout2d) on training activations `[C, B, H, W]`: one keep
    /// decision per image and channel, drawn in image-major order.
    fn apply_channels(&mut self, x: &Tensor) -> Result<Tensor> {
        if self.p <= 0.0 {
            return Ok(x.clone());
        }
        let (c, b, _, _) = x.dims4()?;
        let mut m = vec![0f32; b * c];
        fill_keep_mask(self.rng, self.p, &mut m);
        let t = kernels::layout::to_channels_first(&m, b, c, 1);
        let mask = Tensor::from_vec(t, (c, b, 1, 1), x.device())?;
        Ok(x.broadcast_mul(&mask)?)
    }
}

/// Convolution (no bias) followed by batch-norm.
#[derive(Debug)]
pub(crate) struct ConvBn {
    pub conv: Conv2d,
    pub bn: BatchNorm,
}

impl ConvBn {
    fn new(c_in: usize, c_out: usize, k: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        Self::named(c_in, c_out, k, stride, vb.clone(), "conv", "bn")
    }
    fn named(
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        vb: VarBuilder,
        conv: &str,
        bn: &str,
    ) -> Result<Self> {
        let cfg = Conv2dConfig {
            padding: k / 2,
            stride,
            dilation: 1,
            groups: 1,
            cudnn_fwd_algo: None,
        };
        Ok(ConvBn {
            conv: candle_nn::conv2d_no_bias(c_in, c_out, k, cfg, vb.pp(conv))?,
            bn: candle_nn::batch_norm(c_out, BN_EPS, vb.pp(bn))?,
        })
    }
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        self.forward_relu(x, train, false)
    }
    /// Conv, batch-norm, then a ReLU when `relu`. In training, on channels-first
    /// activations `[C, B, H, W]` in and out, the convolution and batch-norm (with the ReLU)
    /// are one op each with its own backward ([`crate::ops::conv`], [`crate::bn`]); in eval,
    /// `[B, C, H, W]`, candle-nn's batch-norm.
    fn forward_relu(&self, x: &Tensor, train: bool, relu: bool) -> Result<Tensor> {
        let c = self.conv.config();
        let w = self.conv.weight();
        if train {
            let y = crate::ops::conv::conv2d_channels_first(x, w, c.stride, c.padding)?;
            return Ok(crate::bn::batch_norm_train(&y, &self.bn, relu)?);
        }
        let y = crate::ops::conv::conv2d_eval(x, w, c.stride, c.padding)?;
        let y = y.apply_t(&self.bn, false)?;
        Ok(if relu { y.relu()? } else { y })
    }
}

/// A ResNet basic block: conv-bn-relu-conv-bn + skip (1×1 conv-bn when the shape changes), relu.
#[derive(Debug)]
pub(crate) struct BasicBlock {
    pub c1: ConvBn,
    pub c2: ConvBn,
    pub down: Option<ConvBn>,
}

impl BasicBlock {
    fn new(c_in: usize, c_out: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        let down = if stride != 1 || c_in != c_out {
            Some(ConvBn::new(c_in, c_out, 1, stride, vb.pp("downsample"))?)
        } else {
            None
        };
        Ok(BasicBlock {
            c1: ConvBn::named(c_in, c_out, 3, stride, vb.clone(), "conv1", "bn1")?,
            c2: ConvBn::named(c_out, c_out, 3, 1, vb.clone(), "conv2", "bn2")?,
            down,
        })
    }
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        self.forward_drop(x, train, None)
    }
    /// With `channels` = Some: the framework's Dropout2d after conv1-bn-relu and after the
    /// residual add + relu.
    fn forward_drop(
        &self,
        x: &Tensor,
        train: bool,
        mut channels: Option<&mut DropoutCtx>,
    ) -> Result<Tensor> {
        let mut y = self.c1.forward_relu(x, train, true)?;
        if let Some(d) = channels.as_deref_mut() {
            y = d.apply_channels(&y)?;
        }
        let y = self.c2.forward_t(&y, train)?;
        let s = match &self.down {
            Some(d) => d.forward_t(x, train)?,
            None => x.clone(),
        };
        let out = if train {
            crate::bn::add_relu(&y, &s)?
        } else {
            (y + s)?.relu()?
        };
        match channels {
            Some(d) => d.apply_channels(&out),
            None => Ok(out),
        }
    }
}

/// The trainable network.
#[derive(Debug)]
pub struct ResNet {
    pub(crate) config: NetConfig,
    pub(crate) stem: ConvBn,
    /// `blocks[stage][block]`, stage 0..4, block 0..2.
    pub(crate) blocks: Vec<Vec<BasicBlock>>,
    pub(crate) fc1: Linear,
    pub(crate) fc2: Linear,
    /// The heteroscedastic head's log-variance layer (when `config.log_var`).
    pub(crate) fc2_logvar: Option<Linear>,
}

/// Channel width of each stage.
pub(crate) fn stage_widths(c: &NetConfig) -> [usize; 4] {
    [c.width, 2 * c.width, 4 * c.width, 8 * c.width]
}

impl ResNet {
    /// Build the layers over `vb` (names as in the module docs).
    pub fn new(config: &NetConfig, vb: VarBuilder) -> Result<Self> {
        config.validate()?;
        let w = stage_widths(config);
        let stem = ConvBn::new(
            1,
            w[0],
            config.stem_kernel,
            config.stem_stride,
            vb.pp("stem"),
        )?;
        let mut blocks = Vec::new();
        let mut c_in = w[0];
        for (s, &c_out) in w.iter().enumerate() {
            let stride = if s == 0 { 1 } else { 2 };
            let vs = vb.pp(format!("stage{}", s + 1));
            blocks.push(vec![
                BasicBlock::new(c_in, c_out, stride, vs.pp("block1"))?,
                BasicBlock::new(c_out, c_out, 1, vs.pp("block2"))?,
            ]);
            c_in = c_out;
        }
        let fc1 = Linear::new(config.features(), config.hidden, vb.pp("fc1"))?;
        let fc2 = Linear::new(config.hidden, 2, vb.pp("fc2"))?;
        let fc2_logvar = if config.log_var {
            Some(Linear::new(config.hidden, 2, vb.pp("fc2_logvar"))?)
        } else {
            None
        };
        Ok(ResNet {
            config: config.clone(),
            stem,
            blocks,
            fc1,
            fc2,
            fc2_logvar,
        })
    }

    /// Forward pass `[B,1,128,128] → [B,2]`. `train` switches batch-norm to batch statistics
    /// (updating the running averages) and enables dropout, whose masks come from `dropout`
    /// (required when `train` and p_tr > 0).
    pub fn forward_t(
        &self,
        x: &Tensor,
        train: bool,
        dropout: Option<&mut DropoutCtx>,
    ) -> Result<Tensor> {
        Ok(self.forward_heads(x, train, dropout, false)?.0)
    }

    /// [`ResNet::forward_t`] with the heteroscedastic head's output too: the means `[B, 2]`
    /// and, when `config.log_var`, the unclamped log-variances `[B, 2]` (both normalised).
    /// With `detach_var`, the log-variance layer reads the hidden layer through a
    /// stop-gradient: its loss trains only `fc2_logvar`, and the trunk and `fc1` learn from
    /// the mean's loss alone.
    pub fn forward_heads(
        &self,
        x: &Tensor,
        train: bool,
        mut dropout: Option<&mut DropoutCtx>,
        detach_var: bool,
    ) -> Result<(Tensor, Option<Tensor>)> {
        let framework = train && self.config.train_dropout == DropoutPlacement::Framework;
        let mut h = self.hidden(x, train, dropout.as_deref_mut())?;
        if train && !framework {
            if let Some(d) = dropout {
                h = d.apply(&h)?;
            }
        }
        let lv = match &self.fc2_logvar {
            Some(l) if detach_var => Some(l.forward(&h.detach())?),
            Some(l) => Some(l.forward(&h)?),
            None => None,
        };
        Ok((self.fc2.forward(&h)?, lv))
    }

    /// The head's hidden layer `[B, hidden]` (after `fc1` and its ReLU, before the head's
    /// dropout): what `fc2` and `fc2_logvar` read. Trunk dropout as in
    /// [`ResNet::forward_heads`].
    pub(crate) fn hidden(
        &self,
        x: &Tensor,
        train: bool,
        mut dropout: Option<&mut DropoutCtx>,
    ) -> Result<Tensor> {
        let every = self.config.train_dropout == DropoutPlacement::EveryBlock;
        let framework = train && self.config.train_dropout == DropoutPlacement::Framework;
        // Training keeps the activations channels first, `[C, B, H, W]`: the layout the
        // training convolution writes and batch-norm and the next im2col read, so no
        // transpose or copy comes between. The input `[B, 1, H, W]` is already that.
        let x = if train {
            let (b, c, hh, ww) = x.dims4()?;
            if c == 1 {
                x.reshape((1, b, hh, ww))?
            } else {
                x.transpose(0, 1)?.contiguous()?
            }
        } else {
            x.clone()
        };
        let mut h = self.stem.forward_relu(&x, train, true)?;
        if self.config.stem_pool {
            // A per-channel mask commutes with max-pooling, so the framework's dropout after
            // the stem can come after the pool.
            h = crate::pool::max_pool2x2(&h)?;
        }
        if framework {
            if let Some(d) = dropout.as_deref_mut() {
                h = d.apply_channels(&h)?;
            }
        }
        for stage in &self.blocks {
            for b in stage {
                h = if framework {
                    b.forward_drop(&h, train, dropout.as_deref_mut())?
                } else {
                    b.forward_t(&h, train)?
                };
                if train && every {
                    if let Some(d) = dropout.as_deref_mut() {
                        h = d.apply_activations(&h)?;
                    }
                }
            }
        }
        let mut h = h.flatten_from(2)?.mean(2)?;
        if train {
            h = h.t()?.contiguous()?;
        }
        Ok(self.fc1.forward(&h)?.relu()?)
    }
}

/// Names of the trainable tensors (everything but the batch-norm running statistics).
pub(crate) fn is_trainable(name: &str) -> bool {
    !(name.ends_with("running_mean") || name.ends_with("running_var"))
}

/// Build a network with seeded initial weights: convolutions Kaiming-normal (fan-in, ReLU
/// gain), linear weights and biases uniform ±1/√fan_in (PyTorch's defaults), batch-norm
/// γ = 1, β = 0, running mean 0, variance 1.
pub fn init_network(config: &NetConfig, seed: u64) -> Result<(VarMap, ResNet)> {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal, Uniform};
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let net = ResNet::new(config, vb)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = varmap.data().lock().map_err(|_| poisoned())?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    // fan-in of each linear layer, to initialise its bias.
    let fan_in_of = |layer: &str| -> usize {
        data.get(&format!("{layer}.weight"))
            .map(|v| v.as_tensor().dims().iter().skip(1).product())
            .unwrap_or(1)
    };
    for name in names {
        let var: &Var = &data[name];
        let dims = var.as_tensor().dims().to_vec();
        let n: usize = dims.iter().product();
        let vals: Vec<f32> = if name.ends_with("running_var") {
            vec![1.0; n]
        } else if name.ends_with("running_mean") {
            vec![0.0; n]
        } else if dims.len() == 4 {
            let fan_in: usize = dims[1..].iter().product();
            let std = (2.0 / fan_in as f64).sqrt();
            let d = Normal::new(0.0, std).map_err(|e| distribution(name, e))?;
            (0..n).map(|_| d.sample(&mut rng) as f32).collect()
        } else if name == "fc2_logvar.bias" {
            // Start at σ² = e⁻⁴ (σ ≈ 0.14 of the half-range, near the errors of a first
            // epoch): the bias moves about lr per Adam step, too slowly to get there itself.
            vec![INIT_LOG_VAR; n]
        } else if name.starts_with("fc") {
            let layer = name.rsplit_once('.').map(|(l, _)| l).unwrap_or(name);
            let fan_in = if dims.len() == 2 {
                dims[1]
            } else {
                fan_in_of(layer)
            };
            let a = 1.0 / (fan_in as f64).sqrt();
            let d = Uniform::new_inclusive(-a, a).map_err(|e| distribution(name, e))?;
            (0..n).map(|_| d.sample(&mut rng) as f32).collect()
        } else if name.ends_with("weight") {
            vec![1.0; n]
        } else {
            vec![0.0; n]
        };
        var.set(&Tensor::from_vec(vals, dims, &Device::Cpu)?)?;
    }
    drop(data);
    Ok((varmap, net))
}

pub(crate) fn poisoned() -> crate::EstimatorError {
    crate::EstimatorError::LockPoisoned
}

/// The error of a distribution of the initial weights of tensor `name` that could not be made.
fn distribution(name: &str, e: impl std::fmt::Display) -> crate::EstimatorError {
    crate::EstimatorError::Distribution {
        tensor: name.to_string(),
        message: e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The mask as first written: one `next_u64` per four values, bits `16·i..` for the
    /// i-th of them.
    fn keep_mask_by_u64(rng: &mut ChaCha8Rng, p: f64, out: &mut [f32]) {
        let rule = KeepRule::new(p);
        for chunk in out.chunks_mut(4) {
            let r = rng.next_u64();
            for (i, o) in chunk.iter_mut().enumerate() {
                let u = ((r >> (16 * i)) & 0xffff) as u16;
                *o = if rule.keeps(u) { rule.scale } else { 0.0 };
            }
        }
    }

    #[test]
    fn keep_mask_reads_the_stream_as_next_u64_does() {
        // Lengths inside a `u64`, a block and past a block, the RNG at an even and an odd
        // 32-bit word (after a `next_u32`), and past a ChaCha block boundary.
        for (n, skip) in [
            (1, 0),
            (3, 1),
            (4, 0),
            (7, 1),
            (513, 0),
            (2051, 1),
            (5000, 3),
        ] {
            for p in [0.0, 0.11, 0.5] {
                let mut a = ChaCha8Rng::seed_from_u64(7);
                let mut b = ChaCha8Rng::seed_from_u64(7);
                for _ in 0..skip {
                    a.next_u32();
                    b.next_u32();
                }
                let (mut ma, mut mb) = (vec![9f32; n], vec![9f32; n]);
                fill_keep_mask(&mut a, p, &mut ma);
                keep_mask_by_u64(&mut b, p, &mut mb);
                assert_eq!(ma, mb, "n {n}, skip {skip}, p {p}");
                // And the RNG is left at the same place.
                assert_eq!(a.next_u64(), b.next_u64(), "n {n}, skip {skip}, p {p}");
            }
        }
        let mut m = vec![0f32; 4096];
        fill_keep_mask(&mut ChaCha8Rng::seed_from_u64(1), 0.25, &mut m);
        let kept = m.iter().filter(|&&v| v > 0.0).count();
        assert!(
            (2900..3250).contains(&kept),
            "{kept} of 4096 kept at p 0.25"
        );
    }
}
