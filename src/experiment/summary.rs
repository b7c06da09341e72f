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

/// What [`merge_summaries`] joined: the merged summary and, per folder, how many of its
/// runs finished and how many an interruption (or a failure) left unfinished.
#[derive(Debug, Clone, PartialEq)]
pub struct MergeReport {
    /// The merged `summary.csv`.
    pub path: PathBuf,
    /// Each folder with its counts, in the order given.
    pub folders: Vec<MergedFolder>,
}

/// One merged folder's rows by status.
#[derive(Debug, Clone, PartialEq)]
pub struct MergedFolder {
    /// The folder.
    pub dir: PathBuf,
    /// Rows of runs that finished (kept whatever another folder says of the same run).
    pub finished: usize,
    /// Rows of runs an interruption stopped or kept from starting.
    pub interrupted: usize,
    /// Rows of runs that failed.
    pub failed: usize,
}

impl std::fmt::Display for MergeReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "merged {} folder(s) into {}",
            self.folders.len(),
            self.path.display()
        )?;
        for m in self.folders.iter().filter(|m| m.interrupted > 0) {
            write!(
                f,
                "; {} was interrupted: kept its {} finished run(s), {} not finished (--resume it to run them)",
                m.dir.display(),
                m.finished,
                m.interrupted
            )?;
        }
        Ok(())
    }
}

/// Whether a summary row's status cell says the run finished (not `interrupted`, not
/// `failed`).
fn finished_status(cells: &[String], status: Option<usize>) -> bool {
    status
        .and_then(|i| cells.get(i))
        .is_some_and(|s| s != "interrupted" && s != "failed")
}

/// Join the summaries found in `dirs` (`summary.csv` and `summary-shard-*.csv`) into
/// `out/summary.csv` and `out/summary.png`: rows are deduplicated by run name and sorted by
/// index; where two folders hold the same run, a finished row wins over an unfinished one,
/// so an interrupted shard (or an interrupted rerun) never hides a finished run. All
/// summaries must have the same columns, and every folder must hold one (a shard that died
/// before writing its summary is refused, naming it: `--resume` on it writes one).
pub fn merge_summaries(dirs: &[PathBuf], out: &Path) -> Result<MergeReport, ExperimentError> {
    let mut header: Option<Vec<String>> = None;
    let mut rows: BTreeMap<(usize, String), Vec<String>> = BTreeMap::new();
    let mut folders = Vec::new();
    for d in dirs {
        let mut folder = MergedFolder {
            dir: d.clone(),
            finished: 0,
            interrupted: 0,
            failed: 0,
        };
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
        if names.is_empty() {
            return Err(bad_summary(
                d,
                "no summary.csv or summary-shard-*.csv (a shard stopped before writing it? \
                 run it again with --resume: it keeps the finished runs and writes one)"
                    .into(),
            ));
        }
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
            let status = h.iter().position(|c| c == "status");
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
                let done = finished_status(&cells, status);
                match status.and_then(|i| cells.get(i)).map(String::as_str) {
                    _ if done => folder.finished += 1,
                    Some("interrupted") => folder.interrupted += 1,
                    _ => folder.failed += 1,
                }
                let key = (index, cells[0].clone());
                let keep_old = rows
                    .get(&key)
                    .is_some_and(|old| !done && finished_status(old, status));
                if !keep_old {
                    rows.insert(key, cells);
                }
            }
        }
        folders.push(folder);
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
    Ok(MergeReport { path, folders })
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

    /// Issue 38: `experiment merge A B` with B interrupted dropped B's finished runs. Every
    /// finished run of an interrupted shard is kept (also when an interrupted rerun of the
    /// same shard comes later), the report says how many and that the shard was
    /// interrupted, and a folder without a summary is refused, naming it.
    #[test]
    fn merge_keeps_every_finished_run_of_an_interrupted_shard(
    ) -> Result<(), Box<dyn std::error::Error>> {
        let t = tempfile::tempdir()?;
        let row = |index: usize, status: &str| SummaryRow {
            run: format!("{index:04}_disk"),
            index,
            axis_values: vec![("shape".into(), "disk".into())],
            metrics: None,
            error: Some(if status == "interrupted" {
                super::super::plan::INTERRUPTED.into()
            } else {
                "x".into()
            }),
        };
        let write = |dir: &str, name: &str, rows: &[(usize, &str)]| -> std::io::Result<PathBuf> {
            let d = t.path().join(dir);
            std::fs::create_dir_all(&d)?;
            let rows: Vec<SummaryRow> = rows.iter().map(|&(i, st)| row(i, st)).collect();
            let text = String::from_utf8(summary_text(&["shape".into()], &rows)?)
                .map_err(std::io::Error::other)?;
            // A finished row: the status a completed lap writes, no error.
            let text = text
                .replace(",failed,", ",completed,")
                .replace(",x\n", ",\n");
            std::fs::write(d.join(name), text)?;
            Ok(d)
        };
        let a = write("a", "summary-shard-1-of-2.csv", &[(0, "done"), (2, "done")])?;
        let b = write(
            "b",
            "summary-shard-2-of-2.csv",
            &[(1, "done"), (3, "interrupted")],
        )?;
        let rerun = write(
            "c",
            "summary-shard-2-of-2.csv",
            &[(1, "interrupted"), (3, "interrupted")],
        )?;
        let out = t.path().join("merged");
        let report = merge_summaries(&[a.clone(), b.clone(), rerun], &out)?;
        let merged = std::fs::read_to_string(&report.path)?;
        let statuses: Vec<&str> = merged
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(3).unwrap_or(""))
            .collect();
        assert_eq!(
            statuses,
            ["completed", "completed", "completed", "interrupted"],
            "{merged}"
        );
        assert_eq!(
            (report.folders[1].finished, report.folders[1].interrupted),
            (1, 1)
        );
        let said = report.to_string();
        assert!(
            said.contains(&format!(
                "{} was interrupted: kept its 1 finished run(s), 1 not finished",
                b.display()
            )),
            "{said}"
        );
        let empty = t.path().join("died");
        std::fs::create_dir_all(&empty)?;
        let e = merge_summaries(&[a, empty.clone()], &out)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&empty.display().to_string()) && e.contains("--resume"),
            "{e}"
        );
        Ok(())
    }
}
