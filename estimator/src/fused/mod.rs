//! The inference network: batch-norm folded into the convolutions (exact in eval mode), with a
//! deterministic forward pass and an ADF (mean + variance) forward pass over the same weights.
//!
//! The ADF stem variance does not depend on the image (the input variance σ0² is constant), so
//! it is computed once at construction: `(W⊙W) ∗ σ0²` is a fixed `[1, C, H, W]` map.

use crate::adf::{self, flush_subnormal, Gaussian};
use crate::config::{AdfConfig, NetConfig, IMAGE_SIZE};
use crate::error::{EstimatorError, Result};
use crate::head::{Fc2Host, HeadTerms, Products};
use crate::net::fill_keep_mask;
use crate::net::BN_EPS;
use candle_core::{Device, Tensor};
use kernels::adf_linear::{adf_linear_rows, linear_rows_on, STRIP};
use kernels::{sgemm, InferConv};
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
        let w2 = w.iter().map(|v| flush_subnormal(v * v)).collect();
        let shape = (c_out, c_in, k);
        let mean = InferConv::new(w, Some(b.to_vec1::<f32>()?), shape, stride, k / 2);
        let var = InferConv::new(w2, None, shape, stride, k / 2);
        Ok(FConv { mean, var })
    }
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        Ok(crate::ops::conv::infer(&self.mean, x, false)?)
    }
    fn fwd_relu(&self, x: &Tensor) -> Result<Tensor> {
        Ok(crate::ops::conv::infer(&self.mean, x, true)?)
    }
    /// The mean and variance convolutions are independent: they run concurrently on the
    /// rayon pool.
    fn adf(&self, g: &Gaussian) -> Result<Gaussian> {
        let (mean, var) = rayon::join(
            || crate::ops::conv::infer(&self.mean, &g.mean, false),
            || crate::ops::conv::infer(&self.var, &g.var, false),
        );
        Ok(Gaussian {
            mean: mean?,
            var: var?,
        })
    }
}

impl FConv {
    /// `relu(adf(g) + residual)`, the residual optional, in one pass: each task convolves the
    /// mean and the variance of its part of the output, adds the residual and rectifies it
    /// while it is in cache. A batch splits by image; one image splits by halves of its
    /// output rows, or of its output channels where it has fewer pixels than channels (one
    /// hand-off per layer).
    /// The same values as [`FConv::adf`], [`adf::add`] and [`adf::relu`] in turn.
    fn adf_relu(&self, g: &Gaussian, residual: Option<&Gaussian>, floor: f64) -> Result<Gaussian> {
        let (b, c, h, w) = g.mean.dims4()?;
        if c != self.mean.c_in || g.var.dims4()? != (b, c, h, w) {
            return Err(candle_core::Error::Msg(format!(
                "adf conv: input {:?} / {:?} does not fit {} input channels",
                g.mean.dims(),
                g.var.dims(),
                self.mean.c_in
            ))
            .into());
        }
        let (ho, wo) = self.mean.out_hw(h, w);
        let shape = (b, self.mean.c_out, ho, wo);
        if let Some(r) = residual {
            if r.mean.dims4()? != shape || r.var.dims4()? != shape {
                return Err(candle_core::Error::Msg(format!(
                    "adf conv: residual {:?} does not fit the output {shape:?}",
                    r.mean.dims()
                ))
                .into());
            }
        }
        let n = b * self.mean.c_out * ho * wo;
        let mut out = vec![0f32; 2 * n];
        let (om, ov) = out.split_at_mut(n);
        with_host(&g.mean, |xm| {
            with_host(&g.var, |xv| match residual {
                Some(r) => with_host(&r.mean, |rm| {
                    with_host(&r.var, |rv| {
                        self.adf_relu_into(xm, xv, Some((rm, rv)), (b, h, w), floor, om, ov);
                        Ok(())
                    })
                }),
                None => {
                    self.adf_relu_into(xm, xv, None, (b, h, w), floor, om, ov);
                    Ok(())
                }
            })
        })?;
        let out = Tensor::from_vec(out, (2, n), g.mean.device())?;
        Ok(Gaussian {
            mean: out.narrow(0, 0, 1)?.reshape(shape)?,
            var: out.narrow(0, 1, 1)?.reshape(shape)?,
        })
    }

