//! The uncertainty-quality curves (estimator::quality): sparsification against its oracle
//! and reliability diagrams, drawn by plotters into the atomic write's temporary file.

use super::{at, draw_file, draw_legend, PlotError};
use plotters::prelude::*;
use std::path::Path;

/// One panel of line series: (title, x label, y label, series of (name, points)).
type Panel<'a> = (String, &'a str, &'a str, Vec<(&'a str, Vec<(f64, f64)>)>);

fn line_panels(panels: &[Panel], path: &Path) -> Result<(), PlotError> {
    draw_file(path, |file| {
        let root = BitMapBackend::new(file, (1000, 420)).into_drawing_area();
        root.fill(&WHITE).map_err(at(path))?;
        let areas = root.split_evenly((1, panels.len().max(1)));
        let colours = [BLUE, RED, BLACK];
        for (area, (title, xl, yl, series)) in areas.iter().zip(panels) {
            let pts = series
                .iter()
                .flat_map(|s| s.1.iter())
                .filter(|p| p.1.is_finite());
            let (x0, x1, y0, y1) = pts.fold(
                (
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                ),
                |(a, b, c, d), p| (a.min(p.0), b.max(p.0), c.min(p.1), d.max(p.1)),
            );
            if !(x0.is_finite() && y0.is_finite()) {
                return Err(PlotError::Empty {
                    path: path.display().to_string(),
                    what: title.clone(),
                });
            }
            let (x1, y1) = (x1.max(x0 + 1e-9), y1.max(y0 + 1e-9));
            let pad = 0.05 * (y1 - y0);
            let mut chart = ChartBuilder::on(area)
                .caption(title.as_str(), ("sans-serif", 18))
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(55)
                .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
                .map_err(at(path))?;
            chart
                .configure_mesh()
                .x_desc(*xl)
                .y_desc(*yl)
                .draw()
                .map_err(at(path))?;
            for (k, (name, pts)) in series.iter().enumerate() {
                let c = colours[k % colours.len()];
                chart
                    .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
                    .map_err(at(path))?
                    .label(*name)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], c));
            }
            draw_legend(&mut chart, SeriesLabelPosition::UpperLeft, path)?;
        }
        root.present().map_err(at(path))?;
        Ok(())
    })
}

/// Sparsification curves against their oracle for x and yaw (MAE of what remains as the
/// most uncertain fraction is removed), AUSE in the titles.
pub(crate) fn plot_sparsification(
    x: &estimator::quality::ParamQuality,
    yaw: &estimator::quality::ParamQuality,
    path: &Path,
) -> Result<(), PlotError> {
    let curve = |v: &[f64]| -> Vec<(f64, f64)> {
        let n = v.len().max(1) as f64;
        v.iter()
            .enumerate()
            .map(|(k, m)| (k as f64 / n, *m))
            .collect()
    };
    let panel = |q: &estimator::quality::ParamQuality,
                 name: &'static str,
                 unit: &'static str|
     -> Panel<'static> {
        (
            format!("sparsification, {name} (AUSE {:.3})", q.ause),
            "fraction removed (most uncertain first)",
            unit,
            vec![
                ("by σ", curve(&q.sparsification)),
                ("oracle (by |error|)", curve(&q.oracle)),
            ],
        )
    };
    line_panels(
        &[panel(x, "x", "MAE (mm)"), panel(yaw, "yaw", "MAE (deg)")],
        path,
    )
}

/// Reliability diagrams for x and yaw: observed against nominal coverage of μ ± z·σ.
pub(crate) fn plot_reliability(
    x: &estimator::quality::ParamQuality,
    yaw: &estimator::quality::ParamQuality,
    path: &Path,
) -> Result<(), PlotError> {
    let panel = |q: &estimator::quality::ParamQuality, name: &'static str| -> Panel<'static> {
        let mut ideal = vec![(0.0, 0.0)];
        ideal.extend(q.reliability.iter().map(|&(c, _)| (c, c)));
        let mut obs = vec![(0.0, 0.0)];
        obs.extend(q.reliability.iter().copied());
        (
            format!("reliability, {name}"),
            "nominal coverage",
            "observed coverage",
            vec![("observed", obs), ("ideal", ideal)],
        )
    };
    line_panels(&[panel(x, "x"), panel(yaw, "yaw")], path)
}
