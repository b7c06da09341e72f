//! The heteroscedastic head: a second output layer `fc2_logvar` (hidden → 2, beside `fc2`)
//! predicts the log-variance s of each normalised label, so σ² = exp(clamp(s)) follows the
//! data's own ambiguity (unlabelled shear, press depth, the ends of the pose ranges).
//!
//! Training ([`beta_nll_loss`], Seitzer et al. 2022): per output,
//! `sg(σ²)^β · (½ ln σ² + (y − μ)² / (2σ²))`, sg = stop-gradient, summed over the two
//! outputs and averaged over the batch. β = 0 is the plain Gaussian NLL, whose gradient for the mean is divided by
//! σ², so hard samples are ignored and the mean fit degrades; β = 1 gives the mean the MSE's
//! gradient; β = ½ (the default) is between.
//!
//! Inference, combinable with MC dropout on the head's hidden layer: each sample s (keep mask
//! z, scale 1/(1 − p)) gives a mean μₛ and ADF variance vₛ from `fc2` and a data variance
//! σ²ₛ = exp(clamp(b + scale·Σ zᵢ wᵢ μᵢ)) from `fc2_logvar` (its mean log-variance; the ADF
//! variance of s itself is not propagated). Total variance = mean over samples of
//! (vₛ + σ²ₛ) + variance of the μₛ. With n = 1 and p = 0 it is the head alone.

use crate::adf::{combine_mc, flush_subnormal};
use crate::config::{NetConfig, LOG_VAR_RANGE};
use crate::error::{EstimatorError, Result};
use crate::head::{masked_sums, sample_uniforms, HeadTerms};
use crate::net::KeepRule;
use candle_core::Tensor;
use rand::RngCore;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::collections::HashMap;
use std::path::Path;

/// β-NLL loss over normalised means `mean`, unclamped log-variances `log_var` and targets
/// `y` (all `[B, 2]`), summed over the two outputs and averaged over the batch; a scalar.
pub fn beta_nll_loss(mean: &Tensor, log_var: &Tensor, y: &Tensor, beta: f64) -> Result<Tensor> {
    let s = log_var.clamp(LOG_VAR_RANGE.0 as f32, LOG_VAR_RANGE.1 as f32)?;
    let inv_var = s.neg()?.exp()?;
    let sq = (mean - y)?.sqr()?;
    let nll = ((&s * 0.5)? + (sq.mul(&inv_var)? * 0.5)?)?;
    // Summed over the two outputs, averaged over the batch: with β = 1 the mean's gradient
    // is then exactly the MSE's (`mean_all` of the squared errors over both outputs).
    let per_output = if beta == 0.0 {
        nll
    } else {
        nll.mul(&(s.detach() * beta)?.exp()?)?
    };
    Ok((per_output.mean_all()? * 2.0)?)
}

/// σ² = exp(clamp(s)) for a log-variance s (normalised units).
pub fn variance_of(log_var: f64) -> f64 {
    log_var.clamp(LOG_VAR_RANGE.0, LOG_VAR_RANGE.1).exp()
}

/// The log-variance layer as plain arrays.
#[derive(Debug, Clone)]
pub(crate) struct LogVarHead {
    /// `[2][hidden]` row-major.
    w: Vec<f32>,
    b: [f32; 2],
    hidden: usize,
}

impl LogVarHead {
    /// `fc2_logvar.{weight,bias}` from a checkpoint when the config has the head, else None.
    pub(crate) fn load(
        config: &NetConfig,
        map: &HashMap<String, Tensor>,
        path: &Path,
    ) -> Result<Option<Self>> {
        if !config.log_var {
            return Ok(None);
        }
        let get = |name: &str| {
            map.get(name).ok_or_else(|| EstimatorError::Checkpoint {
                path: path.to_path_buf(),
                message: format!("tensor '{name}' is missing"),
            })
        };
        let w = get("fc2_logvar.weight")?;
        let (o, hidden) = w.dims2()?;
        if o != 2 || hidden != config.hidden {
            return Err(EstimatorError::Checkpoint {
                path: path.to_path_buf(),
                message: format!(
                    "fc2_logvar.weight is {o}×{hidden}, expected 2×{}",
                    config.hidden
                ),
            });
        }
        let b = get("fc2_logvar.bias")?.to_vec1::<f32>()?;
        Ok(Some(LogVarHead {
            // Subnormal weights (the trained head has thousands) make every product with
            // them a slow assist; their share of a log-variance is below 1e-37.
            w: w.flatten_all()?
                .to_vec1::<f32>()?
                .into_iter()
                .map(flush_subnormal)
                .collect(),
            b: [b[0], b[1]],
            hidden,
        }))
    }

