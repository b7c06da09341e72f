//! `tactile-bench evaluate`: offline evaluation on the model's test split (paper Fig. 4).
//!
//! Predictions (ADF + MC dropout with the tuned settings) are ordered by ground truth, one
//! parameter at a time, and fed through a 1-D Kalman filter (`controller::KalmanFilter1d`,
//! process variance Q per step, measurement variance = the network's variance). Writes
//! OUT_DIR/offline.json, predictions.csv, offline_x.png, offline_yaw.png, sigma_vs_label.png.
//!
//! offline.json: `mae_x_mm`, `mae_yaw_deg` (raw), `*_filtered`, `nll` (mean Gaussian NLL
//! per sample, x in mm + yaw in degrees, nats), `coverage_1sigma` / `coverage_2sigma`
//! (fraction of the 2·N errors within 1σ / 2σ, both parameters pooled; expected 0.683 /
//! 0.954), plus per-parameter coverage and the MC settings used.

use anyhow::Result;
use controller::KalmanFilter1d;
use estimator::{Dataset, Model, PosePrediction};
use plotters::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Model folder (trained, ideally tuned).
    #[arg(long)]
    pub model: PathBuf,
    /// The dataset the model was trained on (its test split is used).
    #[arg(long)]
    pub data: PathBuf,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Kalman process variance for x, mm² per step (paper 0.1).
    #[arg(long, default_value_t = 0.1)]
    pub q_x: f64,
    /// Kalman process variance for yaw, deg² per step (paper 1).
    #[arg(long, default_value_t = 1.0)]
    pub q_yaw: f64,
    #[command(flatten)]
    pub mc: super::predict::McArgs,
}

/// The numbers of `offline.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Offline {
    pub mae_x_mm: f64,
    pub mae_yaw_deg: f64,
    pub mae_x_mm_filtered: f64,
    pub mae_yaw_deg_filtered: f64,
    pub nll: f64,
    pub coverage_1sigma: f64,
    pub coverage_2sigma: f64,
    pub coverage_1sigma_x: f64,
    pub coverage_2sigma_x: f64,
    pub coverage_1sigma_yaw: f64,
    pub coverage_2sigma_yaw: f64,
    pub n_test: usize,
    pub mc_samples: usize,
    pub p_mc: f64,
    pub placement: String,
    pub q_x_mm2: f64,
    pub q_yaw_deg2: f64,
}

/// One parameter's ordered sequence: (truth, prediction, variance, filtered).
struct Ordered {
    truth: Vec<f64>,
    pred: Vec<f64>,
    var: Vec<f64>,
    filt: Vec<f64>,
}

fn order_and_filter(truth: &[f64], pred: &[f64], var: &[f64], q: f64) -> Ordered {
    let mut idx: Vec<usize> = (0..truth.len()).collect();
    idx.sort_by(|&a, &b| truth[a].total_cmp(&truth[b]));
    let mut kf = KalmanFilter1d::new(q);
    let mut o = Ordered {
        truth: vec![],
        pred: vec![],
        var: vec![],
        filt: vec![],
    };
    for i in idx {
        let f = kf
            .step(Some(pred[i]), var[i])
            .map(|s| s.0)
            .unwrap_or(pred[i]);
        o.truth.push(truth[i]);
        o.pred.push(pred[i]);
        o.var.push(var[i]);
        o.filt.push(f);
    }
    o
}

fn mae(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() / a.len().max(1) as f64
}

fn coverage(o: &Ordered, k: f64) -> f64 {
    let n = o.truth.len().max(1) as f64;
    o.truth
        .iter()
        .zip(&o.pred)
        .zip(&o.var)
        .filter(|((t, p), v)| (*t - *p).abs() <= k * v.sqrt())
        .count() as f64
        / n
}