    /// [`FConv::adf_relu`] on host slices: inputs `[B, C_in, h, w]`, residual and outputs
    /// `[B, C_out, H_o, W_o]`.
    #[allow(clippy::too_many_arguments)]
    fn adf_relu_into(
        &self,
        xm: &[f32],
        xv: &[f32],
        residual: Option<(&[f32], &[f32])>,
        (b, h, w): (usize, usize, usize),
        floor: f64,
        om: &mut [f32],
        ov: &mut [f32],
    ) {
        use rayon::prelude::*;
        let (co, img_in) = (self.mean.c_out, self.mean.c_in * h * w);
        let (ho, wo) = self.mean.out_hw(h, w);
        let plane = ho * wo;
        let floor = floor as f32;
        // Output rows `oys` of the channels `chans` of image `i`: `[|chans|, |oys|·W_o]`
        // mean and variance.
        let part = |i: usize, oys: std::ops::Range<usize>, chans: std::ops::Range<usize>| {
            let (y0, nr, nc) = (oys.start * wo, oys.len() * wo, chans.len());
            let (mut m, mut v) = (vec![0f32; nc * nr], vec![0f32; nc * nr]);
            let (xm, xv) = (
                &xm[i * img_in..(i + 1) * img_in],
                &xv[i * img_in..(i + 1) * img_in],
            );
            self.mean
                .rows_into(xm, (h, w), oys.clone(), chans.clone(), &mut m);
            self.var.rows_into(xv, (h, w), oys, chans.clone(), &mut v);
            if let Some((rm, rv)) = residual {
                let base = (i * co + chans.start) * plane + y0;
                for (k, (m, v)) in m
                    .chunks_exact_mut(nr)
                    .zip(v.chunks_exact_mut(nr))
                    .enumerate()
                {
                    let r = base + k * plane..base + k * plane + nr;
                    m.iter_mut().zip(&rm[r.clone()]).for_each(|(a, b)| *a += b);
                    v.iter_mut().zip(&rv[r]).for_each(|(a, b)| *a += b);
                }
            }
            adf::relu_in_place(&mut m, &mut v, floor);
            (m, v)
        };
        // Copy rows `y0..y0 + nr` (flattened) of every channel of one image into its planes.
        let place = |src: &[f32], dst: &mut [f32], y0: usize, nr: usize| {
            for (s, d) in src.chunks_exact(nr).zip(dst.chunks_exact_mut(plane)) {
                d[y0..y0 + nr].copy_from_slice(s);
            }
        };
        let two = b == 1 && rayon::current_num_threads() >= 2;
        if two && plane >= co && ho >= 2 {
            // More pixels than channels: halves of the output rows.
            let h1 = ho / 2;
            let ((m1, v1), (m2, v2)) =
                rayon::join(|| part(0, 0..h1, 0..co), || part(0, h1..ho, 0..co));
            let (n1, n2) = (h1 * wo, (ho - h1) * wo);
            place(&m1, om, 0, n1);
            place(&v1, ov, 0, n1);
            place(&m2, om, n1, n2);
            place(&v2, ov, n1, n2);
        } else if two && co >= 16 {
            // More channels than pixels: halves of the channels (whole blocks of the
            // kernel, so each reads its part of the packed weights), each over the whole
            // image, so every gemm keeps its full width of columns.
            let c1 = kernels::first_half_rows(kernels::simd::arch(), co);
            let ((m1, v1), (m2, v2)) =
                rayon::join(|| part(0, 0..ho, 0..c1), || part(0, 0..ho, c1..co));
            om[..c1 * plane].copy_from_slice(&m1);
            ov[..c1 * plane].copy_from_slice(&v1);
            om[c1 * plane..].copy_from_slice(&m2);
            ov[c1 * plane..].copy_from_slice(&v2);
        } else {
            om.par_chunks_mut(co * plane)
                .zip(ov.par_chunks_mut(co * plane))
                .enumerate()
                .for_each(|(i, (om, ov))| {
                    let (m, v) = part(i, 0..ho, 0..co);
                    om.copy_from_slice(&m);
                    ov.copy_from_slice(&v);
                });
        }
    }
}

