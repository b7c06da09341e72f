//! `tactile-bench shapes --out DIR`: every built-in shape's outline as `DIR/<name>.csv`
//! (`x_mm,y_mm`, counter-clockwise from the arc-length origin, not closed) and a drawing
//! `DIR/<name>.png` (axes in mm, equal aspect; the dot marks arc length 0, the arrow the
//! counter-clockwise direction). Both written atomically.

use anyhow::{anyhow, Context, Result};
use plotters::prelude::*;
use shapes::{builtin, Contour, BUILTIN_NAMES, DEFAULT_POLYLINE_POINTS};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use tactile_bench::io::write_atomic;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Points per outline, in [3, 100000].
    #[arg(long, default_value_t = DEFAULT_POLYLINE_POINTS, value_parser = tactile_bench::args::int_in(3usize, 100_000))]
    pub points: usize,
}

pub fn run(args: Args) -> Result<()> {
    if args.points < 3 {
        anyhow::bail!("--points must be at least 3, got {}", args.points);
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    println!(
        "{:<10} {:>14} {:>14} {:>26}",
        "shape", "perimeter mm", "area mm²", "bounding box mm"
    );
    for name in BUILTIN_NAMES {
        let shape = builtin(name).ok_or_else(|| anyhow!("no built-in shape '{name}'"))?;
        let pts = shape.polyline(args.points);
        let csv_path = args.out.join(format!("{name}.csv"));
        write_atomic(&csv_path, outline_csv(&pts).as_bytes())?;
        let png_path = args.out.join(format!("{name}.png"));
        draw(shape.as_ref(), &pts, &png_path)?;
        let b = shape.bounding_box();
        println!(
            "{name:<10} {:>14.3} {:>14.1} {:>26}",
            shape.perimeter(),
            shape.area(),
            format!(
                "[{:.1}, {:.1}] x [{:.1}, {:.1}]",
                b.min.x, b.max.x, b.min.y, b.max.y
            )
        );
    }
    println!("wrote {} (CSV + PNG per shape)", args.out.display());
    Ok(())
}

fn outline_csv(pts: &[shapes::Point2<f64>]) -> String {
    let mut s = String::from("x_mm,y_mm\n");
    for p in pts {
        let _ = writeln!(s, "{:.6},{:.6}", p.x, p.y);
    }
    s
}

fn draw(shape: &dyn Contour, pts: &[shapes::Point2<f64>], path: &Path) -> Result<()> {
    // Square image, equal margins and equal label areas (left, bottom): the plotting area is
    // square and the x and y ranges are equal, so one mm is the same length on both axes.
    let (w, h) = (720u32, 720u32);
    let b = shape.bounding_box();
    let cx = (b.min.x + b.max.x) / 2.0;
    let cy = (b.min.y + b.max.y) / 2.0;
    let half = (b.max.x - b.min.x).max(b.max.y - b.min.y) / 2.0 * 1.1;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    let err = |e: &dyn std::fmt::Display| anyhow!("drawing {}: {e}", path.display());
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let mut chart = ChartBuilder::on(&root)
            .margin(15)
            .x_label_area_size(55)
            .y_label_area_size(55)
            .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(format!("x (mm) — {}", shape.name()))
            .y_desc("y (mm)")
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| err(&e))?;
        let mut closed: Vec<(f64, f64)> = pts.iter().map(|p| (p.x, p.y)).collect();
        if let Some(&first) = closed.first() {
            closed.push(first);
        }
        chart
            .draw_series(LineSeries::new(closed, BLACK.stroke_width(2)))
            .map_err(|e| err(&e))?;
        // Arc-length origin and direction.
        let s0 = shape.point_at(0.0);
        let ahead = shape.point_at(0.04 * shape.perimeter());
        chart
            .draw_series(std::iter::once(Circle::new(
                (s0.point.x, s0.point.y),
                5,
                RED.filled(),
            )))
            .map_err(|e| err(&e))?;
        let arrow: Vec<(f64, f64)> = (0..=20)
            .map(|i| {
                let q = shape.point_at(0.04 * shape.perimeter() * i as f64 / 20.0);
                let p = q.point + q.normal * (0.04 * half);
                (p.x, p.y)
            })
            .collect();
        chart
            .draw_series(LineSeries::new(arrow, RED.stroke_width(2)))
            .map_err(|e| err(&e))?;
        let tip = ahead.point + ahead.normal * (0.04 * half);
        chart
            .draw_series(std::iter::once(TriangleMarker::new(
                (tip.x, tip.y),
                6,
                RED.filled(),
            )))
            .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf)
        .ok_or_else(|| anyhow!("drawing {}: bad image buffer", path.display()))?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .with_context(|| format!("encoding {}", path.display()))?;
    Ok(write_atomic(path, &png)?)
}
