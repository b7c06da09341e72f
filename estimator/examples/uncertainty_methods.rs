//! Compare uncertainty methods on one trained model folder: tune each on the validation
//! split (σ0² × p_MC by NLL, then the recalibration scales), assess it on the test split
//! ([`estimator::assess`]) and print the quality measures per parameter, raw and
//! recalibrated, with the batch-1 latency.
//!
//! ```text
//! cargo run --release -p estimator --example uncertainty_methods -- MODEL_DIR DATA_DIR \
//!     METHOD[,METHOD...] [P_LIST] [INPUT_VARS] [MAX_VAL]
//! ```
//! METHOD: adf-mc-head | adf-mc-framework | hetero | hetero-mc | adf-mc-every-block.
//! P_LIST and INPUT_VARS are comma lists (defaults 0.05,0.1,0.2,0.3,0.5 and the model's σ0²).
//! With `DUMP=PREFIX`, per-image errors and σ go to PREFIX-METHOD.csv.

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
    let net = &model.info().net;
    println!(
        "model {} (log_var {}, train dropout {}, p_tr {}), {} val / {} test images",
        args[0],
        net.log_var,
        net.train_dropout,
        net.p_tr,
        val.len(),
        test.len()
    );
    println!(
        "method            param  p_MC   σ0²      MAE     NLL   NLLcst    ρ     AUSE  cov1  cov2  top/bot | recal: s     NLL   cov1  cov2 | ms/img"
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
        let a = estimator::assess(&model, &tuned.tuned(), &ds, &val, &test, 1)?;
        // Latency at batch 1 over 30 test images.
        let mt = m.model(&model).with_adf(tuned.adf(&model))?;
        let mut pred = mt.uncertain(tuned.mc, 2);
        let t1 = Instant::now();
        let k = test.len().min(30);
        for &i in &test[..k] {
            pred.predict_pixels(&[ds.samples[i].pixels.as_slice()])?;
        }
        let ms = t1.elapsed().as_secs_f64() * 1e3 / k.max(1) as f64;
        for (name, q, qr, s) in [
            ("x", &a.x, &a.x_recalibrated, a.var_scale[0]),
            ("yaw", &a.yaw, &a.yaw_recalibrated, a.var_scale[1]),
        ] {
            println!(
                "{:17} {:5} {:5.3} {:8.1e} {:7.3} {:7.3} {:7.3} {:6.3} {:6.3} {:5.2} {:5.2} {:6.2} | {:7.3} {:7.3} {:5.2} {:5.2} | {:6.2}",
                m.as_str(),
                name,
                a.mc.p,
                a.input_var,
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
        println!(
            "  val NLL {:.3} (recalibrated {:.3}); tuning {tune_s:.1} s over {} points",
            a.val_nll,
            a.val_nll_recalibrated,
            tuned.rows.len()
        );
        if let Ok(path) = std::env::var("DUMP") {
            let mut out = String::from("name,err_x,err_yaw,sigma_x,sigma_yaw\n");
            for (p, &i) in a.predictions.iter().zip(&test) {
                let s = &ds.samples[i];
                out.push_str(&format!(
                    "{},{},{},{},{}\n",
                    s.name,
                    p.x_mm - s.x_mm,
                    p.yaw_deg - s.yaw_deg,
                    p.var_x_mm2.sqrt(),
                    p.var_yaw_deg2.sqrt()
                ));
            }
            std::fs::write(format!("{path}-{}.csv", m.as_str()), out)?;
        }
    }
    Ok(())
}
