//! The `tune` stage: sweep the MC-dropout rate p_MC on the validation split by Gaussian
//! NLL (paper Fig. 6), write MODEL_DIR/tune.csv and tune.png, store the best p in mc.json.
//!
//! The NLL is the true Gaussian NLL per sample (x in mm plus yaw in degrees, nats); the
//! reference implementation passes the variance as the standard deviation, which we do not.

use crate::error::{Result, StageError};
use estimator::tune::{best_row, write_tuned};
use estimator::{Dataset, DropoutPlacement, McConfig, Model, TuneRow, TuneSpec, TunedMc};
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
    /// p_MC values: START:STOP:STEP (inclusive) or a comma list. The default reaches past
    /// the paper's 0–0.5 because head-only dropout over 8192 hidden units needs a high rate
    /// before its spread matches the errors (measured optimum ≈ 0.85 on a 10k dataset).
    #[arg(long, default_value = "0.0:0.95:0.01")]
    pub p: String,
    /// MC samples per prediction.
    #[arg(long, default_value_t = 13)]
    pub samples: usize,
    /// Dropout placement: head_only or every_block.
    #[arg(long, default_value = "head_only")]
    pub placement: DropoutPlacement,
    /// Seed of the dropout masks (the same for every p).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use at most this many validation images (0 = all).
    #[arg(long, default_value_t = 0)]
    pub max_images: usize,
}

/// Parse `a:b:s` (inclusive) or `p1,p2,...`.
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
        if st.is_nan() || st <= 0.0 || b < a {
            return Err(StageError::Flag(format!(
                "--p '{s}': need STEP > 0 and STOP ≥ START"
            )));
        }
        let n = ((b - a) / st + 1e-9).floor() as usize;
        (0..=n)
            .map(|i| ((a + i as f64 * st) * 1e9).round() / 1e9)
            .collect()
    } else {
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
}

impl std::fmt::Display for TuneReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "best p_MC = {:.3} ({} samples, {}): NLL {:.3}, MAE x {:.3} mm, yaw {:.2}° on {} validation images; wrote {}",
            self.best.p,
            self.samples,
            self.placement,
            self.best.nll,
            self.best.mae_x_mm,
            self.best.mae_yaw_deg,
            self.images,
            self.mc_json.display()
        )
    }
}

/// Sweep p_MC as `args` say, write `tune.csv`, `tune.png` and `mc.json` into the model folder.
pub fn tune(args: &TuneOptions) -> Result<TuneReport> {
    crate::train::quiet_candle_threads();
    let ps = parse_p_list(&args.p)?;
    McConfig::new(args.samples, ps[0], args.placement)?;
    let model = Model::load(&args.model)?;
    let ds = Dataset::load(&args.data)?;
    let split = model.split()?;
    let mut idx = ds.indices_of(&split.val)?;
    if args.max_images > 0 {
        idx.truncate(args.max_images);
    }
    let bar = ProgressBar::new(ps.len() as u64);
    bar.set_style(ProgressStyle::with_template(
        "tune p_MC [{bar:30}] {pos}/{len}  eta {eta}",
    )?);
    let spec = TuneSpec {
        ps,
        samples: args.samples,
        placement: args.placement,
        seed: args.seed,
    };
    let rows = estimator::tune(&model, &ds, &idx, &spec, |k, _| bar.set_position(k as u64))?;
    bar.finish_and_clear();
    let mut csv = String::from(
        "p,nll,nll_x,nll_yaw,mae_x_mm,mae_yaw_deg,mean_sigma_x_mm,mean_sigma_yaw_deg\n",
    );
    for r in &rows {
        csv.push_str(&format!(
            "{:.4},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5}\n",
            r.p,
            r.nll,
            r.nll_x,
            r.nll_yaw,
            r.mae_x_mm,
            r.mae_yaw_deg,
            r.mean_sigma_x_mm,
            r.mean_sigma_yaw_deg
        ));
    }
    crate::io::write_atomic(&args.model.join("tune.csv"), csv.as_bytes())?;
    let best = best_row(&rows).ok_or(StageError::NoFiniteNll)?;
    let pmax = rows.iter().map(|r| r.p).fold(f64::NEG_INFINITY, f64::max);
    if rows.len() > 1 && best.p >= pmax {
        eprintln!("warning: the best p_MC is the largest one swept ({pmax}); widen --p");
    }
    crate::plot::plot_tuning(&rows, best.p, &args.model.join("tune.png"))?;
    let tuned = TunedMc::new(
        McConfig::new(args.samples, best.p, args.placement)?,
        best.nll,
    );
    write_tuned(&args.model, &tuned)?;
    Ok(TuneReport {
        best,
        samples: args.samples,
        placement: args.placement,
        images: idx.len(),
        mc_json: args.model.join("mc.json"),
    })
}