pub fn run(args: Args) -> Result<()> {
    crate::commands::train::quiet_candle_threads();
    let model = Model::load(&args.model)?;
    let mc = args.mc.resolve(&model)?;
    for (name, q) in [("--q-x", args.q_x), ("--q-yaw", args.q_yaw)] {
        if !(q.is_finite() && q >= 0.0) {
            anyhow::bail!("{name} = {q}: the process variance must be ≥ 0");
        }
    }
    if !model.is_tuned() {
        eprintln!(
            "note: {} is not tuned; using p_MC = {}, n = {}",
            args.model.display(),
            mc.p,
            mc.samples
        );
    }
    let ds = Dataset::load(&args.data)?;
    let idx = ds.indices_of(&model.split()?.test)?;
    let px: Vec<&[u8]> = idx
        .iter()
        .map(|&i| ds.samples[i].pixels.as_slice())
        .collect();
    let preds: Vec<PosePrediction> = model.uncertain(mc, args.mc.seed).predict_pixels(&px)?;
    let tx: Vec<f64> = idx.iter().map(|&i| ds.samples[i].x_mm).collect();
    let ty: Vec<f64> = idx.iter().map(|&i| ds.samples[i].yaw_deg).collect();
    let ox = order_and_filter(
        &tx,
        &preds.iter().map(|p| p.x_mm).collect::<Vec<_>>(),
        &preds.iter().map(|p| p.var_x_mm2).collect::<Vec<_>>(),
        args.q_x,
    );
    let oy = order_and_filter(
        &ty,
        &preds.iter().map(|p| p.yaw_deg).collect::<Vec<_>>(),
        &preds.iter().map(|p| p.var_yaw_deg2).collect::<Vec<_>>(),
        args.q_yaw,
    );
    let nll = preds
        .iter()
        .zip(tx.iter().zip(&ty))
        .map(|(p, (x, y))| estimator::tune::pose_nll(p, *x, *y))
        .sum::<f64>()
        / preds.len().max(1) as f64;
    let off = Offline {
        mae_x_mm: mae(&ox.truth, &ox.pred),
        mae_yaw_deg: mae(&oy.truth, &oy.pred),
        mae_x_mm_filtered: mae(&ox.truth, &ox.filt),
        mae_yaw_deg_filtered: mae(&oy.truth, &oy.filt),
        nll,
        coverage_1sigma: 0.5 * (coverage(&ox, 1.0) + coverage(&oy, 1.0)),
        coverage_2sigma: 0.5 * (coverage(&ox, 2.0) + coverage(&oy, 2.0)),
        coverage_1sigma_x: coverage(&ox, 1.0),
        coverage_2sigma_x: coverage(&ox, 2.0),
        coverage_1sigma_yaw: coverage(&oy, 1.0),
        coverage_2sigma_yaw: coverage(&oy, 2.0),
        n_test: idx.len(),
        mc_samples: mc.samples,
        p_mc: mc.p,
        placement: mc.placement.to_string(),
        q_x_mm2: args.q_x,
        q_yaw_deg2: args.q_yaw,
    };
    std::fs::create_dir_all(&args.out)?;
    crate::fsutil::write_atomic(
        &args.out.join("offline.json"),
        serde_json::to_string_pretty(&off)?.as_bytes(),
    )?;
    let mut csv =
        String::from("sensor_image,x_mm,yaw_deg,pred_x_mm,pred_yaw_deg,sigma_x_mm,sigma_yaw_deg\n");
    for (p, &i) in preds.iter().zip(&idx) {
        let s = &ds.samples[i];
        csv.push_str(&format!(
            "{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4}\n",
            s.name,
            s.x_mm,
            s.yaw_deg,
            p.x_mm,
            p.yaw_deg,
            p.var_x_mm2.sqrt(),
            p.var_yaw_deg2.sqrt()
        ));
    }
    crate::fsutil::write_atomic(&args.out.join("predictions.csv"), csv.as_bytes())?;
    plot_ordered(&ox, "x (mm)", &args.out.join("offline_x.png"))?;
    plot_ordered(&oy, "yaw (deg)", &args.out.join("offline_yaw.png"))?;
    plot_sigma(&ox, &oy, &args.out.join("sigma_vs_label.png"))?;
    println!(
        "test n={}: MAE x {:.3} → {:.3} mm filtered, yaw {:.2} → {:.2}° filtered; NLL {:.3}; coverage 1σ {:.3}, 2σ {:.3}; wrote {}",
        off.n_test,
        off.mae_x_mm,
        off.mae_x_mm_filtered,
        off.mae_yaw_deg,
        off.mae_yaw_deg_filtered,
        off.nll,
        off.coverage_1sigma,
        off.coverage_2sigma,
        args.out.join("offline.json").display()
    );
    Ok(())
}

