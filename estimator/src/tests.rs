//! Unit tests of the ADF rules, the fused network, the MC combination, training and the
//! error paths. Monte Carlo references use seeded ChaCha8 streams; tolerances are stated
//! per test (a few standard errors of the sampling estimate).

use crate::adf::{self, combine_mc, Gaussian};
use crate::config::*;
use crate::data::{write_synthetic, Dataset, Split};
use crate::fused::{images_to_tensor, FusedNet};
use crate::head::sample_uniforms;
use crate::model::Model;
use crate::net::init_network;
use crate::net::KeepRule;
use crate::train::{evaluate_loss, train, TrainConfig};
use candle_core::{Device, Tensor};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

type R = std::result::Result<(), Box<dyn std::error::Error>>;

fn randn(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let z: f64 = StandardNormal.sample(rng);
            (scale * z) as f32
        })
        .collect()
}

/// Draw `draws` samples of x ~ N(m, v) element-wise, apply `f`, return sample mean and
/// variance per output element.
fn monte_carlo(
    m: &[f32],
    v: &[f32],
    draws: usize,
    rng: &mut ChaCha8Rng,
    mut f: impl FnMut(&[f32]) -> Vec<f32>,
) -> (Vec<f64>, Vec<f64>) {
    let mut s1: Vec<f64> = Vec::new();
    let mut s2: Vec<f64> = Vec::new();
    let mut x = vec![0f32; m.len()];
    for _ in 0..draws {
        for i in 0..m.len() {
            let z: f64 = StandardNormal.sample(rng);
            x[i] = m[i] + (v[i] as f64).sqrt() as f32 * z as f32;
        }
        let y = f(&x);
        if s1.is_empty() {
            s1 = vec![0.0; y.len()];
            s2 = vec![0.0; y.len()];
        }
        for (j, yj) in y.iter().enumerate() {
            s1[j] += *yj as f64;
            s2[j] += (*yj as f64).powi(2);
        }
    }
    let n = draws as f64;
    let mean: Vec<f64> = s1.iter().map(|s| s / n).collect();
    let var = s2
        .iter()
        .zip(&mean)
        .map(|(s, mu)| s / n - mu * mu)
        .collect();
    (mean, var)
}

fn close(a: f64, b: f64, abs: f64, rel: f64) -> bool {
    (a - b).abs() <= abs + rel * b.abs()
}

#[test]
fn adf_linear_matches_monte_carlo() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (din, dout) = (20, 5);
    let m = randn(&mut rng, din, 1.0);
    let v: Vec<f32> = (0..din).map(|_| rng.random_range(0.05..0.5)).collect();
    let w = randn(&mut rng, dout * din, 0.3);
    let b = randn(&mut rng, dout, 0.1);
    let wt = Tensor::from_vec(w.clone(), (dout, din), &Device::Cpu)?;
    let bt = Tensor::from_vec(b.clone(), dout, &Device::Cpu)?;
    let g = Gaussian {
        mean: Tensor::from_vec(m.clone(), (1, din), &Device::Cpu)?,
        var: Tensor::from_vec(v.clone(), (1, din), &Device::Cpu)?,
    };
    let out = adf::linear(&g, &wt, &wt.sqr()?, Some(&bt))?;
    let am = out.mean.flatten_all()?.to_vec1::<f32>()?;
    let av = out.var.flatten_all()?.to_vec1::<f32>()?;
    let (mm, mv) = monte_carlo(&m, &v, 40_000, &mut rng, |x| {
        (0..dout)
            .map(|o| b[o] + (0..din).map(|i| w[o * din + i] * x[i]).sum::<f32>())
            .collect()
    });
    for o in 0..dout {
        // Linear maps are exact: only sampling error (SE of mean ≈ σ/200, of var ≈ 0.7 %·var).
        assert!(
            close(am[o] as f64, mm[o], 0.02, 0.0),
            "mean {o}: {} vs {}",
            am[o],
            mm[o]
        );
        assert!(
            close(av[o] as f64, mv[o], 0.0, 0.05),
            "var {o}: {} vs {}",
            av[o],
            mv[o]
        );
    }
    Ok(())
}

