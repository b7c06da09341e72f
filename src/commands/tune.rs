//! `tactile-bench tune`: sweep the MC-dropout rate p_MC on the validation split by Gaussian
//! NLL (paper Fig. 6), write MODEL_DIR/tune.csv and tune.png, store the best p in mc.json.
//!
//! The NLL is the true Gaussian NLL per sample (x in mm plus yaw in degrees, nats); the
//! reference implementation passes the variance as the standard deviation, which we do not.

use anyhow::{bail, Context, Result};
use estimator::tune::{best_row, write_tuned};
use estimator::{Dataset, DropoutPlacement, McConfig, Model, TuneRow, TuneSpec, TunedMc};
use indicatif::{ProgressBar, ProgressStyle};
use plotters::prelude::*;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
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
pub fn parse_p_list(s: &str) -> Result<Vec<f64>> {
    let num = |t: &str| -> Result<f64> {
        t.trim()
            .parse::<f64>()
            .with_context(|| format!("--p: '{t}' is not a number"))
    };
    let v: Vec<f64> = if s.contains(':') {
        let f: Vec<&str> = s.split(':').collect();
        if f.len() != 3 {
            bail!("--p '{s}': expected START:STOP:STEP");
        }
        let (a, b, st) = (num(f[0])?, num(f[1])?, num(f[2])?);
        if st.is_nan() || st <= 0.0 || b < a {
            bail!("--p '{s}': need STEP > 0 and STOP ≥ START");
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
        bail!("--p '{s}': no values");
    }
    Ok(v)
}

pub fn run(args: Args) -> Result<()> {
    crate::commands::train::quiet_candle_threads();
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
    bar.set_style(
        ProgressStyle::with_template("tune p_MC [{bar:30}] {pos}/{len}  eta {eta}")
            .map_err(|e| anyhow::anyhow!("progress template: {e}"))?,
    );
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
    crate::fsutil::write_atomic(&args.model.join("tune.csv"), csv.as_bytes())?;
    let best = best_row(&rows).context("every p gave a non-finite NLL")?;
    let pmax = rows.iter().map(|r| r.p).fold(f64::NEG_INFINITY, f64::max);
    if rows.len() > 1 && best.p >= pmax {
        eprintln!("warning: the best p_MC is the largest one swept ({pmax}); widen --p");
    }
    plot(&rows, best.p, &args.model.join("tune.png"))?;
    let tuned = TunedMc::new(
        McConfig::new(args.samples, best.p, args.placement)?,
        best.nll,
    );
    write_tuned(&args.model, &tuned)?;
    println!(
        "best p_MC = {:.3} ({} samples, {}): NLL {:.3}, MAE x {:.3} mm, yaw {:.2}° on {} validation images; wrote {}",
        best.p,
        args.samples,
        args.placement,
        best.nll,
        best.mae_x_mm,
        best.mae_yaw_deg,
        idx.len(),
        args.model.join("mc.json").display()
    );
    Ok(())
}

fn plot(rows: &[TuneRow], best_p: f64, path: &Path) -> Result<()> {
    let root = BitMapBackend::new(path, (1000, 420)).into_drawing_area();
    root.fill(&WHITE)?;
    let (l, r) = root.split_horizontally(500);
    let pmax = rows.iter().map(|r| r.p).fold(0.0, f64::max).max(1e-3);
    let series: [(&str, Vec<(f64, f64)>); 1] = [(
        "NLL (nats / sample)",
        rows.iter().map(|r| (r.p, r.nll)).collect(),
    )];
    draw_panel(&l, "NLL vs p_MC", &series, pmax, Some(best_p))?;
    let mae: [(&str, Vec<(f64, f64)>); 2] = [
        (
            "MAE x (mm)",
            rows.iter().map(|r| (r.p, r.mae_x_mm)).collect(),
        ),
        (
            "MAE yaw / 10 (deg)",
            rows.iter().map(|r| (r.p, r.mae_yaw_deg / 10.0)).collect(),
        ),
    ];
    draw_panel(&r, "MAE vs p_MC", &mae, pmax, Some(best_p))?;
    root.present()?;
    Ok(())
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    series: &[(&str, Vec<(f64, f64)>)],
    xmax: f64,
    mark: Option<f64>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let ys = series
        .iter()
        .flat_map(|s| s.1.iter().map(|p| p.1))
        .filter(|v| v.is_finite());
    let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    let (lo, hi) = if lo.is_finite() {
        (lo, hi.max(lo + 1e-6))
    } else {
        (0.0, 1.0)
    };
    // Keep the interesting part visible: NLL at p → 0 is orders of magnitude higher.
    let hi = hi.min(lo + 4.0 * lo.abs() + 5.0);
    let pad = 0.05 * (hi - lo);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..xmax, (lo - pad)..(hi + pad))
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("p_MC")
        .draw()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let colours = [BLUE, RED, GREEN];
    for (k, (name, pts)) in series.iter().enumerate() {
        let c = colours[k % 3];
        chart
            .draw_series(LineSeries::new(
                // Points above the axis are left out (plotters would pin them to its top).
                pts.iter().copied().filter(|p| p.1 <= hi + pad),
                c.stroke_width(2),
            ))
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], c));
    }
    if let Some(p) = mark {
        chart
            .draw_series(LineSeries::new(
                vec![(p, lo - pad), (p, hi + pad)],
                BLACK.mix(0.4),
            ))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}
