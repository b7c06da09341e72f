//! The `methods` stage of `reproduce`: the uncertainty methods side by side.
//!
//! Each method of `[methods] compare` is tuned on the validation split of the trained model
//! (`estimator::tune_method`: σ0² × p_MC by NLL, then one recalibration scale per parameter)
//! and assessed on the test split (`estimator::assess`); with `framework_epochs` > 0 the
//! paper's framework placement (`adf-mc-framework`) runs on its own model, trained with that
//! placement. The method with the lowest validation NLL among those on the main model
//! becomes its `mc.json`, so `evaluate` and the servo runs use it. Writes
//! `OUT/methods/methods.json` and `methods.md` (also appended to the README).

use super::config::MethodsStage;
use crate::io::write_atomic;
use anyhow::{Context, Result};
use estimator::{Dataset, Method, MethodTuneSpec, Model};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

/// One method's row of the comparison.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct MethodRow {
    pub method: Method,
    /// Model folder it ran on.
    pub model: String,
    /// Training dropout rate p_tr and the tuned p_MC.
    pub p_tr: f64,
    pub p_mc: f64,
    pub samples: usize,
    pub input_var: f64,
    /// Validation NLL (x mm + yaw deg, nats per sample), raw and recalibrated.
    pub val_nll: f64,
    pub val_nll_recalibrated: f64,
    /// Whether this became the model's method.
    pub default: bool,
    /// Batch-1 probabilistic latency, ms (mean over 20 test images).
    pub latency_ms: f64,
    #[serde(flatten)]
    pub assessment: estimator::Assessment,
}

/// Run the comparison (see the module docs); returns the rows and the Markdown section.
pub(crate) fn compare(
    stage: &MethodsStage,
    model_dir: &Path,
    framework_dir: Option<&Path>,
    data: &Path,
    out: &Path,
    seed: u64,
) -> Result<(Vec<MethodRow>, String)> {
    let ds = Dataset::load(data)?;
    let model = Model::load(model_dir)?;
    let split = model.split()?;
    let val = ds.indices_of(&split.val)?;
    let test = ds.indices_of(&split.test)?;
    let mut rows = Vec::new();
    let mut runs: Vec<(Model, Method, Vec<usize>, Vec<f64>)> = Vec::new();
    for &m in &stage.compare {
        if m.check(&model.info().net).is_err() {
            eprintln!("      methods: skipping {m} (the model has no log-variance head)");
            continue;
        }
        runs.push((model.clone(), m, val.clone(), stage.p.clone()));
    }
    if let Some(dir) = framework_dir {
        let fw = Model::load(dir)?;
        let mut v = val.clone();
        if stage.framework_max_images > 0 {
            v.truncate(stage.framework_max_images);
        }
        let ps = if stage.framework_p.is_empty() {
            stage.p.clone()
        } else {
            stage.framework_p.clone()
        };
        runs.push((fw, Method::AdfMcFramework, v, ps));
    }
    for (m, method, v, ps) in &runs {
        let spec = MethodTuneSpec {
            method: *method,
            ps: ps.clone(),
            samples: 13,
            input_vars: stage.input_vars.clone(),
            seed,
        };
        let t0 = Instant::now();
        let tuned = estimator::tune_method(m, &ds, v, &spec, |_, _| {})
            .with_context(|| format!("tuning {method}"))?;
        let a = estimator::assess(m, &tuned.tuned(), &ds, v, &test, seed)
            .with_context(|| format!("assessing {method}"))?;
        let mut pred = method
            .model(m)
            .with_adf(tuned.adf(m))?
            .uncertain(tuned.mc, seed);
        let k = test.len().min(20);
        let t1 = Instant::now();
        for &i in &test[..k] {
            pred.predict_pixels(&[ds.samples[i].pixels.as_slice()])?;
        }
        let latency_ms = t1.elapsed().as_secs_f64() * 1e3 / k.max(1) as f64;
        eprintln!(
            "      methods: {method} tuned and assessed in {:.1} s",
            t0.elapsed().as_secs_f64()
        );
        rows.push((
            tuned.tuned(),
            MethodRow {
                method: *method,
                model: m.dir().display().to_string(),
                p_tr: m.info().net.p_tr,
                p_mc: tuned.mc.p,
                samples: tuned.mc.samples,
                input_var: tuned.best.input_var,
                val_nll: tuned.best.row.nll,
                val_nll_recalibrated: tuned.nll_recalibrated,
                default: false,
                latency_ms,
                assessment: a,
            },
        ));
    }
    // The default: lowest validation NLL among the methods on the main model, each as it is
    // deployed — with its validation-fitted recalibration, which `servo` and `predict`
    // apply (mc.json's var_scale).
    let best = rows
        .iter()
        .enumerate()
        .filter(|(_, r)| r.1.model == model.dir().display().to_string())
        .min_by(|a, b| {
            a.1 .1
                .val_nll_recalibrated
                .total_cmp(&b.1 .1.val_nll_recalibrated)
        })
        .map(|(i, _)| i);
    if let Some(i) = best {
        rows[i].1.default = true;
        estimator::tune::write_tuned(model_dir, &rows[i].0)?;
        eprintln!(
            "      methods: default {} (recalibrated validation NLL {:.3}) written to {}",
            rows[i].1.method,
            rows[i].1.val_nll_recalibrated,
            model_dir.join("mc.json").display()
        );
    }
    let rows: Vec<MethodRow> = rows.into_iter().map(|r| r.1).collect();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_atomic(
        &out.join("methods.json"),
        &serde_json::to_vec_pretty(&rows)?,
    )?;
    let md = markdown(&rows);
    write_atomic(&out.join("methods.md"), md.as_bytes())?;
    Ok((rows, md))
}

/// The comparison as a Markdown section.
fn markdown(rows: &[MethodRow]) -> String {
    let mut md = String::from("## Uncertainty methods side by side\n\n");
    md.push_str(
        "Each method tuned on the validation split (p_MC and σ0² by NLL), measured on the test \
         split; the constant-σ NLL uses one σ per parameter fitted on the validation errors. \
         \"recal.\" = one variance scale per parameter fitted on validation (reported apart \
         from the raw method). Default (★): lowest recalibrated validation NLL on the main \
         model (the recalibrated variance is what `servo` and `predict` use).\n\n",
    );
    md.push_str("| method | p_tr | p_MC | σ0² | param | MAE | NLL | NLL const σ | ρ | AUSE | cov 1σ | cov 2σ | top/bottom σ-decile MAE | NLL recal. | cov 1σ/2σ recal. | latency (ms) |\n");
    md.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for r in rows {
        let a = &r.assessment;
        for (name, q, qr) in [
            ("x (mm)", &a.x, &a.x_recalibrated),
            ("yaw (°)", &a.yaw, &a.yaw_recalibrated),
        ] {
            let _ = writeln!(
                md,
                "| {}{} | {:.2} | {:.2} | {:.0e} | {name} | {:.3} | {:.3} | {:.3} | {:.2} | {:.3} | {:.2} | {:.2} | {:.2} | {:.3} | {:.2} / {:.2} | {:.2} |",
                r.method,
                if r.default { " ★" } else { "" },
                r.p_tr,
                r.p_mc,
                r.input_var,
                q.mae,
                q.nll,
                q.nll_constant_sigma,
                q.spearman,
                q.ause,
                q.coverage_1sigma,
                q.coverage_2sigma,
                q.decile_ratio,
                qr.nll,
                qr.coverage_1sigma,
                qr.coverage_2sigma,
                r.latency_ms
            );
        }
    }
    md
}