fn e<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plot: {e}")
}

fn plot_ordered(o: &Ordered, label: &str, path: &Path) -> Result<()> {
    let root = BitMapBackend::new(path, (900, 450)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let n = o.truth.len();
    let lo = o
        .pred
        .iter()
        .zip(&o.var)
        .map(|(p, v)| p - 2.0 * v.sqrt())
        .chain(o.truth.iter().copied())
        .fold(f64::INFINITY, f64::min);
    let hi = o
        .pred
        .iter()
        .zip(&o.var)
        .map(|(p, v)| p + 2.0 * v.sqrt())
        .chain(o.truth.iter().copied())
        .fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() && hi > lo {
        (lo, hi)
    } else {
        (-1.0, 1.0)
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("test predictions ordered by true {label}"),
            ("sans-serif", 20),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(0f64..n.max(1) as f64, lo..hi)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("sample (ordered)")
        .y_desc(label)
        .draw()
        .map_err(e)?;
    chart
        .draw_series((0..n).map(|i| {
            let s = 2.0 * o.var[i].sqrt();
            PathElement::new(
                vec![(i as f64, o.pred[i] - s), (i as f64, o.pred[i] + s)],
                BLUE.mix(0.15),
            )
        }))
        .map_err(e)?
        .label("±2σ")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], BLUE.mix(0.3)));
    chart
        .draw_series((0..n).map(|i| Circle::new((i as f64, o.pred[i]), 2, BLUE.filled())))
        .map_err(e)?
        .label("prediction")
        .legend(|(x, y)| Circle::new((x + 7, y), 3, BLUE.filled()));
    chart
        .draw_series(LineSeries::new(
            (0..n).map(|i| (i as f64, o.filt[i])),
            RED.stroke_width(2),
        ))
        .map_err(e)?
        .label("Kalman filtered")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], RED));
    chart
        .draw_series(LineSeries::new(
            (0..n).map(|i| (i as f64, o.truth[i])),
            BLACK.stroke_width(2),
        ))
        .map_err(e)?
        .label("ground truth")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], BLACK));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

fn plot_sigma(ox: &Ordered, oy: &Ordered, path: &Path) -> Result<()> {
    let root = BitMapBackend::new(path, (1000, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (l, r) = root.split_horizontally(500);
    for (area, o, label) in [(&l, ox, "x (mm)"), (&r, oy, "yaw (deg)")] {
        let xs = (
            o.truth.first().copied().unwrap_or(-1.0),
            o.truth.last().copied().unwrap_or(1.0),
        );
        let xs = if xs.1 > xs.0 {
            xs
        } else {
            (xs.0 - 1.0, xs.0 + 1.0)
        };
        let smax = o.var.iter().map(|v| v.sqrt()).fold(0.0, f64::max).max(1e-6);
        let mut chart = ChartBuilder::on(area)
            .caption(format!("σ vs true {label}"), ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(55)
            .build_cartesian_2d(xs.0..xs.1, 0.0..1.05 * smax)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(label)
            .y_desc("σ")
            .draw()
            .map_err(e)?;
        chart
            .draw_series(
                o.truth
                    .iter()
                    .zip(&o.var)
                    .map(|(t, v)| Circle::new((*t, v.sqrt()), 2, BLUE.filled())),
            )
            .map_err(e)?;
        let err: Vec<(f64, f64)> = o
            .truth
            .iter()
            .zip(&o.pred)
            .map(|(t, p)| (*t, (t - p).abs()))
            .collect();
        chart
            .draw_series(
                err.iter()
                    .map(|&(t, a)| Circle::new((t, a.min(1.05 * smax)), 1, RED.mix(0.5).filled())),
            )
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}