#[test]
fn adf_conv_matches_monte_carlo() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let (c, h, co, k) = (2, 5, 3, 3);
    let n = c * h * h;
    let m = randn(&mut rng, n, 1.0);
    let v: Vec<f32> = (0..n).map(|_| rng.random_range(0.05..0.5)).collect();
    let w = Tensor::from_vec(
        randn(&mut rng, co * c * k * k, 0.3),
        (co, c, k, k),
        &Device::Cpu,
    )?;
    let b = Tensor::from_vec(randn(&mut rng, co, 0.1), co, &Device::Cpu)?;
    let g = Gaussian {
        mean: Tensor::from_vec(m.clone(), (1, c, h, h), &Device::Cpu)?,
        var: Tensor::from_vec(v.clone(), (1, c, h, h), &Device::Cpu)?,
    };
    let out = adf::conv2d(&g, &w, &w.sqr()?, Some(&b), 1, 2)?;
    let am = out.mean.flatten_all()?.to_vec1::<f32>()?;
    let av = out.var.flatten_all()?.to_vec1::<f32>()?;
    // Reference: candle's own conv on sampled inputs.
    let (mm, mv) = monte_carlo(&m, &v, 20_000, &mut rng, |x| {
        let xt = Tensor::from_vec(x.to_vec(), (1, c, h, h), &Device::Cpu).unwrap();
        xt.conv2d(&w, 1, 2, 1, 1)
            .unwrap()
            .broadcast_add(&b.reshape((1, co, 1, 1)).unwrap())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    });
    assert_eq!(am.len(), mm.len());
    for i in 0..am.len() {
        assert!(
            close(am[i] as f64, mm[i], 0.02, 0.0),
            "mean {i}: {} vs {}",
            am[i],
            mm[i]
        );
        assert!(
            close(av[i] as f64, mv[i], 0.002, 0.05),
            "var {i}: {} vs {}",
            av[i],
            mv[i]
        );
    }
    Ok(())
}

#[test]
fn adf_relu_matches_monte_carlo() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let m: Vec<f32> = vec![-2.0, -0.5, 0.0, 0.3, 1.0, 3.0, 0.1];
    let v: Vec<f32> = vec![1.0, 0.25, 2.0, 0.04, 1.0, 0.5, 1e-4];
    let g = Gaussian {
        mean: Tensor::from_vec(m.clone(), m.len(), &Device::Cpu)?,
        var: Tensor::from_vec(v.clone(), v.len(), &Device::Cpu)?,
    };
    let out = adf::relu(&g, 0.0)?;
    let am = out.mean.to_vec1::<f32>()?;
    let av = out.var.to_vec1::<f32>()?;
    let (mm, mv) = monte_carlo(&m, &v, 200_000, &mut rng, |x| {
        x.iter().map(|a| a.max(0.0)).collect()
    });
    for i in 0..m.len() {
        // Moment matching is exact for the first two moments; 200k draws: SE ≲ 0.3 % of σ.
        assert!(
            close(am[i] as f64, mm[i], 0.005, 0.01),
            "mean {i}: {} vs {}",
            am[i],
            mm[i]
        );
        assert!(
            close(av[i] as f64, mv[i], 1e-4, 0.02),
            "var {i}: {} vs {}",
            av[i],
            mv[i]
        );
    }
    Ok(())
}

#[test]
fn fast_relu_moments_match_exact_ones() {
    // The f32 hot-loop version against the f64 reference over a grid of μ/σ and scales.
    for &s in &[1e-3f64, 0.1, 1.0, 30.0] {
        for i in -120..=120 {
            let m = s * i as f64 / 10.0;
            let (em, ev) = adf::relu_moments(m, s * s, 0.0);
            let (fm, fv) = adf::relu_moments_f32(m as f32, (s * s) as f32, 0.0);
            assert!(
                (fm as f64 - em).abs() <= 2e-6 * s + 1e-6 * em.abs(),
                "mean m={m} s={s}: {fm} vs {em}"
            );
            assert!(
                (fv as f64 - ev).abs() <= 2e-5 * s * s,
                "var m={m} s={s}: {fv} vs {ev}"
            );
        }
    }
    // Zero variance: exactly ReLU.
    assert_eq!(adf::relu_moments_f32(0.7, 0.0, 0.0), (0.7, 0.0));
    assert_eq!(adf::relu_moments_f32(-0.7, 0.0, 0.0), (0.0, 0.0));
}

