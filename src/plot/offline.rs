//! The offline evaluation's figures (paper Fig. 4: ordered predictions, σ against the
//! label, the bias profile) and the p_MC tuning curve (paper Fig. 6).

use super::{at, draw_err, draw_file, draw_legend, encode_and_write, PlotError};
use crate::evaluate::Ordered;
use estimator::TuneRow;
use plotters::prelude::*;
use std::path::Path;

/// Test predictions ordered by true value, ±2σ bars, the Kalman-filtered sequence and the
/// ground truth (paper Fig. 4).
pub(crate) fn plot_ordered(o: &Ordered, label: &str, path: &Path) -> Result<(), PlotError> {
    draw_file(path, |file| {
        let root = BitMapBackend::new(file, (900, 450)).into_drawing_area();
        root.fill(&WHITE).map_err(at(path))?;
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
            .map_err(at(path))?;
        chart
            .configure_mesh()
            .x_desc("sample (ordered)")
            .y_desc(label)
            .draw()
            .map_err(at(path))?;
        chart
            .draw_series((0..n).map(|i| {
                let s = 2.0 * o.var[i].sqrt();
                PathElement::new(
                    vec![(i as f64, o.pred[i] - s), (i as f64, o.pred[i] + s)],
                    BLUE.mix(0.15),
                )
            }))
            .map_err(at(path))?
            .label("±2σ")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], BLUE.mix(0.3)));
        chart
            .draw_series((0..n).map(|i| Circle::new((i as f64, o.pred[i]), 2, BLUE.filled())))
            .map_err(at(path))?
            .label("prediction")
            .legend(|(x, y)| Circle::new((x + 7, y), 3, BLUE.filled()));
        chart
            .draw_series(LineSeries::new(
                (0..n).map(|i| (i as f64, o.filt[i])),
                RED.stroke_width(2),
            ))
            .map_err(at(path))?
            .label("Kalman filtered")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], RED));
        chart
            .draw_series(LineSeries::new(
                (0..n).map(|i| (i as f64, o.truth[i])),
                BLACK.stroke_width(2),
            ))
            .map_err(at(path))?
            .label("ground truth")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], BLACK));
        draw_legend(&mut chart, SeriesLabelPosition::UpperLeft, path)?;
        root.present().map_err(at(path))?;
        Ok(())
    })
}

/// Predicted σ and the absolute error against the true value, for x and yaw.
pub(crate) fn plot_sigma(ox: &Ordered, oy: &Ordered, path: &Path) -> Result<(), PlotError> {
    draw_file(path, |file| {
        let root = BitMapBackend::new(file, (1000, 420)).into_drawing_area();
        root.fill(&WHITE).map_err(at(path))?;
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
                .map_err(at(path))?;
            chart
                .configure_mesh()
                .x_desc(label)
                .y_desc("σ")
                .draw()
                .map_err(at(path))?;
            chart
                .draw_series(
                    o.truth
                        .iter()
                        .zip(&o.var)
                        .map(|(t, v)| Circle::new((*t, v.sqrt()), 2, BLUE.filled())),
                )
                .map_err(at(path))?;
            let err: Vec<(f64, f64)> = o
                .truth
                .iter()
                .zip(&o.pred)
                .map(|(t, p)| (*t, (t - p).abs()))
                .collect();
            chart
                .draw_series(
                    err.iter().map(|&(t, a)| {
                        Circle::new((t, a.min(1.05 * smax)), 1, RED.mix(0.5).filled())
                    }),
                )
                .map_err(at(path))?;
        }
        root.present().map_err(at(path))?;
        Ok(())
    })
}