    /// The mask-independent products `wₖᵢ μᵢ` for one image's hidden means `hm`.
    pub(crate) fn terms(&self, hm: &[f32]) -> LogVarTerms {
        let h = self.hidden;
        let [mut a0, mut a1] = std::array::from_fn(|_| vec![0f32; h]);
        kernels::simd::arch().dispatch(crate::head::Products {
            w: self.rows(),
            hm: &hm[..h],
            hv: None,
            out: [&mut a0, &mut a1],
        });
        self.terms_from([a0, a1])
    }

    /// The two weight rows, each `hidden` long.
    pub(crate) fn rows(&self) -> [&[f32]; 2] {
        let (w0, w1) = self.w[..2 * self.hidden].split_at(self.hidden);
        [w0, w1]
    }

    /// From the products `[w₀μ, w₁μ]` (as [`crate::head::Products`] makes them).
    pub(crate) fn terms_from(&self, a: [Vec<f32>; 2]) -> LogVarTerms {
        LogVarTerms { a, b: self.b }
    }
}

/// One image's `fc2_logvar` products, for the full head or a masked sample.
#[derive(Debug, Clone)]
pub(crate) struct LogVarTerms {
    a: [Vec<f32>; 2],
    b: [f32; 2],
}

impl LogVarTerms {
    /// Data variance (normalised) without dropout.
    pub(crate) fn full(&self) -> [f64; 2] {
        let s = |k: usize| self.b[k] as f64 + self.a[k].iter().map(|&v| v as f64).sum::<f64>();
        [variance_of(s(0)), variance_of(s(1))]
    }

    /// The two product vectors `[a₀, a₁]`, for [`crate::head::masked_sums`].
    pub(crate) fn slices(&self) -> [&[f32]; 2] {
        [&self.a[0], &self.a[1]]
    }

    /// Data variance of a sample from its masked sums `[Σ zᵢa₀ᵢ, Σ zᵢa₁ᵢ]` (the same mask
    /// as the `fc2` sample, so both layers see one mask) and the keep scale.
    pub(crate) fn sample_output(&self, sums: [f32; 2], scale: f32) -> [f64; 2] {
        let s = |k: usize| self.b[k] as f64 + scale as f64 * sums[k] as f64;
        [variance_of(s(0)), variance_of(s(1))]
    }
}

