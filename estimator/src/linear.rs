//! The training network's fully-connected layers, `y = x·Wᵀ + b`, on this crate's own
//! matrix product (`kernels::sgemm`) forward and backward, instead of candle's
//! `matmul`. candle's product (the `gemm` crate) picks its kernel and its order of
//! summation by the CPU it runs on, so the same seed trained different bits on an AVX2 and
//! an AVX-512 machine; every output of `sgemm` is one fused multiply-add chain in order on
//! every instruction set ([`crate::simd`]).

use crate::ops::contiguous_f32;
use crate::ops::conv::matmul_no_bwd;
use candle_core::{CpuStorage, Layout, Result, Shape, Tensor};
use candle_nn::VarBuilder;
use kernels::sgemm;

/// A linear layer `in → out`: `weight [out, in]`, `bias [out]` (PyTorch's layout and
/// names).
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    /// The layer's variables `weight` and `bias` under `vb`, initialised as candle-nn's
    /// (and PyTorch's) linear layers: uniform ±1/√in.
    pub fn new(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        let bound = 1.0 / (in_dim as f64).sqrt();
        let init = candle_nn::Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let weight = vb.get_with_hints((out_dim, in_dim), "weight", init)?;
        let bias = vb.get_with_hints(out_dim, "bias", init)?;
        Ok(Linear {
            weight,
            bias: Some(bias),
        })
    }

    /// `x [B, in] → [B, out]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = linear(x, &self.weight)?;
        match &self.bias {
            Some(b) => y.broadcast_add(b),
            None => Ok(y),
        }
    }

    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }
}

/// `x [M, K] · wᵀ` for `w [N, K]` → `[M, N]`, with gradients to both.
pub(crate) fn linear(x: &Tensor, w: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op2(&w.contiguous()?, LinearOp)
}

/// (x, w) → x·wᵀ; backward dx = dy·w, dw = dyᵀ·x.
struct LinearOp;

impl candle_core::CustomOp2 for LinearOp {
    fn name(&self) -> &'static str {
        "tactile-linear"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (m, k) = l1.shape().dims2()?;
        let (n, k2) = l2.shape().dims2()?;
        if k != k2 {
            candle_core::bail!("linear: input [{m}, {k}] does not fit weight [{n}, {k2}]");
        }
        let x = contiguous_f32(s1, l1, "linear: input")?;
        let w = contiguous_f32(s2, l2, "linear: weight")?;
        // (x·wᵀ)ᵀ = w·xᵀ: the batch's few rows are transposed, not the weight (16 MiB for
        // the paper head's fc1), and each output is the same multiply-add chain over k.
        let xt = kernels::layout::transpose(x, m, k);
        let mut out_t = vec![0f32; n * m];
        sgemm(w, &xt, &mut out_t, n, k, m);
        let out = kernels::layout::transpose(&out_t, n, m);
        Ok((CpuStorage::F32(out), Shape::from((m, n))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let dx = if x.track_op() {
            Some(matmul_no_bwd(grad, w)?)
        } else {
            None
        };
        let dw = matmul_no_bwd(&crate::ops::conv::transposed(grad)?, x)?;
        Ok((dx, Some(dw)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    type R = std::result::Result<(), Box<dyn std::error::Error>>;

    fn randn(shape: (usize, usize), seed: u64) -> Result<Tensor> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let v: Vec<f32> = (0..shape.0 * shape.1)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu)
    }

    fn max_rel(a: &Tensor, b: &Tensor) -> Result<f32> {
        let d = (a - b)?.abs()?.max_all()?.to_scalar::<f32>()?;
        let s = b.abs()?.max_all()?.to_scalar::<f32>()?.max(1e-6);
        Ok(d / s)
    }

    #[test]
    fn linear_matches_candle_forward_and_gradients() -> R {
        // The head's shapes (long K, two outputs) and odd ones that leave every tail.
        for (i, &(m, k, n)) in [(32, 64, 300), (7, 513, 2), (1, 37, 19), (33, 2, 65)]
            .iter()
            .enumerate()
        {
            let x = Var::from_tensor(&randn((m, k), i as u64)?)?;
            let w = Var::from_tensor(&randn((n, k), 100 + i as u64)?)?;
            let b = Var::from_tensor(&randn((1, n), 200 + i as u64)?.squeeze(0)?)?;
            let layer = Linear {
                weight: w.as_tensor().clone(),
                bias: Some(b.as_tensor().clone()),
            };
            let dy = randn((m, n), 300 + i as u64)?;
            let ours = layer.forward(x.as_tensor())?;
            let theirs = x
                .as_tensor()
                .matmul(&w.as_tensor().t()?)?
                .broadcast_add(b.as_tensor())?;
            assert!(max_rel(&ours, &theirs)? < 1e-5, "forward {m}x{k}x{n}");
            let g_ours = (&ours * &dy)?.sum_all()?.backward()?;
            let g_theirs = (&theirs * &dy)?.sum_all()?.backward()?;
            for v in [&x, &w, &b] {
                let (a, c) = (g_ours.get(v).unwrap(), g_theirs.get(v).unwrap());
                assert!(max_rel(a, c)? < 1e-5, "gradient {m}x{k}x{n}");
            }
        }
        Ok(())
    }

    #[test]
    fn no_input_gradient_for_an_input_that_needs_none() -> R {
        let x = randn((4, 8), 1)?;
        let w = Var::from_tensor(&randn((3, 8), 2)?)?;
        let g = linear(&x, w.as_tensor())?.sum_all()?.backward()?;
        assert!(g.get(&x).is_none() && g.get(w.as_tensor()).is_some());
        Ok(())
    }

    #[test]
    fn a_weight_that_does_not_fit_is_an_error() -> R {
        let e = linear(&randn((4, 8), 1)?, &randn((3, 7), 2)?).unwrap_err();
        assert!(e.to_string().contains("does not fit"), "{e}");
        Ok(())
    }
}
