//! The `tune` stage: sweep the MC-dropout rate p_MC (and, with `--input-var`, the ADF input
//! variance σ0² jointly) on the validation split by Gaussian NLL (paper Fig. 6), write
//! MODEL_DIR/tune.csv and tune.png, store the method, the best setting and the post-hoc
//! recalibration scales in mc.json.
//!
//! The NLL is the true Gaussian NLL per sample (x in mm plus yaw in degrees, nats); the
//! reference implementation passes the variance as the standard deviation, which we do not.

use crate::error::{Result, StageError};
use estimator::tune::write_tuned;
use estimator::{DropoutPlacement, McConfig, Method, MethodTuneSpec, Model, TuneRow};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

/// The `tune` stage's settings (the command's flags).
#[derive(Debug, Clone, clap::Args)]
pub struct TuneOptions {
    /// Model folder written by `train`.
    #[arg(long)]
    pub model: PathBuf,
    /// The dataset the model was trained on (its validation split is used).
    #[arg(long)]
    pub data: PathBuf,
    /// The dataset's column names and image preprocessing.
    #[command(flatten)]
    pub layout: crate::layout::LayoutOptions,
    /// p_MC values: START:STOP:STEP (inclusive) or a comma list, at most 1000 values. The
    /// default reaches past
    /// the paper's 0–0.5 because head-only dropout over 8192 hidden units needs a high rate
    /// before its spread matches the errors (measured optimum ≈ 0.85 on a 10k dataset).
    #[arg(long, default_value = "0.0:0.95:0.01")]
    pub p: String,
    /// MC samples per prediction, in [1, 10000].
    #[arg(long, default_value_t = 13, value_parser = crate::args::int_in(1usize, 10_000))]
    pub samples: usize,
    /// Dropout placement: head_only or every_block.
    #[arg(long, default_value = "head_only")]
    pub placement: DropoutPlacement,
    /// Seed of the dropout masks (the same for every p).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use at most this many validation images (0 = all), in [0, 10000000].
    #[arg(long, default_value_t = 0, value_parser = crate::args::int_in(0usize, 10_000_000))]
    pub max_images: usize,
    /// Uncertainty method (adf-mc-head, adf-mc-framework, hetero, hetero-mc,
    /// adf-mc-every-block). Default: what the model and --placement amount to. Its own
    /// placement replaces --placement; `hetero` sweeps nothing (one pass, p = 0).
    #[arg(long)]
    pub method: Option<Method>,
    /// ADF input variances σ0² to sweep jointly with p, (pixel/255)², comma list
    /// (the paper's framework treats σ0² as a hyperparameter). Default: the model's.
    #[arg(long)]
    pub input_var: Option<String>,
    /// Use `--data` although it is not the dataset the model was trained on (by
    /// MODEL/dataset.json): its validation split may then hold training images.
    #[arg(long)]
    pub other_dataset: bool,
}

/// Parse `a:b:s` (inclusive) or `p1,p2,...`.
/// The most values a `--p` (or `--input-var`) sweep may have: each is a full MC-dropout
/// pass over the validation split.
pub const MAX_SWEEP_VALUES: usize = 1000;

fn parse_p_list(s: &str) -> Result<Vec<f64>> {
    let num = |t: &str| -> Result<f64> {
        t.trim()
            .parse::<f64>()
            .map_err(|source| StageError::NotANumber {
                text: t.to_string(),
                source,
            })
    };
    let v: Vec<f64> = if s.contains(':') {
        let f: Vec<&str> = s.split(':').collect();
        if f.len() != 3 {
            return Err(StageError::Flag(format!(
                "--p '{s}': expected START:STOP:STEP"
            )));
        }
        let (a, b, st) = (num(f[0])?, num(f[1])?, num(f[2])?);
        if !(a.is_finite() && b.is_finite() && st.is_finite()) || st <= 0.0 || b < a {
            return Err(StageError::Flag(format!(
                "--p '{s}': need finite values, STEP > 0 and STOP ≥ START"
            )));
        }
        // Sized before anything is allocated.
        let steps = ((b - a) / st + 1e-9).floor();
        if steps.is_nan() || steps >= MAX_SWEEP_VALUES as f64 {
            return Err(StageError::Flag(format!(
                "--p '{s}': {steps:.0} values is more than the cap of {MAX_SWEEP_VALUES}"
            )));
        }
        let n = steps as usize;
        (0..=n)
            .map(|i| ((a + i as f64 * st) * 1e9).round() / 1e9)
            .collect()
    } else {
        count_at_most(s, "--p")?;
        s.split(',').map(num).collect::<Result<_>>()?
    };
    for &p in &v {
        McConfig::new(1, p, DropoutPlacement::HeadOnly)?;
    }
    if v.is_empty() {
        return Err(StageError::Flag(format!("--p '{s}': no values")));
    }
    Ok(v)
}

/// What [`tune`] chose, for its one-line summary.
#[derive(Debug, Clone)]
pub struct TuneReport {
    /// The row of the chosen p_MC.
    pub best: TuneRow,
    /// MC samples per prediction.
    pub samples: usize,
    /// Dropout placement.
    pub placement: DropoutPlacement,
    /// Validation images used.
    pub images: usize,
    /// The `mc.json` written into the model folder.
    pub mc_json: PathBuf,
    /// The method tuned.
    pub method: Method,
    /// The chosen ADF input variance σ0².
    pub input_var: f64,
    /// Recalibration scales (x, yaw) fitted on validation.
    pub var_scale: [f64; 2],
    /// Validation NLL after recalibration.
    pub nll_recalibrated: f64,
}