impl FConv {
    /// [`FConv::adf`] of a batch laid out channels first: the mean's product on one task,
    /// the variance's on the other (the same work, `w` and `w ⊙ w` being the same shape).
    fn adf_planes(&self, g: &Planes) -> Planes {
        let (ho, wo) = self.mean.out_hw(g.h, g.w);
        let n = self.mean.c_out * g.b * ho * wo;
        let conv = |c: &InferConv, x: &[f32]| {
            let mut out = vec![0f32; n];
            c.forward_channels_first_into(x, (g.b, g.h, g.w), &mut out);
            out
        };
        let (mean, var) = rayon::join(|| conv(&self.mean, &g.mean), || conv(&self.var, &g.var));
        Planes {
            mean,
            var,
            c: self.mean.c_out,
            b: g.b,
            h: ho,
            w: wo,
        }
    }

    /// [`FConv::adf_relu`] of a batch laid out channels first: the convolution
    /// ([`FConv::adf_planes`]), then the residual add and the ADF ReLU in two halves on the
    /// pool. The same values as [`FConv::adf_relu`] of the `[B, C, H, W]` batch.
    fn adf_relu_planes(&self, g: &Planes, residual: Option<&Planes>, floor: f64) -> Planes {
        let mut y = self.adf_planes(g);
        y.add_relu(residual, floor);
        y
    }
}

impl FBlock {
    /// The block in ADF: `relu(c2(relu(c1(g))) + down(g))`, the identity when there is no
    /// downsample.
    fn adf(&self, g: &Gaussian, floor: f64) -> Result<Gaussian> {
        let y = self.c1.adf_relu(g, None, floor)?;
        let s = match &self.down {
            Some(d) => d.adf(g)?,
            None => g.clone(),
        };
        self.c2.adf_relu(&y, Some(&s), floor)
    }

    /// [`FBlock::adf`] of a batch laid out channels first.
    fn adf_planes(&self, g: &Planes, floor: f64) -> Planes {
        let y = self.c1.adf_relu_planes(g, None, floor);
        let s = self.down.as_ref().map(|d| d.adf_planes(g));
        self.c2
            .adf_relu_planes(&y, Some(s.as_ref().unwrap_or(g)), floor)
    }
}

/// `f` on the f32 values of a contiguous CPU tensor, read in place.
fn with_host<T>(t: &Tensor, f: impl FnOnce(&[f32]) -> Result<T>) -> Result<T> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        candle_core::Storage::Cpu(cpu) => f(crate::ops::contiguous_f32(cpu, layout, "adf conv")?),
        _ => Err(candle_core::Error::Msg("adf conv: the tensor is not on the CPU".into()).into()),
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

/// A linear layer that also runs in ADF (`fc1`): its weights and their squares are kept
/// in strips of [`STRIP`] output columns, each strip `[in, STRIP]` contiguous (the last one
/// zero-padded), because walking `in` down a column of `wt` strides by a whole row
/// (32 KiB for `fc1`).
#[derive(Debug, Clone)]
struct AdfLinear {
    lin: FLinear,
    packed: Vec<f32>,
    packed2: Vec<f32>,
}

impl FLinear {
    fn new(t: &Tensors, name: &str) -> Result<Self> {
        let w = t.get(&format!("{name}.weight"))?;
        let (n_out, n_in) = w.dims2()?;
        Ok(FLinear {
            wt: w.t()?.contiguous()?.flatten_all()?.to_vec1::<f32>()?,
            b: t.get(&format!("{name}.bias"))?.to_vec1::<f32>()?,
            n_in,
            n_out,
        })
    }

    /// Add the bias to every row of `out` (`[B, out]`).
    fn add_bias(&self, out: &mut [f32]) {
        for row in out.chunks_exact_mut(self.n_out) {
            self.add_bias_from(row, 0);
        }
    }

    /// Add the bias of outputs `from..from + part.len()` to `part`, a piece of one row.
    fn add_bias_from(&self, part: &mut [f32], from: usize) {
        let b = &self.b[from..from + part.len()];
        part.iter_mut().zip(b).for_each(|(o, b)| *o += b);
    }
    /// `x [B, in]` → `x·W + b`, `[B, out]`.
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n_in) = x.dims2()?;
        if n_in != self.n_in {
            return Err(EstimatorError::Shape {
                layer: "linear layer",
                got: format!("{n_in} features"),
                expected: format!("{} features", self.n_in),
            });
        }
        let xv = x.flatten_all()?.to_vec1::<f32>()?;
        let mut out = vec![0f32; b * self.n_out];
        sgemm(&xv, &self.wt, &mut out, b, n_in, self.n_out);
        self.add_bias(&mut out);
        Ok(Tensor::from_vec(out, (b, self.n_out), x.device())?)
    }
}

