//! Every plot the bench draws (plotters, bitmap backend): trajectories over their contour
//! (paper Figs. 7–8) and an experiment summary, written atomically as PNG; the offline
//! evaluation's ordered predictions and σ profile (paper Fig. 4); the p_MC tuning curve
//! (paper Fig. 6); the uncertainty-quality curves (sparsification, reliability).

use crate::evaluate::Ordered;
use crate::io::write_atomic;
use estimator::TuneRow;
use plotters::prelude::*;
use shapes::{Contour, Point2};
use std::path::Path;
use thiserror::Error;

/// A plot could not be drawn or written.
#[derive(Debug, Error)]
pub enum PlotError {
    #[error("plot {path}: {message}")]
    Draw { path: String, message: String },
    #[error("plot {path}: nothing to plot ({what})")]
    Empty { path: String, what: String },
    #[error("plot {path}: {source}")]
    Write {
        path: String,
        #[source]
        source: crate::io::IoError,
    },
}

impl From<crate::io::IoError> for PlotError {
    fn from(source: crate::io::IoError) -> Self {
        PlotError::Write {
            path: source.path.display().to_string(),
            source,
        }
    }
}

fn draw_err(path: &Path, e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Colours for successive series (the contour is drawn in black).
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(23, 190, 207),
];

fn encode_and_write(path: &Path, buf: Vec<u8>, w: u32, h: u32) -> Result<(), PlotError> {
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| draw_err(path, "bad buffer"))?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| draw_err(path, e))?;
    write_atomic(path, &png).map_err(|source| PlotError::Write {
        path: path.display().to_string(),
        source,
    })
}

/// Draw `contour` and each labelled trajectory (sensor positions, mm) on one square plot
/// with equal axes, and write it as a PNG at `path`. An empty trajectory is skipped.
pub fn plot_trajectories(
    contour: &dyn Contour,
    runs: &[(&str, &[Point2<f64>])],
    path: &Path,
) -> Result<(), PlotError> {
    plot_trajectories_titled(contour, runs, path, contour.name())
}

