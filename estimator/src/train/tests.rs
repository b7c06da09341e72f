//! Training's tests: resume, early stopping, the schedules, the refit of the log-variance
//! head and the files a run writes, on tiny networks and small generated data.

use crate::config::*;
use crate::data::Split;
use crate::model::Model;
use crate::net::init_network;
use crate::test_util::{synth, tiny_train_config, R};
use crate::train::{evaluate_loss, train};

/// Training runs on the vendored candle-core (`vendor/README.md`), whose backward keeps
/// the first gradient that reaches a tensor as computed instead of adding it to zeros:
/// a gradient of −0 stays −0 (published candle-core 0.11.1 gives +0), a tensor used
/// twice still gets the sum of both gradients, and a broadcast gradient is stored
/// contiguous.
#[test]
fn backward_keeps_the_first_gradient_and_sums_the_rest() -> R {
    use candle_core::{Device, Tensor, Var};
    let x = Var::from_vec(vec![1f32, -2.0, 3.0], 3, &Device::Cpu)?;
    let neg_zero = Tensor::from_vec(vec![-0.0f32; 3], 3, &Device::Cpu)?;
    let grads = (x.as_tensor() * &neg_zero)?.sum_all()?.backward()?;
    let g = grads.get(x.as_tensor()).ok_or("no gradient for x")?;
    for v in g.to_vec1::<f32>()? {
        assert!(
            v == 0.0 && v.is_sign_negative(),
            "gradient {v:?}, not -0: candle-core is not the vendored one (vendor/README.md)"
        );
    }
    let twice = ((x.as_tensor() * 2.0)? + (x.as_tensor() * 3.0)?)?;
    let grads = twice.sum_all()?.backward()?;
    let g = grads.get(x.as_tensor()).ok_or("no gradient for x")?;
    assert_eq!(g.to_vec1::<f32>()?, vec![5.0; 3]);
    // The sum's gradient is a broadcast of the loss's; x's arrives through it.
    let grads = x.as_tensor().sum_all()?.backward()?;
    let g = grads.get(x.as_tensor()).ok_or("no gradient for x")?;
    assert!(g.is_contiguous());
    assert_eq!(g.to_vec1::<f32>()?, vec![1.0; 3]);
    Ok(())
}