impl std::fmt::Display for TuneReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: best p_MC = {:.3}, σ0² = {:e} ({} samples, {}): NLL {:.3} (recalibrated {:.3}, variance scales x {:.3} yaw {:.3}), MAE x {:.3} mm, yaw {:.2}° on {} validation images; wrote {}",
            self.method,
            self.best.p,
            self.input_var,
            self.samples,
            self.placement,
            self.best.nll,
            self.nll_recalibrated,
            self.var_scale[0],
            self.var_scale[1],
            self.best.mae_x_mm,
            self.best.mae_yaw_deg,
            self.images,
            self.mc_json.display()
        )
    }
}

/// Sweep σ0² × p_MC as `args` say (`estimator::tune_method`), write `tune.csv`, `tune.png`
/// and `mc.json` (the method, its settings and the recalibration scales) into the model
/// folder.
pub fn tune(args: &TuneOptions) -> Result<TuneReport> {
    crate::train::quiet_candle_threads();
    let ps = parse_p_list(&args.p)?;
    McConfig::new(args.samples, ps[0], args.placement)?;
    let model = Model::load(&args.model)?;
    let input_vars = match &args.input_var {
        Some(s) => parse_p_free_list(s)?,
        None => vec![],
    };
    let method = args.method.unwrap_or_else(|| {
        Method::of(
            &model.info().net,
            &McConfig {
                samples: args.samples,
                p: 0.5,
                placement: args.placement,
            },
        )
    });
    if let Some(warning) = crate::fingerprint::check(&args.model, &args.data, args.other_dataset)? {
        eprintln!("{warning}");
    }
    let ds = args.layout.load(&args.data)?;
    let split = model.split()?;
    let mut idx = ds.indices_of(&split.val)?;
    if args.max_images > 0 {
        idx.truncate(args.max_images);
    }
    let points = ps.len() * input_vars.len().max(1);
    let bar = ProgressBar::new(points as u64);
    bar.set_style(ProgressStyle::with_template(
        "tune σ0² × p_MC [{bar:30}] {pos}/{len}  eta {eta}",
    )?);
    let spec = MethodTuneSpec {
        method,
        ps,
        samples: args.samples,
        input_vars,
        seed: args.seed,
    };
    let t = estimator::tune_method(&model, &ds, &idx, &spec, |k, _| bar.set_position(k as u64))?;
    bar.finish_and_clear();
    let mut csv = String::from(
        "p,nll,nll_x,nll_yaw,mae_x_mm,mae_yaw_deg,mean_sigma_x_mm,mean_sigma_yaw_deg,input_var\n",
    );
    for j in &t.rows {
        let r = &j.row;
        csv.push_str(&format!(
            "{:.4},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:e}\n",
            r.p,
            r.nll,
            r.nll_x,
            r.nll_yaw,
            r.mae_x_mm,
            r.mae_yaw_deg,
            r.mean_sigma_x_mm,
            r.mean_sigma_yaw_deg,
            j.input_var
        ));
    }
    crate::io::write_atomic(&args.model.join("tune.csv"), csv.as_bytes())?;
    let best = t.best.row;
    let rows: Vec<TuneRow> = t
        .rows
        .iter()
        .filter(|r| r.input_var == t.best.input_var)
        .map(|r| r.row)
        .collect();
    let pmax = rows.iter().map(|r| r.p).fold(f64::NEG_INFINITY, f64::max);
    if rows.len() > 1 && best.p >= pmax {
        eprintln!("warning: the best p_MC is the largest one swept ({pmax}); widen --p");
    }
    crate::plot::plot_tuning(&rows, best.p, &args.model.join("tune.png"))?;
    write_tuned(&args.model, &t.tuned())?;
    Ok(TuneReport {
        best,
        samples: t.mc.samples,
        placement: t.mc.placement,
        images: idx.len(),
        mc_json: args.model.join("mc.json"),
        method,
        input_var: t.best.input_var,
        var_scale: t.var_scale,
        nll_recalibrated: t.nll_recalibrated,
    })
}

/// Refuse a comma list of more than [`MAX_SWEEP_VALUES`] values before it is split.
fn count_at_most(s: &str, flag: &str) -> Result<()> {
    let n = s.matches(',').count() + 1;
    if n > MAX_SWEEP_VALUES {
        return Err(StageError::Flag(format!(
            "{flag}: {n} values is more than the cap of {MAX_SWEEP_VALUES}"
        )));
    }
    Ok(())
}

/// A comma list of non-negative numbers (σ0² values).
fn parse_p_free_list(s: &str) -> Result<Vec<f64>> {
    count_at_most(s, "--input-var")?;
    let v = s
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f64>()
                .map_err(|source| StageError::NotANumber {
                    text: t.to_string(),
                    source,
                })
        })
        .collect::<Result<Vec<f64>>>()?;
    if v.is_empty() || v.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
        return Err(StageError::Flag(format!(
            "--input-var '{s}': need a comma list of values ≥ 0"
        )));
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_p_sweep_past_the_cap_is_refused_before_it_is_built() {
        // Issue 38: `tune --p 0:0.99:1e-9` built a 7.92 GB list before anything else.
        let e = parse_p_list("0:0.99:1e-9").unwrap_err().to_string();
        assert!(e.contains("--p") && e.contains("cap of 1000"), "{e}");
        let many = vec!["0.1"; 1001].join(",");
        let e = parse_p_list(&many).unwrap_err().to_string();
        assert!(e.contains("1001 values"), "{e}");
        assert_eq!(parse_p_list("0:0.5:0.25").unwrap(), vec![0.0, 0.25, 0.5]);
        let e = parse_p_free_list(&many).unwrap_err().to_string();
        assert!(e.contains("--input-var"), "{e}");
    }
}