/// [`plot_trajectories`] with a caption.
pub fn plot_trajectories_titled(
    contour: &dyn Contour,
    runs: &[(&str, &[Point2<f64>])],
    path: &Path,
    title: &str,
) -> Result<(), PlotError> {
    let outline = contour.polyline(720);
    let all = outline
        .iter()
        .chain(runs.iter().flat_map(|(_, t)| t.iter()))
        .filter(|p| p.x.is_finite() && p.y.is_finite());
    let (mut lo, mut hi) = (
        Point2::new(f64::MAX, f64::MAX),
        Point2::new(f64::MIN, f64::MIN),
    );
    for p in all {
        lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
        hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
    }
    if lo.x > hi.x {
        return Err(PlotError::Empty {
            path: path.display().to_string(),
            what: "no finite points".into(),
        });
    }
    // Equal axes: a square window around the centre, 5 % margin.
    let c = Point2::new((lo.x + hi.x) / 2.0, (lo.y + hi.y) / 2.0);
    let half = ((hi.x - lo.x).max(hi.y - lo.y) / 2.0 * 1.05).max(1.0);
    let (w, h) = (800u32, 860u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
        let build = |hx: f64, hy: f64| {
            ChartBuilder::on(&root)
                .caption(title, ("sans-serif", 24))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(50)
                .build_cartesian_2d(c.x - hx..c.x + hx, c.y - hy..c.y + hy)
        };
        // Equal scales: measure the plotting area once, then widen the longer side's range.
        let (pw, ph) = build(half, half)
            .map_err(|e| draw_err(path, e))?
            .plotting_area()
            .dim_in_pixel();
        let (pw, ph) = (pw.max(1) as f64, ph.max(1) as f64);
        let (hx, hy) = if pw >= ph {
            (half * pw / ph, half)
        } else {
            (half, half * ph / pw)
        };
        root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
        let mut chart = build(hx, hy).map_err(|e| draw_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("x (mm)")
            .y_desc("y (mm)")
            .disable_mesh()
            .draw()
            .map_err(|e| draw_err(path, e))?;
        let mut closed: Vec<(f64, f64)> = outline.iter().map(|p| (p.x, p.y)).collect();
        if let Some(&first) = closed.first() {
            closed.push(first);
        }
        chart
            .draw_series(LineSeries::new(closed, BLACK.stroke_width(2)))
            .map_err(|e| draw_err(path, e))?
            .label("contour")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        for (i, (label, traj)) in runs.iter().enumerate() {
            if traj.is_empty() {
                continue;
            }
            let colour = PALETTE[i % PALETTE.len()];
            let pts: Vec<(f64, f64)> = traj
                .iter()
                .filter(|p| p.x.is_finite() && p.y.is_finite())
                .map(|p| (p.x, p.y))
                .collect();
            chart
                .draw_series(LineSeries::new(pts, colour.stroke_width(1)))
                .map_err(|e| draw_err(path, e))?
                .label(*label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| draw_err(path, e))?;
        root.present().map_err(|e| draw_err(path, e))?;
    }
    encode_and_write(path, buf, w, h)
}

/// A servo lap against arc length: the raw x and yaw errors with ±σ, and the press depth
/// with the release events marked (`lap.png` of a simulated run). Steps without an estimate
/// or truth leave gaps in the error panels.
pub fn plot_lap(
    records: &[controller::ServoRecord],
    physics: &[Option<crate::backend::FramePhysics>],
    path: &Path,
    title: &str,
) -> Result<(), PlotError> {
    type Series = Vec<(f64, f64)>;
    let (mut ex, mut sx, mut ey, mut sy): (Series, Series, Series, Series) = Default::default();
    let (mut depth, mut events): (Series, Series) = Default::default();
    for (k, r) in records.iter().enumerate() {
        let s = r.progress_mm;
        if let (Some(m), Some(t)) = (r.raw, r.true_edge) {
            ex.push((s, m.x_mm - t.x_mm));
            sx.push((s, m.var_x_mm2.max(0.0).sqrt()));
            ey.push((s, shapes::wrap_deg(m.yaw_deg - t.yaw_deg)));
            sy.push((s, m.var_yaw_deg2.max(0.0).sqrt()));
        }
        if let Some(Some(p)) = physics.get(k) {
            depth.push((s, p.press_depth_mm));
            if p.release_event {
                events.push((s, p.press_depth_mm));
            }
        }
    }
    let all = ex.iter().chain(&depth).map(|p| p.0);
    let (x0, x1) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if !x0.is_finite() {
        return Err(PlotError::Empty {
            path: path.display().to_string(),
            what: "no errors or depths".into(),
        });
    }
    let x1 = x1.max(x0 + 1e-6);
    let range = |v: &[&Series], sym: bool| {
        let (lo, hi) = v
            .iter()
            .flat_map(|s| s.iter().map(|p| p.1))
            .filter(|y| y.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
                (a.min(y), b.max(y))
            });
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
        let (lo, hi) = if sym {
            let m = lo.abs().max(hi.abs()).max(1e-6);
            (-m, m)
        } else {
            (lo, hi.max(lo + 1e-3))
        };
        let pad = 0.05 * (hi - lo);
        (lo - pad)..(hi + pad)
    };
    let neg = |v: &Series| -> Series { v.iter().map(|&(s, y)| (s, -y)).collect() };
    let (w, h) = (1000u32, 900u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
        let root = root
            .titled(title, ("sans-serif", 22))
            .map_err(|e| draw_err(path, e))?;
        let panels = root.split_evenly((3, 1));
        let err_panels: [(&str, &Series, &Series); 2] = [
            ("raw x error (mm), ±σ", &ex, &sx),
            ("raw yaw error (deg), ±σ", &ey, &sy),
        ];
        for (area, (name, e, sd)) in panels.iter().zip(err_panels) {
            let nsd = neg(sd);
            let mut chart = ChartBuilder::on(area)
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(55)
                .build_cartesian_2d(x0..x1, range(&[e, sd, &nsd], true))
                .map_err(|e| draw_err(path, e))?;
            chart
                .configure_mesh()
                .y_desc(name)
                .draw()
                .map_err(|e| draw_err(path, e))?;
            chart
                .draw_series(LineSeries::new(
                    e.iter().copied(),
                    PALETTE[0].stroke_width(1),
                ))
                .map_err(|e| draw_err(path, e))?
                .label("error")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], PALETTE[0]));
            for band in [sd, &nsd] {
                chart
                    .draw_series(LineSeries::new(
                        band.iter().copied(),
                        PALETTE[1].stroke_width(1),
                    ))
                    .map_err(|e| draw_err(path, e))?;
            }
            for &(s, _) in &events {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(s, range(&[e], true).start), (s, range(&[e], true).end)],
                        BLACK.mix(0.15),
                    )))
                    .map_err(|e| draw_err(path, e))?;
            }
        }
        let mut chart = ChartBuilder::on(&panels[2])
            .margin(8)
            .x_label_area_size(35)
            .y_label_area_size(55)
            .build_cartesian_2d(x0..x1, range(&[&depth], false))
            .map_err(|e| draw_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("arc length (mm)")
            .y_desc("press depth (mm)")
            .draw()
            .map_err(|e| draw_err(path, e))?;
        chart
            .draw_series(LineSeries::new(
                depth.iter().copied(),
                PALETTE[2].stroke_width(2),
            ))
            .map_err(|e| draw_err(path, e))?
            .label("press depth")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], PALETTE[2]));
        chart
            .draw_series(events.iter().map(|&p| Circle::new(p, 3, BLACK.filled())))
            .map_err(|e| draw_err(path, e))?
            .label(format!("release event ({})", events.len()))
            .legend(|(x, y)| Circle::new((x + 10, y), 3, BLACK.filled()));
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| draw_err(path, e))?;
        root.present().map_err(|e| draw_err(path, e))?;
    }
    encode_and_write(path, buf, w, h)
}