#[test]
fn adf_maxpool_matches_monte_carlo() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let m = randn(&mut rng, 16, 1.0);
    let v: Vec<f32> = (0..16).map(|_| rng.random_range(0.1..0.6)).collect();
    let g = Gaussian {
        mean: Tensor::from_vec(m.clone(), (1, 1, 4, 4), &Device::Cpu)?,
        var: Tensor::from_vec(v.clone(), (1, 1, 4, 4), &Device::Cpu)?,
    };
    let out = adf::max_pool2x2(&g)?;
    let am = out.mean.flatten_all()?.to_vec1::<f32>()?;
    let av = out.var.flatten_all()?.to_vec1::<f32>()?;
    let (mm, mv) = monte_carlo(&m, &v, 100_000, &mut rng, |x| {
        let mut o = Vec::new();
        for i in 0..2 {
            for j in 0..2 {
                let at = |a: usize, b: usize| x[(2 * i + a) * 4 + 2 * j + b];
                o.push(at(0, 0).max(at(0, 1)).max(at(1, 0)).max(at(1, 1)));
            }
        }
        o
    });
    for i in 0..4 {
        // Clark's rule re-Gaussianises after each pairwise max: an approximation (≈5 % in var).
        assert!(
            close(am[i] as f64, mm[i], 0.03, 0.03),
            "mean {i}: {} vs {}",
            am[i],
            mm[i]
        );
        assert!(
            close(av[i] as f64, mv[i], 0.01, 0.15),
            "var {i}: {} vs {}",
            av[i],
            mv[i]
        );
    }
    Ok(())
}

fn tiny_net() -> NetConfig {
    NetConfig {
        width: 2,
        stem_kernel: 5,
        stem_stride: 4,
        stem_pool: true,
        hidden: 16,
        p_tr: 0.1,
        train_dropout: DropoutPlacement::HeadOnly,
        log_var: false,
    }
}

fn random_images(n: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            (0..IMAGE_SIZE * IMAGE_SIZE)
                .map(|_| if rng.random_bool(0.3) { 255 } else { 0 })
                .collect()
        })
        .collect()
}

/// Give batch-norm non-trivial running statistics so the BN folding is exercised.
fn perturb_bn(varmap: &candle_nn::VarMap, seed: u64) -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = varmap.data().lock().unwrap();
    for (name, var) in data.iter() {
        let n = var.as_tensor().elem_count();
        let vals: Option<Vec<f32>> = if name.ends_with("running_mean")
            || name.contains(".bn") && name.ends_with("bias")
        {
            Some((0..n).map(|_| rng.random_range(-0.3..0.3)).collect())
        } else if name.ends_with("running_var") || name.contains("bn") && name.ends_with("weight") {
            Some((0..n).map(|_| rng.random_range(0.5..1.5)).collect())
        } else {
            None
        };
        if let Some(v) = vals {
            var.set(&Tensor::from_vec(v, n, &Device::Cpu)?)?;
        }
    }
    Ok(())
}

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

#[test]
fn combine_mc_is_mean_data_variance_plus_variance_of_means() {
    let means = [[1.0, -2.0], [3.0, 0.0]];
    let vars = [[0.5, 1.0], [1.5, 3.0]];
    let (m, v) = combine_mc(&means, &vars);
    assert_eq!(m, [2.0, -1.0]);
    // data: (0.5+1.5)/2 = 1, (1+3)/2 = 2; model: ((1-2)²+(3-2)²)/2 = 1, ((-2+1)²+(0+1)²)/2 = 1.
    assert_eq!(v, [2.0, 3.0]);
}