/// The bias profile: the mean signed error (prediction − truth) in bins of the true label,
/// with ± 2 standard errors, x and yaw side by side.
pub(crate) fn plot_bias(
    bx: &[crate::evaluate::BiasBin],
    by: &[crate::evaluate::BiasBin],
    path: &Path,
) -> Result<(), PlotError> {
    let mut buf = vec![0u8; 1000 * 420 * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (1000, 420)).into_drawing_area();
        root.fill(&WHITE).map_err(|x| draw_err(path, x))?;
        let (l, r) = root.split_horizontally(500);
        for (area, bins, label) in [(&l, bx, "x (mm)"), (&r, by, "yaw (deg)")] {
            let ok: Vec<&crate::evaluate::BiasBin> =
                bins.iter().filter(|b| b.mean.is_finite()).collect();
            let xs = match (bins.first(), bins.last()) {
                (Some(a), Some(b)) if b.hi > a.lo => (a.lo, b.hi),
                _ => (-1.0, 1.0),
            };
            let half = |b: &crate::evaluate::BiasBin| {
                if b.se.is_finite() {
                    2.0 * b.se
                } else {
                    0.0
                }
            };
            let ymax = ok
                .iter()
                .map(|b| b.mean.abs() + half(b))
                .fold(0.0, f64::max)
                .max(1e-3)
                * 1.15;
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!("mean signed error vs true {label}"),
                    ("sans-serif", 20),
                )
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(60)
                .build_cartesian_2d(xs.0..xs.1, -ymax..ymax)
                .map_err(|x| draw_err(path, x))?;
            chart
                .configure_mesh()
                .x_desc(label)
                .y_desc("prediction − truth (± 2 SE)")
                .draw()
                .map_err(|x| draw_err(path, x))?;
            chart
                .draw_series(LineSeries::new([(xs.0, 0.0), (xs.1, 0.0)], BLACK.mix(0.4)))
                .map_err(|x| draw_err(path, x))?;
            chart
                .draw_series(ok.iter().map(|b| {
                    let c = 0.5 * (b.lo + b.hi);
                    PathElement::new(
                        vec![(c, b.mean - half(b)), (c, b.mean + half(b))],
                        BLUE.stroke_width(2),
                    )
                }))
                .map_err(|x| draw_err(path, x))?;
            chart
                .draw_series(
                    ok.iter()
                        .map(|b| Circle::new((0.5 * (b.lo + b.hi), b.mean), 4, BLUE.filled())),
                )
                .map_err(|x| draw_err(path, x))?;
        }
        root.present().map_err(|x| draw_err(path, x))?;
    }
    encode_and_write(path, buf, 1000, 420)
}

/// NLL and MAE against p_MC, the chosen p marked (paper Fig. 6).
pub(crate) fn plot_tuning(rows: &[TuneRow], best_p: f64, path: &Path) -> Result<(), PlotError> {
    draw_file(path, |file| {
        let root = BitMapBackend::new(file, (1000, 420)).into_drawing_area();
        root.fill(&WHITE).map_err(at(path))?;
        let (l, r) = root.split_horizontally(500);
        let pmax = rows.iter().map(|r| r.p).fold(0.0, f64::max).max(1e-3);
        let series: [(&str, Vec<(f64, f64)>); 1] = [(
            "NLL (nats / sample)",
            rows.iter().map(|r| (r.p, r.nll)).collect(),
        )];
        draw_panel(&l, "NLL vs p_MC", &series, pmax, Some(best_p), path)?;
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
        draw_panel(&r, "MAE vs p_MC", &mae, pmax, Some(best_p), path)?;
        root.present().map_err(at(path))?;
        Ok(())
    })
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    series: &[(&str, Vec<(f64, f64)>)],
    xmax: f64,
    mark: Option<f64>,
    path: &Path,
) -> Result<(), PlotError>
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
        .map_err(at(path))?;
    chart
        .configure_mesh()
        .x_desc("p_MC")
        .draw()
        .map_err(at(path))?;
    let colours = [BLUE, RED, GREEN];
    for (k, (name, pts)) in series.iter().enumerate() {
        let c = colours[k % 3];
        chart
            .draw_series(LineSeries::new(
                // Points above the axis are left out (plotters would pin them to its top).
                pts.iter().copied().filter(|p| p.1 <= hi + pad),
                c.stroke_width(2),
            ))
            .map_err(at(path))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], c));
    }
    if let Some(p) = mark {
        chart
            .draw_series(LineSeries::new(
                vec![(p, lo - pad), (p, hi + pad)],
                BLACK.mix(0.4),
            ))
            .map_err(at(path))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(at(path))?;
    Ok(())
}