/// One bar of a summary plot: a group label (e.g. `disk / kalman`), the mean of a metric
/// over the runs in the group, and its min and max.
#[derive(Debug, Clone, PartialEq)]
pub struct SummaryBar {
    pub label: String,
    pub mean: f64,
    pub min: f64,
    pub max: f64,
}

/// Two bar panels side by side (e.g. S100 and mean contour distance per group), with
/// min–max whiskers, written as a PNG at `path`.
pub fn plot_summary(
    panels: &[(&str, &[SummaryBar])],
    path: &Path,
    title: &str,
) -> Result<(), PlotError> {
    if panels.iter().all(|(_, b)| b.is_empty()) {
        return Err(PlotError::Empty {
            path: path.display().to_string(),
            what: "no finished runs with metrics".into(),
        });
    }
    let n = panels.len().max(1) as u32;
    // Labels that would overlap side by side are drawn upright, in a taller label area.
    let most = panels.iter().map(|(_, b)| b.len()).max().unwrap_or(0);
    let longest = panels
        .iter()
        .flat_map(|(_, b)| b.iter().map(|b| b.label.chars().count()))
        .max()
        .unwrap_or(0);
    let upright = most * (longest * 7 + 6) > 440;
    let label_area = if upright {
        (longest as u32 * 6 + 20).min(320)
    } else {
        40
    };
    let (w, h) = (520 * n, 480 + label_area);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
        let root = root
            .titled(title, ("sans-serif", 22))
            .map_err(|e| draw_err(path, e))?;
        let areas = root.split_evenly((1, n as usize));
        for (area, (name, bars)) in areas.iter().zip(panels) {
            if bars.is_empty() {
                continue;
            }
            let top = bars
                .iter()
                .map(|b| b.max.max(b.mean))
                .filter(|v| v.is_finite())
                .fold(0.0f64, f64::max);
            let top = if top > 0.0 { top * 1.1 } else { 1.0 };
            let labels: Vec<String> = bars.iter().map(|b| b.label.clone()).collect();
            let mut chart = ChartBuilder::on(area)
                .caption(*name, ("sans-serif", 18))
                .margin(10)
                .x_label_area_size(label_area)
                .y_label_area_size(55)
                .build_cartesian_2d((0..bars.len() - 1).into_segmented(), 0.0..top)
                .map_err(|e| draw_err(path, e))?;
            // Upright labels are drawn below, one text per bar: the mesh centres rotated
            // labels on the axis line.
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_label_style(("sans-serif", 12))
                .x_labels(bars.len())
                .x_label_formatter(&|v| match v {
                    SegmentValue::CenterOf(i) if !upright => {
                        labels.get(*i).cloned().unwrap_or_default()
                    }
                    _ => String::new(),
                })
                .draw()
                .map_err(|e| draw_err(path, e))?;
            if upright {
                let (bx, by) = area.get_base_pixel();
                let font = ("sans-serif", 12)
                    .into_font()
                    .transform(FontTransform::Rotate90);
                for (i, label) in labels.iter().enumerate() {
                    let (x, y) = chart.backend_coord(&(SegmentValue::CenterOf(i), 0.0));
                    area.draw(&Text::new(
                        label.clone(),
                        (x - bx + 6, y - by + 8),
                        font.clone(),
                    ))
                    .map_err(|e| draw_err(path, e))?;
                }
            }
            for (i, b) in bars.iter().enumerate() {
                let colour = PALETTE[i % PALETTE.len()];
                if b.mean.is_finite() {
                    let mut r = Rectangle::new(
                        [
                            (SegmentValue::Exact(i), 0.0),
                            (SegmentValue::Exact(i + 1), b.mean),
                        ],
                        colour.filled(),
                    );
                    r.set_margin(0, 0, 8, 8);
                    chart
                        .draw_series(std::iter::once(r))
                        .map_err(|e| draw_err(path, e))?;
                }
                if b.min.is_finite() && b.max.is_finite() {
                    chart
                        .draw_series(std::iter::once(PathElement::new(
                            vec![
                                (SegmentValue::CenterOf(i), b.min),
                                (SegmentValue::CenterOf(i), b.max),
                            ],
                            BLACK.stroke_width(2),
                        )))
                        .map_err(|e| draw_err(path, e))?;
                }
            }
        }
        root.present().map_err(|e| draw_err(path, e))?;
    }
    encode_and_write(path, buf, w, h)
}

