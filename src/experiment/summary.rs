//! `summary.csv` (one row per run: the axis values and the run's metrics), its plot, and the
//! merge of sharded summaries.

use super::metrics::RunMetrics;
use super::plan::{short, Shard};
use super::{csv_err, io_err, write, ExperimentError};
use crate::plot::{plot_summary, SummaryBar};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// One row of `summary.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct SummaryRow {
    /// The run's folder name.
    pub run: String,
    /// Position in the full plan.
    pub index: usize,
    /// (axis key, value as text) for every axis.
    pub axis_values: Vec<(String, String)>,
    /// `None` for a run that failed (no metrics.json).
    pub metrics: Option<RunMetrics>,
    /// Why the run failed, if it did.
    pub error: Option<String>,
}

pub(super) fn summary_name(shard: Option<Shard>) -> String {
    match shard {
        Some(s) if s.n > 1 => format!("summary-shard-{}-of-{}.csv", s.k, s.n),
        _ => "summary.csv".into(),
    }
}

/// The metric columns of `summary.csv`, after `run,index` and the axis columns.
const SUMMARY_METRIC_COLUMNS: [&str; 15] = [
    "status",
    "steps",
    "mae_mm",
    "mse_mm2",
    "s100_percent",
    "mean_contour_distance_mm",
    "max_contour_distance_mm",
    "coverage",
    "mean_step_ms",
    "raw_x_mae_mm",
    "raw_yaw_mae_deg",
    "filtered_x_mae_mm",
    "filtered_yaw_mae_deg",
    "note",
    "error",
];

/// A free-text cell (run name, axis value, note, error) kept on one line.
fn cell(s: &str) -> String {
    s.replace('\n', " ")
}

pub(super) fn summary_text(
    axis_keys: &[String],
    rows: &[SummaryRow],
) -> Result<Vec<u8>, csv::Error> {
    let mut header = vec!["run".to_string(), "index".to_string()];
    header.extend(axis_keys.iter().cloned());
    header.extend(SUMMARY_METRIC_COLUMNS.iter().map(|s| s.to_string()));
    let mut w = crate::io::csv_writer();
    w.write_record(&header)?;
    let f = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
    for r in rows {
        let mut cells = vec![cell(&r.run), r.index.to_string()];
        for k in axis_keys {
            let v = r
                .axis_values
                .iter()
                .find(|(key, _)| key == k)
                .map(|(_, v)| v.as_str())
                .unwrap_or("");
            cells.push(cell(v));
        }
        match &r.metrics {
            Some(m) => cells.extend([
                m.status.as_str().to_string(),
                m.steps.to_string(),
                f(m.mae_mm),
                f(m.mse_mm2),
                f(m.s100_percent),
                f(m.mean_contour_distance_mm),
                f(m.max_contour_distance_mm),
                f(m.coverage),
                format!("{:.3}", m.mean_step_ms),
                f(m.raw_x_mae_mm),
                f(m.raw_yaw_mae_deg),
                f(m.filtered_x_mae_mm),
                f(m.filtered_yaw_mae_deg),
                cell(m.note.as_deref().unwrap_or("")),
            ]),
            None => {
                let interrupted = r.error.as_deref() == Some(super::plan::INTERRUPTED);
                cells.push(if interrupted { "interrupted" } else { "failed" }.into());
                cells.extend(std::iter::repeat_n(String::new(), 13));
            }
        }
        cells.push(cell(r.error.as_deref().unwrap_or("")));
        w.write_record(&cells)?;
    }
    crate::io::csv_bytes(w)
}

/// What the summary plot needs of a run: its axis values and two metrics.
struct PlotPoint<'a> {
    axis_values: &'a [(String, String)],
    s100_percent: Option<f64>,
    mean_contour_distance_mm: Option<f64>,
}

/// Bars per group of finished runs that differ only in seed: S100 and mean contour distance.
pub(super) fn write_summary_plot(
    axis_keys: &[String],
    rows: &[SummaryRow],
    path: &Path,
) -> Result<(), ExperimentError> {
    let points = rows.iter().filter_map(|r| {
        r.metrics.as_ref().map(|m| PlotPoint {
            axis_values: &r.axis_values,
            s100_percent: m.s100_percent,
            mean_contour_distance_mm: m.mean_contour_distance_mm,
        })
    });
    plot_points(axis_keys, points, path)
}

