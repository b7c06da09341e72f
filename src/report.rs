//! Plots for servo runs and experiments (plotters, bitmap backend, written atomically as
//! PNG): trajectories over their contour (paper Figs. 7–8) and an experiment summary.

use crate::fsutil::write_atomic;
use plotters::prelude::*;
use shapes::{Contour, Point2};
use std::path::Path;
use thiserror::Error;

/// A plot could not be drawn or written.
#[derive(Debug, Error)]
pub enum ReportError {
    #[error("plot {path}: {message}")]
    Draw { path: String, message: String },
    #[error("plot {path}: nothing to plot ({what})")]
    Empty { path: String, what: String },
}

fn draw_err(path: &Path, e: impl std::fmt::Display) -> ReportError {
    ReportError::Draw {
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

fn encode_and_write(path: &Path, buf: Vec<u8>, w: u32, h: u32) -> Result<(), ReportError> {
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| draw_err(path, "bad buffer"))?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| draw_err(path, e))?;
    write_atomic(path, &png).map_err(|e| draw_err(path, format!("{e:#}")))
}

/// Draw `contour` and each labelled trajectory (sensor positions, mm) on one square plot
/// with equal axes, and write it as a PNG at `path`. An empty trajectory is skipped.
pub fn plot_trajectories(
    contour: &dyn Contour,
    runs: &[(&str, &[Point2<f64>])],
    path: &Path,
) -> Result<(), ReportError> {
    plot_trajectories_titled(contour, runs, path, contour.name())
}

/// [`plot_trajectories`] with a caption.
pub fn plot_trajectories_titled(
    contour: &dyn Contour,
    runs: &[(&str, &[Point2<f64>])],
    path: &Path,
    title: &str,
) -> Result<(), ReportError> {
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
        return Err(ReportError::Empty {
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
) -> Result<(), ReportError> {
    if panels.iter().all(|(_, b)| b.is_empty()) {
        return Err(ReportError::Empty {
            path: path.display().to_string(),
            what: "no finished runs with metrics".into(),
        });
    }
    let n = panels.len().max(1) as u32;
    let (w, h) = (520 * n, 520u32);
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
                .x_label_area_size(40)
                .y_label_area_size(55)
                .build_cartesian_2d((0..bars.len() - 1).into_segmented(), 0.0..top)
                .map_err(|e| draw_err(path, e))?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(bars.len())
                .x_label_formatter(&|v| match v {
                    SegmentValue::CenterOf(i) => labels.get(*i).cloned().unwrap_or_default(),
                    _ => String::new(),
                })
                .draw()
                .map_err(|e| draw_err(path, e))?;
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
        assert!(matches!(e, Err(ReportError::Empty { .. })));
        Ok(())
    }
}
