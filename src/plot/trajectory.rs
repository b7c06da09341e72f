//! Trajectories over their contour (paper Figs. 7–8), one lap's errors and an
//! experiment's summary, drawn into a buffer and written atomically as PNG.

use super::{draw_err, draw_legend, encode_and_write, PlotError, PALETTE};
use plotters::prelude::*;
use shapes::{Contour, Point2};
use std::path::Path;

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
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight, path)?;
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
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight, path)?;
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
}