fn plot_points<'a>(
    axis_keys: &[String],
    points: impl Iterator<Item = PlotPoint<'a>>,
    path: &Path,
) -> Result<(), ExperimentError> {
    let mut groups: BTreeMap<(usize, String), (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    let mut order: HashMap<String, usize> = HashMap::new();
    for r in points {
        let label: Vec<String> = axis_keys
            .iter()
            .filter(|k| k.as_str() != "seed")
            .filter_map(|k| {
                r.axis_values
                    .iter()
                    .find(|(key, _)| key == k)
                    .map(|(_, v)| short(k, &toml::Value::String(v.clone())))
            })
            .collect();
        let label = if label.is_empty() {
            "all".to_string()
        } else {
            label.join("/")
        };
        let next = order.len();
        let pos = *order.entry(label.clone()).or_insert(next);
        let g = groups.entry((pos, label)).or_default();
        if let Some(v) = r.s100_percent {
            g.0.push(v);
        }
        if let Some(v) = r.mean_contour_distance_mm {
            g.1.push(v);
        }
    }
    let bar = |label: &str, v: &[f64]| -> Option<SummaryBar> {
        if v.is_empty() {
            return None;
        }
        Some(SummaryBar {
            label: label.to_string(),
            mean: v.iter().sum::<f64>() / v.len() as f64,
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        })
    };
    let s100: Vec<SummaryBar> = groups
        .iter()
        .filter_map(|((_, l), g)| bar(l, &g.0))
        .collect();
    let dist: Vec<SummaryBar> = groups
        .iter()
        .filter_map(|((_, l), g)| bar(l, &g.1))
        .collect();
    if s100.is_empty() && dist.is_empty() {
        return Ok(());
    }
    let keys: Vec<&str> = axis_keys
        .iter()
        .map(String::as_str)
        .filter(|k| *k != "seed")
        .collect();
    let title = if keys.len() > 1 {
        format!(
            "bars: {} (mean over seeds; whiskers: min–max)",
            keys.join(" / ")
        )
    } else {
        "experiment summary (bars: mean over seeds; whiskers: min–max)".to_string()
    };
    plot_summary(
        &[
            ("S100 (%)", &s100),
            ("mean distance to contour (mm)", &dist),
        ],
        path,
        &title,
    )?;
    Ok(())
}

/// Join the summaries found in `dirs` (`summary.csv` and `summary-shard-*.csv`) into
/// `out/summary.csv` and `out/summary.png`: rows are deduplicated by run name and sorted by
/// index. All summaries must have the same columns.
pub fn merge_summaries(dirs: &[PathBuf], out: &Path) -> Result<PathBuf, ExperimentError> {
    let mut header: Option<Vec<String>> = None;
    let mut rows: BTreeMap<(usize, String), Vec<String>> = BTreeMap::new();
    for d in dirs {
        let entries = std::fs::read_dir(d).map_err(|e| io_err(d, e))?;
        let mut names: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                    n == "summary.csv" || (n.starts_with("summary-shard-") && n.ends_with(".csv"))
                })
            })
            .collect();
        names.sort();
        for f in names {
            let mut rdr = csv::Reader::from_path(&f).map_err(|e| csv_err(&f, e))?;
            let h: Vec<String> = rdr
                .headers()
                .map_err(|e| csv_err(&f, e))?
                .iter()
                .map(String::from)
                .collect();
            if h.len() < 2 || h[0] != "run" || h[1] != "index" {
                return Err(bad_summary(
                    &f,
                    "not an experiment summary (no run,index columns)".into(),
                ));
            }
            match &header {
                None => header = Some(h),
                Some(h0) if *h0 != h => {
                    return Err(bad_summary(
                        &f,
                        "columns differ from the other summaries".into(),
                    ))
                }
                _ => {}
            }
            for rec in rdr.records() {
                let rec = rec.map_err(|e| csv_err(&f, e))?;
                let cells: Vec<String> = rec.iter().map(String::from).collect();
                let index: usize = cells[1]
                    .parse()
                    .map_err(|_| bad_summary(&f, format!("bad index '{}'", cells[1])))?;
                rows.insert((index, cells[0].clone()), cells);
            }
        }
    }
    let header = header.ok_or_else(|| ExperimentError::BadSummary {
        path: dirs
            .iter()
            .map(|d| d.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
        message: "no summary.csv or summary-shard-*.csv found".into(),
    })?;
    let path = out.join("summary.csv");
    let mut w = crate::io::csv_writer();
    w.write_record(&header).map_err(|e| csv_err(&path, e))?;
    for cells in rows.values() {
        let cells: Vec<String> = cells.iter().map(|c| cell(c)).collect();
        w.write_record(&cells).map_err(|e| csv_err(&path, e))?;
    }
    write(
        &path,
        &crate::io::csv_bytes(w).map_err(|e| csv_err(&path, e))?,
    )?;
    // The plot from the merged table: the axis columns and the two plotted metrics.
    let n_axes = header.len() - 2 - SUMMARY_METRIC_COLUMNS.len();
    let axis_keys: Vec<String> = header[2..2 + n_axes].to_vec();
    let col = |name: &str| header.iter().position(|h| h == name);
    let (s100_i, dist_i) = (col("s100_percent"), col("mean_contour_distance_mm"));
    let axis_values: Vec<Vec<(String, String)>> = rows
        .values()
        .map(|cells| {
            axis_keys
                .iter()
                .enumerate()
                .map(|(i, k)| (k.clone(), cells[2 + i].clone()))
                .collect()
        })
        .collect();
    let points = rows.values().zip(&axis_values).map(|(cells, axis_values)| {
        let get = |i: Option<usize>| i.and_then(|i| cells.get(i)).and_then(|c| c.parse().ok());
        PlotPoint {
            axis_values,
            s100_percent: get(s100_i),
            mean_contour_distance_mm: get(dist_i),
        }
    });
    plot_points(&axis_keys, points, &out.join("summary.png"))?;
    Ok(path)
}

fn bad_summary(path: &Path, message: String) -> ExperimentError {
    ExperimentError::BadSummary {
        path: path.display().to_string(),
        message,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_text_cells_are_quoted_only_where_needed() -> Result<(), csv::Error> {
        let rows = [SummaryRow {
            run: "0000_disk".into(),
            index: 0,
            axis_values: vec![("shape".into(), "a,b".into())],
            metrics: None,
            error: Some("say \"no\"\nthen stop".into()),
        }];
        let text = String::from_utf8(summary_text(&["shape".into()], &rows)?).unwrap();
        let row = text.lines().nth(1).unwrap();
        assert_eq!(
            row,
            "0000_disk,0,\"a,b\",failed,,,,,,,,,,,,,,\"say \"\"no\"\" then stop\""
        );
        Ok(())
    }
}