fn synth(n: usize, seed: u64) -> Result<(tempfile::TempDir, Dataset), Box<dyn std::error::Error>> {
    let dir = tempfile::tempdir()?;
    write_synthetic(dir.path(), n, seed)?;
    let ds = Dataset::load(dir.path())?;
    Ok((dir, ds))
}

fn tiny_train_config(epochs: usize) -> TrainConfig {
    TrainConfig {
        net: NetConfig {
            width: 4,
            stem_kernel: 7,
            stem_stride: 4,
            stem_pool: false,
            hidden: 32,
            p_tr: 0.1,
            train_dropout: DropoutPlacement::HeadOnly,
            log_var: false,
        },
        epochs,
        batch_size: 8,
        lr: 0.003,
        // Constant: with cosine, a 1-epoch run then `--resume` to 2 epochs follows a
        // different schedule than a 2-epoch run (by design), which the resume test compares.
        lr_schedule: crate::train::LrSchedule::Constant,
        seed: 5,
        val_fraction: 0.2,
        test_fraction: 0.1,
        ..Default::default()
    }
}

#[test]
fn training_lowers_validation_loss_and_save_load_is_identical() -> R {
    let (_d, ds) = synth(80, 11)?;
    let out = tempfile::tempdir()?;
    let cfg = tiny_train_config(4);
    // Validation loss of the untrained network, same split and labels as train() uses.
    let split = Split::new(&ds, cfg.seed, cfg.val_fraction, cfg.test_fraction)?;
    let tr = ds.indices_of(&split.train)?;
    let va = ds.indices_of(&split.val)?;
    let labels = LabelRanges::from_labels(
        tr.iter()
            .map(|&i| (ds.samples[i].x_mm, ds.samples[i].yaw_deg)),
    );
    let (_vm, net0) = init_network(&cfg.net, cfg.seed)?;
    let (l0, _, _) = evaluate_loss(&net0, &ds, &va, &labels)?;
    let rep = train(&ds, &cfg, out.path(), false, |_| {})?;
    assert!(
        rep.best_val_loss < 0.7 * l0,
        "val loss {} did not drop from {l0}",
        rep.best_val_loss
    );
    // Save → load → identical outputs (two loads; and the MC predictor is seed-deterministic).
    let m1 = Model::load(out.path())?;
    let m2 = Model::load(out.path())?;
    let px: Vec<&[u8]> = va
        .iter()
        .map(|&i| ds.samples[i].pixels.as_slice())
        .collect();
    assert_eq!(m1.predict_pixels(&px)?, m2.predict_pixels(&px)?);
    let mc = McConfig::default();
    assert_eq!(
        m1.uncertain(mc, 3).predict_pixels(&px)?,
        m2.uncertain(mc, 3).predict_pixels(&px)?
    );
    // The loaded model reproduces the saved validation loss.
    assert_eq!(m1.info().epoch, rep.best_epoch);
    let files = [
        "model.safetensors",
        "model.json",
        "split.json",
        "train_log.csv",
    ];
    for f in files {
        assert!(out.path().join(f).exists(), "{f} missing");
    }
    Ok(())
}

#[test]
fn training_is_deterministic_and_resume_is_exact() -> R {
    let (_d, ds) = synth(40, 12)?;
    let a = tempfile::tempdir()?;
    let b = tempfile::tempdir()?;
    let cfg = tiny_train_config(2);
    train(&ds, &cfg, a.path(), false, |_| {})?;
    let mut one = cfg.clone();
    one.epochs = 1;
    train(&ds, &one, b.path(), false, |_| {})?;
    let rep = train(&ds, &cfg, b.path(), true, |_| {})?;
    assert_eq!(rep.resumed_from, 1);
    let wa = std::fs::read(a.path().join("last.safetensors"))?;
    let wb = std::fs::read(b.path().join("last.safetensors"))?;
    assert!(wa == wb, "resumed run differs from the uninterrupted one");
    Ok(())
}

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
fn cosine_schedule_decays_to_zero() {
    use crate::train::LrSchedule;
    assert_eq!(LrSchedule::Cosine.at(0.1, 0, 100), 0.1);
    assert!((LrSchedule::Cosine.at(0.1, 50, 100) - 0.05).abs() < 1e-12);
    assert!(LrSchedule::Cosine.at(0.1, 100, 100).abs() < 1e-12);
    assert_eq!(LrSchedule::Constant.at(0.1, 77, 100), 0.1);
}

