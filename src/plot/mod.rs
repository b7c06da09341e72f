//! Every plot the bench draws (plotters, bitmap backend): trajectories over their contour
//! (paper Figs. 7–8) and an experiment summary, written atomically as PNG; the offline
//! evaluation's ordered predictions and σ profile (paper Fig. 4); the p_MC tuning curve
//! (paper Fig. 6); the uncertainty-quality curves (sparsification, reliability). One file a
//! family (`trajectory.rs`, `offline.rs`, `quality.rs`); here the errors and the two ways a
//! PNG is written, both through the one atomic write.

mod offline;
mod quality;
mod trajectory;

pub(crate) use offline::{plot_bias, plot_ordered, plot_sigma, plot_tuning};
pub(crate) use quality::{plot_reliability, plot_sparsification};
pub use trajectory::{
    plot_lap, plot_summary, plot_trajectories, plot_trajectories_titled, SummaryBar,
};

use crate::io::write_atomic;
use plotters::prelude::*;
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

pub(crate) fn draw_err(path: &Path, e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Colours for successive series (the contour is drawn in black).
pub(crate) const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(23, 190, 207),
];

pub(crate) fn encode_and_write(path: &Path, buf: Vec<u8>, w: u32, h: u32) -> Result<(), PlotError> {
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| draw_err(path, "bad buffer"))?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| draw_err(path, e))?;
    write_atomic(path, &png).map_err(|source| PlotError::Write {
        path: path.display().to_string(),
        source,
    })
}

/// A plotters error on the plot `path`, for `map_err` (the error type inferred at each use).
pub(crate) fn at<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> PlotError + '_ {
    move |x| draw_err(path, x)
}

/// The legend box of every plot: translucent white with a black border, at `position`.
pub(crate) fn draw_legend<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
    path: &Path,
) -> Result<(), PlotError>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: plotters::coord::CoordTranslate,
{
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(at(path))
}

/// A plot that plotters writes itself: drawn by `draw` into the temporary file it is handed
/// (its extension kept, so plotters still writes a PNG), then renamed to `path` by the
/// bench's one atomic write.
pub(crate) fn draw_file(
    path: &Path,
    draw: impl FnOnce(&Path) -> Result<(), PlotError>,
) -> Result<(), PlotError> {
    atomic_file::write_with(path, atomic_file::Durability::Synced, draw)
}

#[cfg(test)]
mod tests {
    use super::*;
    use estimator::TuneRow;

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