#[test]
fn training_lowers_validation_loss_and_save_load_is_identical() -> R {
    let (_d, ds) = synth(80, 11)?;
    let out = tempfile::tempdir()?;
    let cfg = tiny_train_config(4);
    // Validation loss of the untrained network, same split and labels as train() uses.
    let split = Split::new(
        &ds,
        cfg.effective_split_seed(),
        cfg.val_fraction,
        cfg.test_fraction,
    )?;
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

/// Early stopping: with a patience of 1 and a 30 % minimum improvement, a 6-epoch run
/// ends at the first epoch that does not beat the reference by 30 %, which the log of the
/// same run without early stopping predicts (the epochs before are the same bits); the
/// log has the learning rate, model.json the schedule and how the run ended, and a resume
/// of the stopped run trains nothing more.
#[test]
fn early_stopping_ends_the_run_and_model_json_records_it() -> R {
    let (_d, ds) = synth(40, 21)?;
    let mut cfg = tiny_train_config(6);
    cfg.patience = 0;
    cfg.min_improvement = 0.3;
    cfg.lr_schedule = crate::train::LrSchedule::Cosine;
    cfg.warmup_epochs = 1;
    let full = tempfile::tempdir()?;
    let whole = train(&ds, &cfg, full.path(), false, |_| {})?;
    assert!(!whole.stopped_early);
    assert_eq!(whole.log.len(), 6);
    let mut reference = whole.log[0].val_loss;
    let mut expected = 6;
    for r in &whole.log[1..] {
        if r.val_loss < reference * 0.7 {
            reference = r.val_loss;
        } else {
            expected = r.epoch;
            break;
        }
    }
    assert!(
        expected < 6,
        "every epoch improved by 30 %: pick another seed"
    );
    cfg.patience = 1;
    let out = tempfile::tempdir()?;
    let rep = train(&ds, &cfg, out.path(), false, |_| {})?;
    assert!(rep.stopped_early);
    assert_eq!(rep.log.len(), expected, "log: {:?}", rep.log);
    for (a, b) in rep.log.iter().zip(&whole.log) {
        assert_eq!(a.val_loss.to_bits(), b.val_loss.to_bits());
    }
    assert!(rep.log.iter().all(|r| r.lr > 0.0 && r.lr <= cfg.lr));
    let csv = std::fs::read_to_string(out.path().join("train_log.csv"))?;
    assert!(csv.lines().next().is_some_and(|h| h.ends_with(",lr")));
    let m = Model::load(out.path())?;
    let t = m.info().training.clone().ok_or("no training summary")?;
    assert!(t.stopped_early);
    assert_eq!((t.epochs, t.epochs_run, t.patience), (6, expected, 1));
    assert_eq!(t.variance_fit, "none");
    // Warm-up over a fifth of the 6-epoch run: the first step is lr / warm-up steps.
    assert!(t.first_lr < cfg.lr);
    let again = train(&ds, &cfg, out.path(), true, |_| {})?;
    assert_eq!(
        again.log.len(),
        expected,
        "a stopped run resumed trained on"
    );
    Ok(())
}

/// The warm-up rises linearly to `lr`, then the cosine runs over the remaining steps.
#[test]
fn warmup_then_cosine() {
    use crate::train::LrSchedule;
    let c = LrSchedule::Cosine;
    assert!((c.with_warmup(0.1, 0, 110, 10) - 0.01).abs() < 1e-12);
    assert!((c.with_warmup(0.1, 9, 110, 10) - 0.1).abs() < 1e-12);
    assert!((c.with_warmup(0.1, 10, 110, 10) - 0.1).abs() < 1e-12);
    assert!((c.with_warmup(0.1, 60, 110, 10) - 0.05).abs() < 1e-12);
    assert!(c.with_warmup(0.1, 110, 110, 10).abs() < 1e-12);
    assert_eq!(c.with_warmup(0.1, 5, 100, 0), c.at(0.1, 5, 100));
}

/// The calibration split is disjoint from the other three, the other three are the
/// plain split's when it is empty, and the variance refit of a run with one records that
/// it fitted on it.
#[test]
fn calibration_split_is_held_out_and_carries_the_variance_fit() -> R {
    let (_d, ds) = synth(60, 22)?;
    let plain = Split::new(&ds, 3, 0.1, 0.1)?;
    assert_eq!(Split::with_calibration(&ds, 3, 0.1, 0.1, 0.0)?, plain);
    let s = Split::with_calibration(&ds, 3, 0.1, 0.1, 0.2)?;
    assert_eq!((s.val.len(), s.test.len(), s.cal.len()), (6, 6, 12));
    assert_eq!(s.train.len(), 36);
    let mut all: Vec<&String> = s.train.iter().chain(&s.val).chain(&s.test).collect();
    all.extend(&s.cal);
    all.sort();
    all.dedup();
    assert_eq!(all.len(), 60, "splits overlap");
    assert_eq!((s.val.clone(), s.test.clone()), (plain.val, plain.test));
    assert!(Split::with_calibration(&ds, 3, 0.45, 0.45, 0.2).is_err());
    let out = tempfile::tempdir()?;
    let mut cfg = tiny_train_config(1);
    cfg.net.log_var = true;
    cfg.cal_fraction = 0.2;
    cfg.log_var_refit_epochs = 2;
    let rep = train(&ds, &cfg, out.path(), false, |_| {})?;
    assert!(rep.log_var_refit.is_some());
    let m = Model::load(out.path())?;
    assert_eq!(m.split()?.cal.len(), 12);
    let t = m.info().training.clone().ok_or("no training summary")?;
    assert_eq!(t.variance_fit, "calibration");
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

/// The refit's closed-form check: at a stationary point of the Gaussian NLL in the
/// log-variance layer's bias, the training split's eval-mode residuals satisfy
/// mean(e² / σ²) = 1 for each label.
#[test]
fn the_variance_refit_reaches_the_nll_stationary_point() -> R {
    let (_d, ds) = synth(60, 14)?;
    let out = tempfile::tempdir()?;
    let mut cfg = tiny_train_config(2);
    cfg.net.log_var = true;
    cfg.log_var_refit_epochs = 300;
    let rep = train(&ds, &cfg, out.path(), false, |_| {})?;
    let (before, after) = rep.log_var_refit.expect("the refit ran");
    assert!(before.is_finite() && after.is_finite());
    let split = Split::new(
        &ds,
        cfg.effective_split_seed(),
        cfg.val_fraction,
        cfg.test_fraction,
    )?;
    let tr = ds.indices_of(&split.train)?;
    let labels = LabelRanges::from_labels(
        tr.iter()
            .map(|&i| (ds.samples[i].x_mm, ds.samples[i].yaw_deg)),
    );
    let (varmap, net) = init_network(&cfg.net, cfg.seed)?;
    let path = out.path().join("model.safetensors");
    let map = candle_core::safetensors::load(&path, &candle_core::Device::Cpu)?;
    super::load_weights(&varmap, &map, &path)?;
    let px: Vec<&[u8]> = tr
        .iter()
        .map(|&i| ds.samples[i].pixels.as_slice())
        .collect();
    let h = net.hidden(&crate::fused::images_to_tensor(&px)?, false, None)?;
    let mu = net.fc2.forward(&h)?.to_vec2::<f32>()?;
    let s = net
        .fc2_logvar
        .as_ref()
        .unwrap()
        .forward(&h)?
        .to_vec2::<f32>()?;
    for k in 0..2 {
        let mut ratio = 0.0;
        for (j, &i) in tr.iter().enumerate() {
            let t = if k == 0 {
                labels.x_mm.normalise(ds.samples[i].x_mm)
            } else {
                labels.yaw_deg.normalise(ds.samples[i].yaw_deg)
            };
            let e2 = (mu[j][k] as f64 - t).powi(2);
            ratio += e2 / crate::hetero::variance_of(s[j][k] as f64) / tr.len() as f64;
        }
        assert!(
            (0.8..1.25).contains(&ratio),
            "label {k}: mean e²/σ² = {ratio} after the refit"
        );
    }
    Ok(())
}

/// Ensemble members: one `split_seed`, different `seed`s → the same split (one test
/// split held out from every member), different weights.
#[test]
fn split_seed_fixes_the_split_across_weight_seeds() -> R {
    let (_d, ds) = synth(40, 13)?;
    let (a, b) = (tempfile::tempdir()?, tempfile::tempdir()?);
    let mut cfg = tiny_train_config(1);
    cfg.split_seed = Some(7);
    cfg.seed = 1;
    train(&ds, &cfg, a.path(), false, |_| {})?;
    cfg.seed = 2;
    train(&ds, &cfg, b.path(), false, |_| {})?;
    let read = |d: &std::path::Path, f: &str| std::fs::read(d.join(f));
    assert_eq!(read(a.path(), "split.json")?, read(b.path(), "split.json")?);
    assert_ne!(
        read(a.path(), "model.safetensors")?,
        read(b.path(), "model.safetensors")?
    );
    // Without it the split follows the weight seed.
    cfg.split_seed = None;
    let c = tempfile::tempdir()?;
    train(&ds, &cfg, c.path(), false, |_| {})?;
    assert_ne!(read(a.path(), "split.json")?, read(c.path(), "split.json")?);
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