/// `n` head-dropout samples at rate `p` of one image (each from a stream seeded by one draw
/// of `rng`, on the rayon pool), with the data variance of the log-variance layer added to
/// each sample's variance when `lv` is given; combined as in [`combine_mc`].
pub(crate) fn head_mc(
    terms: &HeadTerms,
    lv: Option<&LogVarTerms>,
    rng: &mut ChaCha8Rng,
    p: f64,
    n: usize,
) -> ([f64; 2], [f64; 2]) {
    let Some(lv) = lv else {
        return terms.mc(rng, p, n);
    };
    let rule = KeepRule::new(p);
    let seeds: Vec<u64> = (0..n).map(|_| rng.next_u64()).collect();
    let h = terms.hidden();
    let (means, vars): (Vec<[f64; 2]>, Vec<[f64; 2]>) = seeds
        .par_iter()
        .map_init(
            || vec![0u16; h],
            |bits, &seed| {
                sample_uniforms(seed, bits);
                // One pass over the mask for both layers' sums.
                let [a0, a1, c0, c1] = terms.slices();
                let [l0, l1] = lv.slices();
                let s = masked_sums([a0, a1, c0, c1, l0, l1], bits, rule);
                let (m, v) = terms.output([s[0], s[1], s[2], s[3]], rule.scale);
                let d = lv.sample_output([s[4], s[5]], rule.scale);
                (m, [v[0] + d[0], v[1] + d[1]])
            },
        )
        .unzip();
    combine_mc(&means, &vars)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{AdfConfig, DropoutPlacement, McConfig};
    use crate::data::{write_synthetic, Dataset};
    use crate::fused::{images_to_tensor, FusedNet};
    use crate::model::Model;
    use crate::net::init_network;
    use crate::train::{train, TrainConfig};
    use candle_core::{Device, Var};
    use rand::{Rng, SeedableRng};

    type R = std::result::Result<(), Box<dyn std::error::Error>>;

    /// The shared tiny test network with the log-variance head.
    pub(crate) fn tiny_hetero() -> NetConfig {
        NetConfig {
            log_var: true,
            ..crate::test_util::tiny_net()
        }
    }

    fn image(seed: u64) -> Vec<u8> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..crate::IMAGE_SIZE * crate::IMAGE_SIZE)
            .map(|_| if rng.random_bool(0.3) { 255 } else { 0 })
            .collect()
    }

    #[test]
    fn beta_nll_matches_closed_form_and_stops_the_gradient() -> R {
        let dev = Device::Cpu;
        let (mu, s, y) = ([0.3f32, -0.2], [-1.0f32, 0.5], [0.1f32, 0.4]);
        let mv = Var::from_vec(mu.to_vec(), (1, 2), &dev)?;
        // The second log-variance lies above the clamp's upper end… after shifting it.
        let sv = Var::from_vec(vec![s[0], LOG_VAR_RANGE.1 as f32 + 1.0], (1, 2), &dev)?;
        let yt = Tensor::from_vec(y.to_vec(), (1, 2), &dev)?;
        let beta = 0.5;
        let loss = beta_nll_loss(mv.as_tensor(), sv.as_tensor(), &yt, beta)?;
        let s_eff = [s[0] as f64, LOG_VAR_RANGE.1];
        let mut want = 0.0;
        for j in 0..2 {
            let v = s_eff[j].exp();
            let e2 = (mu[j] as f64 - y[j] as f64).powi(2);
            want += v.powf(beta) * (0.5 * s_eff[j] + e2 / (2.0 * v));
        }
        let got = loss.to_scalar::<f32>()? as f64;
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        let g = loss.backward()?;
        let gm = g.get(mv.as_tensor()).ok_or("no grad μ")?.to_vec2::<f32>()?;
        let gs = g.get(sv.as_tensor()).ok_or("no grad s")?.to_vec2::<f32>()?;
        for j in 0..2 {
            let v = s_eff[j].exp();
            let w = v.powf(beta);
            let e = mu[j] as f64 - y[j] as f64;
            // ∂/∂μ: w·e/σ²; ∂/∂s: w·(½ − e²/(2σ²)) — the weight's own dependence on s is
            // stopped. Zero beyond the clamp.
            assert!((gm[0][j] as f64 - w * e / v).abs() < 1e-5);
            let want_s = if j == 0 {
                w * (0.5 - e * e / (2.0 * v))
            } else {
                0.0
            };
            assert!(
                (gs[0][j] as f64 - want_s).abs() < 1e-5,
                "{} vs {want_s}",
                gs[0][j]
            );
        }
        Ok(())
    }

    /// With β = 1 and the detached head, the trunk and the mean head get exactly the MSE's
    /// gradients (the mean stays as accurate as with the MSE).
    #[test]
    fn beta_one_detached_gives_the_mse_gradients() -> R {
        let cfg = tiny_hetero();
        let (varmap, net) = init_network(&cfg, 8)?;
        let imgs = [image(11), image(12), image(13)];
        let px: Vec<&[u8]> = imgs.iter().map(|v| v.as_slice()).collect();
        let x = images_to_tensor(&px)?;
        let y = Tensor::from_vec(
            vec![0.1f32, -0.3, 0.5, 0.2, -0.7, 0.0],
            (3, 2),
            &Device::Cpu,
        )?;
        let (m, lv) = net.forward_heads(&x, false, None, true)?;
        let g_nll = beta_nll_loss(&m, &lv.ok_or("no head")?, &y, 1.0)?.backward()?;
        let (m, _) = net.forward_heads(&x, false, None, true)?;
        let g_mse = (m - &y)?.sqr()?.mean_all()?.backward()?;
        let data = varmap.data().lock().map_err(|_| "lock")?;
        for name in [
            "fc2.weight",
            "fc1.weight",
            "stem.conv.weight",
            "stage2.block1.conv1.weight",
        ] {
            let v = data[name].as_tensor();
            let a = g_nll
                .get(v)
                .ok_or("no grad")?
                .flatten_all()?
                .to_vec1::<f32>()?;
            let b = g_mse
                .get(v)
                .ok_or("no grad")?
                .flatten_all()?
                .to_vec1::<f32>()?;
            let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
            for (p, q) in a.iter().zip(&b) {
                assert!((p - q).abs() <= 1e-4 * scale, "{name}: {p} vs {q}");
            }
        }
        // The log-variance layer learns; nothing else sees its loss.
        assert!(g_nll.get(data["fc2_logvar.weight"].as_tensor()).is_some());
        Ok(())
    }

    #[test]
    fn inference_variance_is_the_training_networks_head() -> R {
        let cfg = tiny_hetero();
        let (varmap, net) = init_network(&cfg, 3)?;
        let adf0 = AdfConfig {
            input_var: 0.0,
            var_floor: 0.0,
        };
        let fused = FusedNet::from_varmap(&cfg, adf0, &varmap)?;
        let imgs = [image(1), image(2)];
        let px: Vec<&[u8]> = imgs.iter().map(|v| v.as_slice()).collect();
        let x = images_to_tensor(&px)?;
        let (m, lv) = net.forward_heads(&x, false, None, false)?;
        let (m, lv) = (m.to_vec2::<f32>()?, lv.ok_or("no head")?.to_vec2::<f32>()?);
        let (am, av) = fused.adf_forward(&x)?;
        for b in 0..2 {
            for j in 0..2 {
                assert!((am[b][j] - m[b][j] as f64).abs() < 1e-4);
                // No input noise: the variance is the head's σ² alone.
                let want = variance_of(lv[b][j] as f64);
                assert!(
                    (av[b][j] - want).abs() < 1e-4 * want,
                    "{} vs {want}",
                    av[b][j]
                );
            }
        }
        Ok(())
    }

    #[test]
    fn head_mc_with_log_var_matches_a_hand_computation() -> R {
        let cfg = tiny_hetero();
        let (varmap, _) = init_network(&cfg, 4)?;
        let fused = FusedNet::from_varmap(&cfg, AdfConfig::default(), &varmap)?;
        let img = image(5);
        let g = fused.adf_hidden(&images_to_tensor(&[img.as_slice()])?, None)?;
        let hm = g.mean.flatten_all()?.to_vec1::<f32>()?;
        let hv = g.var.flatten_all()?.to_vec1::<f32>()?;
        let (p, n) = (0.3, 6);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut rng_ref = rng.clone();
        let (mean, var) = fused.mc_head(&hm, &hv, &mut rng, p, n);
        // By hand in f64 from the checkpoint tensors and the same per-sample uniforms.
        let w = crate::net::weights_map(&varmap)?;
        let w2 = w["fc2.weight"].to_vec2::<f32>()?;
        let b2 = w["fc2.bias"].to_vec1::<f32>()?;
        let wl = w["fc2_logvar.weight"].to_vec2::<f32>()?;
        let bl = w["fc2_logvar.bias"].to_vec1::<f32>()?;
        let rule = KeepRule::new(p);
        let mut means = vec![];
        let mut vars = vec![];
        let mut bits = vec![0u16; cfg.hidden];
        for _ in 0..n {
            sample_uniforms(rng_ref.next_u64(), &mut bits);
            let mut m = [0.0; 2];
            let mut v = [0.0; 2];
            for k in 0..2 {
                let (mut a, mut c, mut l) = (0.0, 0.0, 0.0);
                for i in 0..cfg.hidden {
                    if rule.keeps(bits[i]) {
                        let sc = rule.scale as f64;
                        a += sc * w2[k][i] as f64 * hm[i] as f64;
                        c += sc * sc * (w2[k][i] as f64).powi(2) * hv[i] as f64;
                        l += sc * wl[k][i] as f64 * hm[i] as f64;
                    }
                }
                m[k] = b2[k] as f64 + a;
                v[k] = c.max(AdfConfig::default().var_floor) + variance_of(bl[k] as f64 + l);
            }
            means.push(m);
            vars.push(v);
        }
        let (wm, wv) = combine_mc(&means, &vars);
        for k in 0..2 {
            assert!((mean[k] - wm[k]).abs() < 1e-5, "{} vs {}", mean[k], wm[k]);
            assert!(
                (var[k] - wv[k]).abs() < 1e-5 * wv[k],
                "{} vs {}",
                var[k],
                wv[k]
            );
        }
        Ok(())
    }

    #[test]
    fn hetero_training_learns_a_varying_sigma_and_loads_back() -> R {
        let dir = tempfile::tempdir()?;
        write_synthetic(dir.path(), 48, 21)?;
        let ds = Dataset::load(dir.path())?;
        let out = tempfile::tempdir()?;
        let cfg = TrainConfig {
            net: NetConfig {
                width: 4,
                stem_kernel: 7,
                hidden: 32,
                stem_pool: false,
                ..tiny_hetero()
            },
            epochs: 2,
            batch_size: 8,
            lr: 0.003,
            seed: 6,
            val_fraction: 0.2,
            ..Default::default()
        };
        let rep = train(&ds, &cfg, out.path(), false, |_| {})?;
        assert!(rep
            .log
            .iter()
            .all(|r| r.val_nll.is_some_and(f64::is_finite)));
        let csv = std::fs::read_to_string(out.path().join("train_log.csv"))?;
        assert!(csv
            .lines()
            .next()
            .is_some_and(|h| h.ends_with(",val_nll,lr")));
        let model = Model::load(out.path())?;
        assert!(model.info().net.log_var);
        let px: Vec<&[u8]> = ds.samples.iter().map(|s| s.pixels.as_slice()).collect();
        let one = McConfig::new(1, 0.0, DropoutPlacement::HeadOnly)?;
        let preds = model.uncertain(one, 0).predict_pixels(&px)?;
        let vx: Vec<f64> = preds.iter().map(|p| p.var_x_mm2).collect();
        let (lo, hi) = vx
            .iter()
            .fold((f64::MAX, 0f64), |(a, b), &v| (a.min(v), b.max(v)));
        assert!(lo > 0.0 && hi > 1.01 * lo, "σ² range {lo}..{hi}");
        // Recalibration scales every variance.
        let scaled = model
            .uncertain(one, 0)
            .with_var_scale([2.0, 0.5])
            .predict_pixels(&px[..3])?;
        for (a, b) in scaled.iter().zip(&preds) {
            assert!((a.var_x_mm2 - 2.0 * b.var_x_mm2).abs() < 1e-9 * b.var_x_mm2);
            assert!((a.var_yaw_deg2 - 0.5 * b.var_yaw_deg2).abs() < 1e-9 * b.var_yaw_deg2);
            assert_eq!(a.x_mm, b.x_mm);
        }
        // Same seed, same bytes.
        let again = tempfile::tempdir()?;
        train(&ds, &cfg, again.path(), false, |_| {})?;
        let a = std::fs::read(out.path().join("model.safetensors"))?;
        let b = std::fs::read(again.path().join("model.safetensors"))?;
        assert!(a == b, "hetero training is not deterministic");
        Ok(())
    }

    #[test]
    fn old_configs_load_without_the_head() -> R {
        let old = r#"{"width":8,"stem_kernel":7,"stem_stride":4,"stem_pool":false,
            "hidden":8192,"p_tr":0.1,"train_dropout":"every_block"}"#;
        let c: NetConfig = serde_json::from_str(old)?;
        assert!(!c.log_var);
        assert_eq!(c.train_dropout, DropoutPlacement::EveryBlock);
        let fw: DropoutPlacement = "framework".parse()?;
        assert_eq!(fw.to_string(), "framework");
        Ok(())
    }
}
