//! Compare uncertainty methods on one trained model folder: tune each on the validation
//! split (σ0² × p_MC by NLL, then the recalibration scales), predict the test split and print
//! the quality measures of `estimator::quality` per parameter, raw and recalibrated, with the
//! batch-1 latency.
//!
//! ```text
//! cargo run --release -p estimator --example uncertainty_methods -- MODEL_DIR DATA_DIR \
//!     METHOD[,METHOD...] [P_LIST] [INPUT_VARS] [MAX_VAL]
//! ```
//! METHOD: adf-mc-head | adf-mc-framework | hetero | hetero-mc | adf-mc-every-block.
//! P_LIST and INPUT_VARS are comma lists (defaults 0.05,0.1,0.2,0.3,0.5 and the model's σ0²).

use estimator::quality::{fit_constant_var, ParamQuality};
use estimator::{Dataset, Method, MethodTuneSpec, Model};
use std::path::PathBuf;
use std::time::Instant;

type R = Result<(), Box<dyn std::error::Error>>;

fn list(s: Option<&String>, default: &[f64]) -> Result<Vec<f64>, std::num::ParseFloatError> {
    match s {
        Some(s) => s.split(',').map(|v| v.trim().parse()).collect(),
        None => Ok(default.to_vec()),
    }
}

fn main() -> R {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        return Err("usage: MODEL_DIR DATA_DIR METHODS [P_LIST] [INPUT_VARS] [MAX_VAL]".into());
    }
    let model = Model::load(&PathBuf::from(&args[0]))?;
    let ds = Dataset::load(&PathBuf::from(&args[1]))?;
    let methods: Vec<Method> = args[2]
        .split(',')
        .map(|m| m.parse::<Method>())
        .collect::<Result<_, _>>()?;
    let ps = list(args.get(3), &[0.05, 0.1, 0.2, 0.3, 0.5])?;
    let ivs = list(args.get(4), &[])?;
    let max_val: usize = args.get(5).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let split = model.split()?;
    let mut val = ds.indices_of(&split.val)?;
    if max_val > 0 {
        val.truncate(max_val);
    }
    let test = ds.indices_of(&split.test)?;
    println!(
        "model {} (log_var {}, train dropout {}, p_tr {}), {} val / {} test images",
        args[0],
        model.info().net.log_var,
        model.info().net.train_dropout,
        model.info().net.p_tr,
        val.len(),
        test.len()
    );
    println!(
        "method            param   p_MC   σ0²      MAE     NLL   NLLcst    ρ     AUSE  cov1  cov2  top/bot | recal: s     NLL   cov1  cov2 | ms/img"
    );
    for m in methods {
        let t0 = Instant::now();
        let spec = MethodTuneSpec {
            method: m,
            ps: ps.clone(),
            samples: 13,
            input_vars: ivs.clone(),
            seed: 0,
        };
        let tuned = estimator::tune_method(&model, &ds, &val, &spec, |_, _| {})?;
        let tune_s = t0.elapsed().as_secs_f64();
        let mt = model.with_adf(tuned.adf(&model))?;
        let predict = |idx: &[usize]| {
            let px: Vec<&[u8]> = idx
                .iter()
                .map(|&i| ds.samples[i].pixels.as_slice())
                .collect();
            mt.uncertain(tuned.mc, 1).predict_pixels(&px)
        };
        let errs = |idx: &[usize], p: &[estimator::PosePrediction]| {
            let mut e = [vec![], vec![]];
            let mut v = [vec![], vec![]];
            for (p, &i) in p.iter().zip(idx) {
                let s = &ds.samples[i];
                e[0].push(p.x_mm - s.x_mm);
                e[1].push(p.yaw_deg - s.yaw_deg);
                v[0].push(p.var_x_mm2);
                v[1].push(p.var_yaw_deg2);
            }
            (e, v)
        };
        let (ev, _) = errs(&val, &predict(&val)?);
        let pt = predict(&test)?;
        let (et, vt) = errs(&test, &pt);
        // Latency at batch 1 over 30 test images.
        let mut pred = mt.uncertain(tuned.mc, 2);
        let t1 = Instant::now();
        let k = test.len().min(30);
        for &i in &test[..k] {
            pred.predict_pixels(&[ds.samples[i].pixels.as_slice()])?;
        }
        let ms = t1.elapsed().as_secs_f64() * 1e3 / k.max(1) as f64;
        for (j, name) in ["x", "yaw"].iter().enumerate() {
            let sig: Vec<f64> = vt[j].iter().map(|v| v.sqrt()).collect();
            let q = ParamQuality::compute(&et[j], &sig, fit_constant_var(&ev[j])?)?;
            let s = tuned.var_scale[j];
            let sig_r: Vec<f64> = vt[j].iter().map(|v| (s * v).sqrt()).collect();
            let qr = ParamQuality::compute(&et[j], &sig_r, q.constant_var)?;
            println!(
                "{:17} {:5} {:6.3} {:8.1e} {:7.3} {:7.3} {:7.3} {:6.3} {:6.3} {:5.2} {:5.2} {:6.2} | {:7.3} {:7.3} {:5.2} {:5.2} | {:6.2}",
                m.as_str(),
                name,
                tuned.mc.p,
                tuned.best.input_var,
                q.mae,
                q.nll,
                q.nll_constant_sigma,
                q.spearman,
                q.ause,
                q.coverage_1sigma,
                q.coverage_2sigma,
                q.decile_ratio,
                s,
                qr.nll,
                qr.coverage_1sigma,
                qr.coverage_2sigma,
                ms
            );
        }
        if let Ok(path) = std::env::var("DUMP") {
            let mut out = String::from("name,err_x,err_yaw,sigma_x,sigma_yaw\n");
            for (k, &i) in test.iter().enumerate() {
                out.push_str(&format!(
                    "{},{},{},{},{}\n",
                    ds.samples[i].name,
                    et[0][k],
                    et[1][k],
                    vt[0][k].sqrt(),
                    vt[1][k].sqrt()
                ));
            }
            std::fs::write(format!("{path}-{}.csv", m.as_str()), out)?;
        }
        // Where the structure is: rank correlation of |err| and of σ with |label|.
        let lab: [Vec<f64>; 2] = [
            test.iter().map(|&i| ds.samples[i].x_mm.abs()).collect(),
            test.iter().map(|&i| ds.samples[i].yaw_deg.abs()).collect(),
        ];
        for j in 0..2 {
            let abs: Vec<f64> = et[j].iter().map(|e| e.abs()).collect();
            println!(
                "  param {j}: rho(|err|, |label|) {:.3}, rho(sigma, |label|) {:.3}",
                estimator::quality::spearman(&abs, &lab[j])?,
                estimator::quality::spearman(&vt[j], &lab[j])?
            );
        }
        println!("  (tuning {tune_s:.1} s over {} points)", tuned.rows.len());
    }
    Ok(())
}