impl AdfLinear {
    fn new(lin: FLinear) -> Self {
        let (n_in, n_out, wt) = (lin.n_in, lin.n_out, &lin.wt);
        let strips = n_out.div_ceil(STRIP);
        let mut packed = vec![0f32; strips * n_in * STRIP];
        for (st, dst) in packed.chunks_exact_mut(n_in * STRIP).enumerate() {
            let j0 = st * STRIP;
            let w = (n_out - j0).min(STRIP);
            for (k, row) in dst.chunks_exact_mut(STRIP).enumerate() {
                row[..w].copy_from_slice(&wt[k * n_out + j0..k * n_out + j0 + w]);
            }
        }
        AdfLinear {
            packed2: packed.iter().map(|w| flush_subnormal(w * w)).collect(),
            packed,
            lin,
        }
    }

    /// Where one image's outputs split between two tasks: after the first half of the
    /// strips (a multiple of [`STRIP`]; its weights are `packed[..at * n_in]`).
    fn one_image_split(&self) -> usize {
        let n = self.lin.n_out;
        (n.div_ceil(STRIP) / 2 * STRIP).min(n)
    }

    /// `x·W + b` against the packed strips (the same bits as [`FLinear::fwd`]: each output
    /// is the same fused multiply-add chain over the inputs), split between two tasks as
    /// [`AdfLinear::adf`] splits: read in strips, the weights stream from memory in order
    /// (in place, a column walk strides by a whole row of `wt`).
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n_in) = x.dims2()?;
        if n_in != self.lin.n_in {
            return Err(EstimatorError::Shape {
                layer: "linear layer",
                got: format!("{n_in} features"),
                expected: format!("{} features", self.lin.n_in),
            });
        }
        let xv = x.flatten_all()?.to_vec1::<f32>()?;
        let n = self.lin.n_out;
        let mut out = vec![0f32; b * n];
        let wp = &self.packed[..];
        let run = |x: &[f32], w: &[f32], o: &mut [f32]| {
            let arch = kernels::simd::arch();
            linear_rows_on(arch, x, None, w, None, n_in, o, None)
        };
        if b == 1 {
            let s = self.one_image_split();
            let (o1, o2) = out.split_at_mut(s);
            let (p1, p2) = wp.split_at(s * n_in);
            rayon::join(|| run(&xv, p1, o1), || run(&xv, p2, o2));
        } else {
            let b1 = ((b / 2).div_ceil(4) * 4).min(b);
            let (o1, o2) = out.split_at_mut(b1 * n);
            let (x1, x2) = xv.split_at(b1 * n_in);
            rayon::join(|| run(x1, wp, o1), || run(x2, wp, o2));
        }
        self.lin.add_bias(&mut out);
        Ok(Tensor::from_vec(out, (b, n), x.device())?)
    }

    /// ADF: mean `x·W + b` and variance `σ²·(W⊙W)` in one pass over the weights (the layer
    /// is memory-bound: `fc1` is 64 × 8192), the strips split between two tasks at batch 1
    /// and the images (rows) otherwise.
    fn adf(&self, g: &Gaussian) -> Result<Gaussian> {
        let (b, n_in) = g.mean.dims2()?;
        if n_in != self.lin.n_in || g.var.dims2()? != (b, n_in) {
            return Err(EstimatorError::Shape {
                layer: "linear layer",
                got: format!("{:?}/{:?}", g.mean.dims(), g.var.dims()),
                expected: format!("{} features", self.lin.n_in),
            });
        }
        let xm = g.mean.flatten_all()?.to_vec1::<f32>()?;
        let xv = g.var.flatten_all()?.to_vec1::<f32>()?;
        let n = self.lin.n_out;
        let mut om = vec![0f32; b * n];
        let mut ov = vec![0f32; b * n];
        let (wp, wp2) = (&self.packed[..], &self.packed2[..]);
        if b == 1 {
            // Halves of the strips.
            let s = self.one_image_split();
            let (m1, m2) = om.split_at_mut(s);
            let (v1, v2) = ov.split_at_mut(s);
            let (p1, p2) = wp.split_at(s * n_in);
            // One image: the layer is memory-bound, and squaring each weight as it is read
            // halves the bytes read (the packed squares are for batches, where each strip
            // serves several rows).
            rayon::join(
                || adf_linear_rows(&xm, &xv, p1, &[], n_in, m1, v1),
                || adf_linear_rows(&xm, &xv, p2, &[], n_in, m2, v2),
            );
        } else {
            // Halves of rows (multiples of the kernel's 4): each task reads the weights once
            // per 4 rows.
            let b1 = ((b / 2).div_ceil(4) * 4).min(b);
            let (m1, m2) = om.split_at_mut(b1 * n);
            let (v1, v2) = ov.split_at_mut(b1 * n);
            let (xm1, xm2) = xm.split_at(b1 * n_in);
            let (xv1, xv2) = xv.split_at(b1 * n_in);
            rayon::join(
                || adf_linear_rows(xm1, xv1, wp, wp2, n_in, m1, v1),
                || adf_linear_rows(xm2, xv2, wp, wp2, n_in, m2, v2),
            );
        }
        self.lin.add_bias(&mut om);
        let dev = g.mean.device();
        Ok(Gaussian {
            mean: Tensor::from_vec(om, (b, n), dev)?,
            var: Tensor::from_vec(ov, (b, n), dev)?,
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

/// Inference network (eval mode, BN folded).
#[derive(Debug, Clone)]
pub struct FusedNet {
    pub(crate) config: NetConfig,
    adf_cfg: AdfConfig,
    stem: FConv,
    /// `[1, C, H, W]` stem output variance for the constant input variance, or None when σ0² = 0.
    stem_var: Option<Tensor>,
    blocks: Vec<FBlock>,
    fc1: AdfLinear,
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
        let fc1 = AdfLinear::new(FLinear::new(&t, "fc1")?);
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
            Some(crate::ops::conv::infer(&self.stem.var, &ones, false)?)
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
        let mut h = self.stem.fwd_relu(x)?;
        if self.config.stem_pool {
            h = crate::pool::max_pool2x2(&h)?;
        }
        for b in &self.blocks {
            let y = b.c1.fwd_relu(&h)?;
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
    /// the head's dropout acts on. With `block_dropout` = Some((rng, n, p)), `x` is one image
    /// and the result is `n` samples with a fresh element keep mask after every residual
    /// block (the every-block placement): the stem and the first block, before the first
    /// mask, run once, and the `n` copies go on as one batch from there. One image, and the
    /// `n` copies, run channels first ([`Planes`]): each layer's mean product on one task and
    /// its variance product on the other, then the residual add and ReLU in halves; a batch
    /// of images splits by image ([`FConv::adf_relu`]). The same bits either way (tested).
    pub(crate) fn adf_hidden(
        &self,
        x: &Tensor,
        block_dropout: Option<(&mut ChaCha8Rng, usize, f64)>,
    ) -> Result<Gaussian> {
        let floor = self.adf_cfg.var_floor;
        let Some((rng, n, p)) = block_dropout else {
            if x.dim(0)? == 1 {
                return self.adf_head_hidden(&self.adf_trunk_one(x)?);
            }
            let mut g = self.adf_stem(x)?;
            for b in &self.blocks {
                g = b.adf(&g, floor)?;
            }
            return self.adf_head_hidden(&g);
        };
        let first = self.blocks[0].adf_planes(&self.adf_stem_planes(x)?, floor);
        let mut h = first.copies(n);
        let mut mask = Vec::new();
        for (i, b) in self.blocks.iter().enumerate() {
            if i > 0 {
                h = b.adf_planes(&h, floor);
            }
            if p > 0.0 {
                // Drawn in `[n, C, H, W]` order, as for the tensor of the batch.
                mask.resize(h.mean.len(), 0.0);
                fill_keep_mask(rng, p, &mut mask);
                h.drop_elements(&mask);
            }
        }
        self.adf_head_hidden(&h.to_gaussian()?)
    }

    /// ADF through the stem and the blocks of one image `x` `[1, 1, 128, 128]`, channels
    /// first ([`Planes`]): the trunk's output Gaussian `[1, C, H, W]`.
    fn adf_trunk_one(&self, x: &Tensor) -> Result<Gaussian> {
        let floor = self.adf_cfg.var_floor;
        let mut h = self.adf_stem_planes(x)?;
        for b in &self.blocks {
            h = b.adf_planes(&h, floor);
        }
        h.to_gaussian()
    }

    /// Head-only MC dropout of one image `x` `[1, 1, 128, 128]`: [`FusedNet::mc_head`] of its
    /// hidden Gaussian, the same values. `fc1` (ADF), its ReLU and the head's products
    /// ([`HeadTerms`], and the log-variance head's) run in one pass split between two
    /// tasks by hidden units: each task's half goes from the weights to its products while
    /// it is in cache, with one hand-off instead of three.
    pub(crate) fn mc_head_image(
        &self,
        x: &Tensor,
        rng: &mut ChaCha8Rng,
        p: f64,
        n: usize,
    ) -> Result<([f64; 2], [f64; 2])> {
        let f = adf::global_avg_pool(&self.adf_trunk_one(x)?)?;
        let xm = f.mean.flatten_all()?.to_vec1::<f32>()?;
        let xv = f.var.flatten_all()?.to_vec1::<f32>()?;
        let fc1 = &self.fc1;
        let (n_in, hidden) = (fc1.lin.n_in, fc1.lin.n_out);
        if xm.len() != n_in || xv.len() != n_in || self.fc2_host.hidden != hidden {
            return Err(EstimatorError::Shape {
                layer: "head",
                got: format!("{} features from the trunk", xm.len()),
                expected: format!("{n_in} (fc1)"),
            });
        }
        let floor = self.adf_cfg.var_floor as f32;
        let lv = self.logvar.as_ref();
        let (mut hm, mut hv) = (vec![0f32; hidden], vec![0f32; hidden]);
        let mut prods: [Vec<f32>; 4] = std::array::from_fn(|_| vec![0f32; hidden]);
        let mut lv_prods: [Vec<f32>; 2] =
            std::array::from_fn(|_| vec![0f32; if lv.is_some() { hidden } else { 0 }]);
        // Halves of the strips, as `AdfLinear::adf` splits one image.
        let s = fc1.one_image_split();
        let half = |r: std::ops::Range<usize>,
                    strips: &[f32],
                    m: &mut [f32],
                    v: &mut [f32],
                    out: [&mut [f32]; 4],
                    lv_out: [&mut [f32]; 2]| {
            adf_linear_rows(&xm, &xv, strips, &[], n_in, m, v);
            fc1.lin.add_bias_from(m, r.start);
            adf::relu_in_place(m, v, floor);
            let w = self.fc2_host.rows();
            kernels::simd::arch().dispatch(Products {
                w: [&w[0][r.clone()], &w[1][r.clone()]],
                hm: m,
                hv: Some(v),
                out,
            });
            if let Some(lv) = lv {
                let w = lv.rows();
                kernels::simd::arch().dispatch(Products {
                    w: [&w[0][r.clone()], &w[1][r.clone()]],
                    hm: m,
                    hv: None,
                    out: lv_out,
                });
            }
        };
        fn split(v: &mut [f32], at: usize) -> (&mut [f32], &mut [f32]) {
            let at = at.min(v.len());
            v.split_at_mut(at)
        }
        let (m1, m2) = hm.split_at_mut(s);
        let (v1, v2) = hv.split_at_mut(s);
        let [(a1, a2), (b1, b2), (c1, c2), (d1, d2)] = prods.each_mut().map(|v| split(v, s));
        let [(e1, e2), (f1, f2)] = lv_prods.each_mut().map(|v| split(v, s));
        let (p1, p2) = fc1.packed.split_at(s * n_in);
        rayon::join(
            || half(0..s, p1, m1, v1, [a1, b1, c1, d1], [e1, f1]),
            || half(s..hidden, p2, m2, v2, [a2, b2, c2, d2], [e2, f2]),
        );
        let terms = HeadTerms::from_products(prods, &self.fc2_host, self.adf_cfg.var_floor);
        let lv_terms = lv.map(|l| l.terms_from(lv_prods));
        Ok(crate::hetero::head_mc(&terms, lv_terms.as_ref(), rng, p, n))
    }

    /// Global average pool, `fc1` and ReLU of the trunk's output Gaussian `[B, C, H, W]`.
    fn adf_head_hidden(&self, g: &Gaussian) -> Result<Gaussian> {
        let f = adf::global_avg_pool(g)?;
        adf::relu(&self.fc1.adf(&f)?, self.adf_cfg.var_floor)
    }

    /// [`FusedNet::adf_stem`] of one image `x` `[1, 1, 128, 128]` as planes: the ReLU in
    /// place, in halves on the pool (with the stem's max-pool, through the tensors).
    fn adf_stem_planes(&self, x: &Tensor) -> Result<Planes> {
        if self.config.stem_pool {
            return Planes::one(&self.adf_stem(x)?);
        }
        let mut planes = Planes::one(&self.stem_pre_relu(x)?)?;
        planes.add_relu(None, self.adf_cfg.var_floor);
        Ok(planes)
    }

    /// ADF through the stem (conv, ReLU, max-pool if any): the input variance is σ0².
    fn adf_stem(&self, x: &Tensor) -> Result<Gaussian> {
        let mut g = adf::relu(&self.stem_pre_relu(x)?, self.adf_cfg.var_floor)?;
        if self.config.stem_pool {
            g = adf::max_pool2x2(&g)?;
        }
        Ok(g)
    }

    /// The stem convolution's output Gaussian before its ReLU: the mean, and the variance
    /// that the input variance σ0² gives (zeros without one).
    fn stem_pre_relu(&self, x: &Tensor) -> Result<Gaussian> {
        let mean = self.stem.fwd(x)?;
        let var = match &self.stem_var {
            Some(v) => v.broadcast_as(mean.shape())?.contiguous()?,
            None => mean.zeros_like()?,
        };
        Ok(Gaussian { mean, var })
    }

    /// The mask-independent `fc2` terms of one image's hidden Gaussian (`hm`, `hv`, length
    /// `hidden`), for head sampling.
    pub(crate) fn head_terms(&self, hm: &[f32], hv: &[f32]) -> HeadTerms {
        HeadTerms::new(&self.fc2_host, hm, hv, self.adf_cfg.var_floor)
    }
}

/// A batch of elementwise Gaussians on the host, laid out channels first: mean and
/// variance `[C, B, H, W]`. The MC samples of one image run through the trunk in this
/// layout, so each convolution is one product over all the samples' columns
/// ([`InferConv::forward_channels_first_into`]) and writes its output as it stands.
#[derive(Debug, Clone)]
pub(crate) struct Planes {
    mean: Vec<f32>,
    var: Vec<f32>,
    c: usize,
    b: usize,
    h: usize,
    w: usize,
}

impl Planes {
    /// A one-image Gaussian `[1, C, H, W]` (which is `[C, 1, H, W]`: the planes as they
    /// lie).
    fn one(g: &Gaussian) -> Result<Planes> {
        let (one, c, h, w) = g.mean.dims4()?;
        if one != 1 || g.var.dims4()? != (1, c, h, w) {
            return Err(candle_core::Error::Msg(format!(
                "adf: {:?} / {:?} is not one image's Gaussian",
                g.mean.dims(),
                g.var.dims()
            ))
            .into());
        }
        Ok(Planes {
            mean: g.mean.flatten_all()?.to_vec1::<f32>()?,
            var: g.var.flatten_all()?.to_vec1::<f32>()?,
            c,
            b: 1,
            h,
            w,
        })
    }

    /// `n` copies of one image's planes (`self.b` = 1), each plane repeated in place.
    fn copies(&self, n: usize) -> Planes {
        debug_assert_eq!(self.b, 1);
        let plane = self.h * self.w;
        let rep = |src: &[f32]| {
            let mut out = Vec::with_capacity(n * src.len());
            for p in src.chunks_exact(plane.max(1)) {
                for _ in 0..n {
                    out.extend_from_slice(p);
                }
            }
            out
        };
        Planes {
            mean: rep(&self.mean),
            var: rep(&self.var),
            b: n,
            ..*self
        }
    }

    /// As a `[B, C, H, W]` Gaussian.
    fn to_gaussian(&self) -> Result<Gaussian> {
        let (c, b, plane) = (self.c, self.b, self.h * self.w);
        // `to_channels_first` with the two counts swapped: `[C, B, P]` → `[B, C, P]`.
        let t = |v: &[f32]| -> Result<Tensor> {
            let bchw = kernels::layout::to_channels_first(v, c, b, plane);
            Ok(Tensor::from_vec(
                bchw,
                (b, c, self.h, self.w),
                &Device::Cpu,
            )?)
        };
        Ok(Gaussian {
            mean: t(&self.mean)?,
            var: t(&self.var)?,
        })
    }

    /// `relu(self + residual)` in place, the residual optional, in two halves on the pool
    /// when there is enough to share.
    fn add_relu(&mut self, residual: Option<&Planes>, floor: f64) {
        use rayon::prelude::*;
        let n = self.mean.len();
        if let Some(r) = residual {
            assert_eq!(
                (r.c, r.b, r.h, r.w),
                (self.c, self.b, self.h, self.w),
                "adf: residual shape"
            );
        }
        // Halves (in whole vectors) when there is enough to share.
        let chunk = if n >= 4096 {
            n.div_ceil(16) * 8
        } else {
            n.max(1)
        };
        let zero: &[f32] = &[];
        let (rm, rv) = residual.map_or((zero, zero), |r| (&r.mean[..], &r.var[..]));
        self.mean
            .par_chunks_mut(chunk)
            .zip(self.var.par_chunks_mut(chunk))
            .enumerate()
            .for_each(|(i, (m, v))| {
                if residual.is_some() {
                    let r = i * chunk..i * chunk + m.len();
                    m.iter_mut().zip(&rm[r.clone()]).for_each(|(a, b)| *a += b);
                    v.iter_mut().zip(&rv[r]).for_each(|(a, b)| *a += b);
                }
                adf::relu_in_place(m, v, floor as f32);
            });
    }

    /// Each plane's mean and variance, with its index in `[B, C]` order.
    fn planes_mut(&mut self) -> impl Iterator<Item = (usize, (&mut [f32], &mut [f32]))> {
        let (c, b, plane) = (self.c, self.b, self.h * self.w);
        self.mean
            .chunks_exact_mut(plane)
            .zip(self.var.chunks_exact_mut(plane))
            .enumerate()
            .map(move |(j, p)| ((j % b) * c + j / b, p))
    }

    /// Dropout with an element keep mask `m` in `[B, C, H, W]` order: mean `m·μ`, variance
    /// `m²·σ²` (the values of [`adf::dropout`]).
    fn drop_elements(&mut self, m: &[f32]) {
        let plane = self.h * self.w;
        for (i, (mean, var)) in self.planes_mut() {
            let mask = &m[i * plane..][..plane];
            for ((mu, v), &k) in mean.iter_mut().zip(var.iter_mut()).zip(mask) {
                *mu *= k;
                *v *= k * k;
            }
        }
    }

    /// Dropout with a channel keep mask `m` in `[B, C]` order.
    fn drop_channels(&mut self, m: &[f32]) {
        for (i, (mean, var)) in self.planes_mut() {
            let k = m[i];
            mean.iter_mut().for_each(|mu| *mu *= k);
            var.iter_mut().for_each(|v| *v *= k * k);
        }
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
        let (mut mask, mut h) = (Vec::new(), self.adf_stem_planes(x)?.copies(n));
        // A channel mask drawn in `[n, C]` order, as for the tensor of the batch.
        let mut drop = |h: &mut Planes| {
            mask.resize(h.b * h.c, 0.0);
            fill_keep_mask(rng, p, &mut mask);
            h.drop_channels(&mask);
        };
        drop(&mut h);
        for b in &self.blocks {
            let mut y = b.c1.adf_relu_planes(&h, None, floor);
            drop(&mut y);
            let s = b.down.as_ref().map(|d| d.adf_planes(&h));
            h =
                b.c2.adf_relu_planes(&y, Some(s.as_ref().unwrap_or(&h)), floor);
            drop(&mut h);
        }
        self.adf_head_hidden(&h.to_gaussian()?)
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
    /// batch from the first mask on; `Framework`: see [`FusedNet::adf_hidden_framework`]), as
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
            self.adf_hidden(x, Some((&mut *rng, n, p)))?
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
mod tests;