#[test]
fn label_normalisation_round_trips() {
    let l = LabelRanges::from_labels([(-3.0, -40.0), (5.0, 20.0), (1.0, 0.0)].into_iter());
    assert_eq!(l.x_mm.normalise(-3.0), -1.0);
    assert_eq!(l.x_mm.normalise(5.0), 1.0);
    assert_eq!(l.yaw_deg.normalise(-40.0), -1.0);
    for v in [-3.0, -1.234, 0.0, 4.99] {
        assert!((l.x_mm.denormalise(l.x_mm.normalise(v)) - v).abs() < 1e-12);
    }
    for v in [-40.0, 7.5, 20.0] {
        assert!((l.yaw_deg.denormalise(l.yaw_deg.normalise(v)) - v).abs() < 1e-12);
    }
}

#[test]
fn im2col_conv_matches_candle_forward_and_gradients() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let x = candle_core::Var::from_tensor(&Tensor::from_vec(
        randn(&mut rng, 2 * 3 * 13 * 13, 1.0),
        (2, 3, 13, 13),
        &Device::Cpu,
    )?)?;
    for (k, stride, pad) in [
        (3, 1, 1),
        (3, 2, 1),
        (3, 2, 0),
        (1, 2, 0),
        (7, 4, 3),
        (5, 3, 2),
    ] {
        let w = candle_core::Var::from_tensor(&Tensor::from_vec(
            randn(&mut rng, 4 * 3 * k * k, 0.5),
            (4, 3, k, k),
            &Device::Cpu,
        )?)?;
        let ours = crate::conv::conv2d(x.as_tensor(), w.as_tensor(), stride, pad)?;
        let theirs = x.as_tensor().conv2d(w.as_tensor(), pad, stride, 1, 1)?;
        assert_eq!(ours.dims(), theirs.dims());
        let d = (&ours - &theirs)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(
            d < 1e-4,
            "forward differs by {d} (k {k}, stride {stride}, pad {pad})"
        );
        let go = ours.sqr()?.sum_all()?.backward()?;
        let gt = theirs.sqr()?.sum_all()?.backward()?;
        for v in [&x, &w] {
            let a = go.get(v.as_tensor()).unwrap();
            let b = gt.get(v.as_tensor()).unwrap();
            let d = (a - b)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(
                d < 2e-3,
                "gradient differs by {d} (k {k}, stride {stride}, pad {pad})"
            );
        }
    }
    Ok(())
}

// ---- bad input -------------------------------------------------------------------------

fn err_string<T: std::fmt::Debug>(r: crate::Result<T>) -> String {
    let e = r.expect_err("expected an error").to_string();
    assert!(!e.contains('\n'), "error is not one line: {e}");
    e
}

#[test]
fn bad_images_are_named() -> R {
    let (d, _) = synth(3, 15)?;
    let p = d.path().join("images").join("000001.png");
    image::GrayImage::new(100, 128).save(&p)?;
    let e = err_string(Dataset::load(d.path()));
    assert!(e.contains("000001.png") && e.contains("100×128"), "{e}");
    image::RgbImage::new(128, 128).save(&p)?;
    let e = err_string(Dataset::load(d.path()));
    assert!(e.contains("000001.png") && e.contains("grayscale"), "{e}");
    std::fs::remove_file(&p)?;
    let e = err_string(Dataset::load(d.path()));
    assert!(e.contains("000001.png"), "{e}");
    Ok(())
}