// ---------------------------------------------------------------------------------------
// Offline evaluation (paper Fig. 4), drawn by plotters into a temporary file.

/// A plotters error on the plot `path`, for `map_err` (the error type inferred at each use).
fn at<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> PlotError + '_ {
    move |x| draw_err(path, x)
}

/// A plot that plotters writes itself: drawn by `draw` into the temporary file it is handed
/// (its extension kept, so plotters still writes a PNG), then renamed to `path` by the
/// bench's one atomic write.
fn draw_file(
    path: &Path,
    draw: impl FnOnce(&Path) -> Result<(), PlotError>,
) -> Result<(), PlotError> {
    atomic_file::write_with(path, atomic_file::Durability::Synced, draw)
}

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
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(at(path))?;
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

// ---------------------------------------------------------------------------------------
// p_MC tuning (paper Fig. 6), drawn straight to the file.

/// NLL and MAE against p_MC, the chosen p marked (paper Fig. 6).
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

// ---------------------------------------------------------------------------------------
// Uncertainty quality (estimator::quality), drawn by plotters into a temporary file.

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
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(at(path))?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use shapes::Disk;

    #[test]
    fn writes_a_trajectory_png() -> Result<(), Box<dyn std::error::Error>> {
        let dir = tempfile::tempdir()?;
        let disk = Disk::default();
        let a: Vec<Point2<f64>> = disk.polyline(100).iter().map(|p| p * 1.02).collect();
        let b: Vec<Point2<f64>> = disk.polyline(50);
        let path = dir.path().join("t.png");
        plot_trajectories(&disk, &[("raw", &a), ("kalman", &b), ("empty", &[])], &path)?;
        let img = image::open(&path)?.to_rgb8();
        assert_eq!(img.dimensions(), (800, 860));
        // Something other than white was drawn.
        assert!(img.pixels().any(|p| p.0 != [255, 255, 255]));
        Ok(())
    }

    #[test]
    fn writes_a_summary_png_and_refuses_nothing() -> Result<(), Box<dyn std::error::Error>> {
        let dir = tempfile::tempdir()?;
        let bars = vec![
            SummaryBar {
                label: "disk/none".into(),
                mean: 90.0,
                min: 88.0,
                max: 92.0,
            },
            SummaryBar {
                label: "disk/kalman".into(),
                mean: 96.0,
                min: 95.0,
                max: 97.0,
            },
        ];
        let path = dir.path().join("s.png");
        plot_summary(&[("S100 (%)", &bars), ("distance (mm)", &bars)], &path, "x")?;
        assert!(image::open(&path)?.width() == 1040);
        plot_summary(&[("one bar", &bars[..1])], &dir.path().join("one.png"), "x")?;
        let e = plot_summary(&[("S100", &[])], &dir.path().join("e.png"), "x");
        assert!(matches!(e, Err(PlotError::Empty { .. })));
        Ok(())
    }

    /// The plots plotters writes itself go through the atomic write: a finished PNG under
    /// the final name, no temporary left, and a failure that names the plot's own path
    /// (they used to draw straight to the path and report "plot: ..." without it).
    #[test]
    fn file_plots_are_atomic_and_their_errors_name_the_path(
    ) -> Result<(), Box<dyn std::error::Error>> {
        let dir = tempfile::tempdir()?;
        let rows: Vec<TuneRow> = [0.1, 0.2]
            .iter()
            .map(|&p| TuneRow {
                p,
                nll: 1.0 - p,
                nll_x: 0.5,
                nll_yaw: 0.5,
                mae_x_mm: 0.3,
                mae_yaw_deg: 3.0,
                mean_sigma_x_mm: 0.3,
                mean_sigma_yaw_deg: 3.0,
            })
            .collect();
        let path = dir.path().join("tune.png");
        plot_tuning(&rows, 0.2, &path)?;
        assert_eq!(image::open(&path)?.width(), 1000);
        let names: Vec<String> = std::fs::read_dir(dir.path())?
            .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()))
            .collect::<Result<_, _>>()?;
        assert_eq!(names, ["tune.png"]);
        // A folder where the plot should go: refused, naming it, nothing left behind.
        let blocked = dir.path().join("blocked.png");
        std::fs::create_dir(&blocked)?;
        let e = plot_tuning(&rows, 0.2, &blocked).unwrap_err().to_string();
        assert!(e.contains(&blocked.display().to_string()), "{e}");
        let empty = estimator::quality::ParamQuality {
            n: 0,
            mae: 0.0,
            mean_sigma: 0.0,
            spearman: 0.0,
            ause: 0.0,
            sparsification: Vec::new(),
            oracle: Vec::new(),
            reliability: Vec::new(),
            coverage_1sigma: 0.0,
            coverage_2sigma: 0.0,
            nll: 0.0,
            nll_constant_sigma: 0.0,
            constant_var: 0.0,
            mae_by_decile: Vec::new(),
            decile_ratio: 0.0,
        };
        let bad = dir.path().join("rel.png");
        let e = plot_sparsification(&empty, &empty, &bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains(&bad.display().to_string()), "{e}");
        assert!(!bad.exists() && !atomic_file::temp_path_keeping_extension(&bad).exists());
        Ok(())
    }
}