#[test]
fn bad_targets_are_reported() -> R {
    let (d, _) = synth(3, 16)?;
    let t = d.path().join("targets.csv");
    let good = std::fs::read_to_string(&t)?;
    std::fs::write(&t, good.replace("pose_yaw_deg", "yaw"))?;
    let e = err_string(Dataset::load(d.path()));
    assert!(e.contains("missing column 'pose_yaw_deg'"), "{e}");
    let mut lines: Vec<String> = good.lines().map(String::from).collect();
    let f: Vec<&str> = lines[2].split(',').collect();
    let mut f: Vec<String> = f.into_iter().map(String::from).collect();
    f[1] = "NaN".into();
    lines[2] = f.join(",");
    std::fs::write(&t, lines.join("\n"))?;
    let e = err_string(Dataset::load(d.path()));
    assert!(e.contains("line 3") && e.contains("pose_x_mm"), "{e}");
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

#[test]
fn sgemm_matches_a_naive_product() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    // Shapes with and without 4-row / 16-column tails, and the network's own.
    for &(m, k, n) in &[
        (5, 7, 37),
        (8, 72, 1024),
        (1, 64, 40),
        (64, 576, 16),
        (3, 1, 2),
    ] {
        let a = randn(&mut rng, m * k, 1.0);
        let b = randn(&mut rng, k * n, 1.0);
        let mut out = vec![f32::NAN; m * n];
        crate::conv::sgemm(&a, &b, &mut out, m, k, n);
        for i in 0..m {
            for j in 0..n {
                let want: f64 = (0..k)
                    .map(|q| a[i * k + q] as f64 * b[q * n + j] as f64)
                    .sum();
                let got = out[i * n + j] as f64;
                assert!(
                    (got - want).abs() < 1e-5 * (k as f64).sqrt() * (1.0 + want.abs()),
                    "{m}×{k}×{n} at ({i},{j}): {got} vs {want}"
                );
            }
        }
    }
    Ok(())
}

#[test]
fn inference_conv_matches_candle_conv2d() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    // (batch, c_in, h, w, c_out, k, stride)
    for &(b, c, h, w, co, k, stride) in &[
        (2, 3, 9, 11, 5, 3, 1),
        (1, 4, 8, 8, 6, 3, 2),
        (3, 2, 16, 12, 4, 1, 2),
        (1, 1, 32, 32, 8, 7, 4),
    ] {
        let pad = k / 2;
        let x = Tensor::from_vec(
            randn(&mut rng, b * c * h * w, 1.0),
            (b, c, h, w),
            &Device::Cpu,
        )?;
        let wv = randn(&mut rng, co * c * k * k, 0.5);
        let bias = randn(&mut rng, co, 0.5);
        let conv = crate::conv::InferConv {
            w: wv.clone(),
            bias: Some(bias.clone()),
            c_out: co,
            c_in: c,
            k,
            stride,
            pad,
        };
        let got = conv.forward(&x)?;
        let wt = Tensor::from_vec(wv, (co, c, k, k), &Device::Cpu)?;
        let bt = Tensor::from_vec(bias, co, &Device::Cpu)?.reshape((1, co, 1, 1))?;
        let want = x.conv2d(&wt, pad, stride, 1, 1)?.broadcast_add(&bt)?;
        assert_eq!(got.dims(), want.dims());
        let diff = (got - want)?
            .abs()?
            .flatten_all()?
            .max(0)?
            .to_scalar::<f32>()?;
        assert!(
            diff < 1e-4,
            "conv {b}×{c}×{h}×{w} k{k}/{stride}: max diff {diff}"
        );
    }
    // A channel mismatch is an error, not a panic.
    let conv = crate::conv::InferConv {
        w: vec![0.0; 9],
        bias: None,
        c_out: 1,
        c_in: 1,
        k: 3,
        stride: 1,
        pad: 1,
    };
    assert!(conv
        .forward(&Tensor::zeros(
            (1, 2, 4, 4),
            candle_core::DType::F32,
            &Device::Cpu
        )?)
        .is_err());
    Ok(())
}

#[test]
fn adf_relu_over_tensors_equals_the_scalar_formula() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    // Odd lengths (remainders), one above the threshold for the two-thread split; a mix of
    // saturated and unsaturated inputs, zero and negative variances, zero means and a NaN.
    for &n in &[37usize, 5001] {
        let mut m = randn(&mut rng, n, 1.0);
        let mut v: Vec<f32> = randn(&mut rng, n, 1.0)
            .iter()
            .map(|z| if z.abs() > 1.0 { 1e-4 } else { z * z })
            .collect();
        m[0] = 0.0;
        v[0] = 0.0;
        v[1] = -0.5;
        m[2] = f32::NAN;
        m[3] = 5.0;
        v[3] = 1.0; // exactly 5σ: the full formula
        let g = Gaussian {
            mean: Tensor::from_vec(m.clone(), n, &Device::Cpu)?,
            var: Tensor::from_vec(v.clone(), n, &Device::Cpu)?,
        };
        let out = adf::relu(&g, 1e-6)?;
        let (om, ov) = (out.mean.to_vec1::<f32>()?, out.var.to_vec1::<f32>()?);
        for i in 0..n {
            let (em, ev) = adf::relu_moments_f32(m[i], v[i], 1e-6);
            let same = |a: f32, b: f32| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
            assert!(
                same(om[i], em) && same(ov[i], ev),
                "n {n}, element {i}: ({}, {}) vs ({em}, {ev})",
                om[i],
                ov[i]
            );
        }
    }
    Ok(())
}

#[test]
fn relu_limits_beyond_five_sigma_are_within_f32_precision() {
    // The fast ReLU takes the limits where |μ/σ| > 5; the exact moments there differ from
    // them by less than 6e-8·σ (mean) and 6e-7·σ² (variance).
    for &a in &[5.0001f64, 5.5, 7.0, 12.0] {
        let (m_hi, v_hi) = adf::relu_moments(a, 1.0, 0.0);
        assert!(
            (m_hi - a).abs() < 6e-8 && (v_hi - 1.0).abs() < 6e-7,
            "α = {a}: {m_hi}, {v_hi}"
        );
        let (m_lo, v_lo) = adf::relu_moments(-a, 1.0, 0.0);
        assert!(
            m_lo.abs() < 6e-8 && v_lo.abs() < 6e-7,
            "α = −{a}: {m_lo}, {v_lo}"
        );
    }
}

#[test]
fn head_samples_give_the_same_bytes_on_one_and_two_threads() -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(24);
    let h = 1000;
    let fc2 = crate::fused::Fc2Host {
        w: randn(&mut rng, 2 * h, 0.1),
        b: [0.1, -0.2],
        hidden: h,
    };
    let hm = randn(&mut rng, h, 1.0);
    let hv: Vec<f32> = randn(&mut rng, h, 0.1).iter().map(|z| z * z).collect();
    let terms = crate::head::HeadTerms::new(&fc2, &hm, &hv, 1e-6);
    let run = |threads: usize| -> std::result::Result<_, Box<dyn std::error::Error>> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()?;
        Ok(pool.install(|| terms.mc(&mut ChaCha8Rng::seed_from_u64(5), 0.3, 13)))
    };
    let (a, b) = (run(1)?, run(2)?);
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
    // No dropout: the full head equals the plain dot product.
    let (m, v) = terms.full();
    let want: f64 = 0.1 + (0..h).map(|i| fc2.w[i] as f64 * hm[i] as f64).sum::<f64>();
    let want_v: f64 = (0..h)
        .map(|i| (fc2.w[h + i] as f64).powi(2) * hv[i] as f64)
        .sum();
    assert!((m[0] - want).abs() < 1e-4 && (v[1] - want_v).abs() < 1e-4 * want_v);
    // p = 0 keeps every unit: one sample equals the full head.
    let mut bits = vec![0u16; h];
    crate::head::sample_uniforms(9, &mut bits);
    assert_eq!(terms.sample(&bits, KeepRule::new(0.0)), terms.full());
    Ok(())
}
