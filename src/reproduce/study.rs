//! The filter study: scenario × filter × shape × seed, each filter with per-step and with
//! constant R, and an oracle prediction of each filter's gain from the laps' own error
//! statistics (`tactile-bench study CONFIG --out DIR`; `docs/filter-study/`).
//!
//! 1. `DIR/measured/`: the config as an experiment (its lists are the axes; it must sweep
//!    `filter` and `seed`, and should include `none`).
//! 2. `DIR/constant-r/`: the same with `servo.kalman.constant_r` set to each condition's
//!    typical R (the model's validation mean), for every filter that uses R.
//! 3. Each condition's `none` laps give the raw error statistics of the estimator along a
//!    lap (x: sd of the core, lag-1 autocorrelation, outlier share and scale, and whether
//!    σ flags the outliers: the AUROC of σ for the 10 % largest errors; yaw: sd). `DIR/oracle/`
//!    runs the oracle estimator with those statistics, same filters and seeds: the prediction.
//! 4. `DIR/study.csv` and `DIR/study.md`: per condition and filter, mean ± sd over seeds of
//!    the disk MAE, mean contour distance, S100 (every step and resampled every 2 mm), the
//!    rms step change of the contour distance and frames per mm; the paired difference to
//!    `none` with its standard error; the oracle's predicted change beside the measured one.

use crate::experiment::{
    plan_experiment_limited, run_experiment, FilterChoice, RunMetrics, RunOptions, SummaryRow,
};
use crate::stats::mean_sample_sd;
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The error statistics of one estimator along its laps (pooled over seeds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LapErrorStats {
    /// Robust sd (1.4826 · MAD) of the x error, mm.
    pub sd_x_mm: f64,
    /// Robust sd of the yaw error, deg.
    pub sd_yaw_deg: f64,
    /// Lag-1 autocorrelation of the x error.
    pub lag1: f64,
    /// Share of frames whose x error is beyond 3 robust sd.
    pub outlier_share: f64,
    /// rms of those frames' errors over the robust sd (≥ 1).
    pub outlier_scale: f64,
    /// AUROC of σ_x for the 10 % largest |x errors| (0.5 = σ does not flag them).
    pub sigma_auroc: f64,
}

fn robust_sd(v: &[f64]) -> f64 {
    let med = crate::io::median(&mut v.to_vec());
    let mut dev: Vec<f64> = v.iter().map(|x| (x - med).abs()).collect();
    1.4826 * crate::io::median(&mut dev)
}

/// AUROC of `score` for the positives `pos` (ties count half).
fn auroc(score: &[f64], pos: &[bool]) -> f64 {
    let (mut num, mut np, mut nn) = (0.0, 0usize, 0usize);
    for (i, &si) in score.iter().enumerate() {
        if !pos[i] {
            continue;
        }
        np += 1;
        for (j, &sj) in score.iter().enumerate() {
            if pos[j] {
                continue;
            }
            num += if si > sj {
                1.0
            } else if si == sj {
                0.5
            } else {
                0.0
            };
        }
    }
    nn += pos.iter().filter(|p| !**p).count();
    if np == 0 || nn == 0 {
        0.5
    } else {
        num / (np * nn) as f64
    }
}

/// The statistics of the laps in `dirs` (each a run folder with `trajectory.csv`).
pub fn lap_error_stats(dirs: &[PathBuf]) -> Result<LapErrorStats> {
    let (mut ex, mut ey, mut sx) = (Vec::new(), Vec::new(), Vec::new());
    let mut lag = (0.0, 0.0);
    for d in dirs {
        let path = d.join("trajectory.csv");
        let mut r = csv::Reader::from_path(&path).with_context(|| path.display().to_string())?;
        let h = r.headers()?.clone();
        let col = |name: &str| -> Result<usize> {
            h.iter()
                .position(|c| c == name)
                .with_context(|| format!("{}: no column {name}", path.display()))
        };
        let (tx, ty, rx, ry, vx) = (
            col("true_x_mm")?,
            col("true_yaw_deg")?,
            col("raw_x_mm")?,
            col("raw_yaw_deg")?,
            col("raw_var_x_mm2")?,
        );
        let mut lap = Vec::new();
        for rec in r.records() {
            let rec = rec?;
            let num = |i: usize| rec.get(i).and_then(|s| s.parse::<f64>().ok());
            if let (Some(a), Some(b), Some(c), Some(e), Some(v)) =
                (num(tx), num(ty), num(rx), num(ry), num(vx))
            {
                lap.push(c - a);
                ey.push(shapes::wrap_deg(e - b));
                sx.push(v.max(0.0).sqrt());
            }
        }
        let mean = lap.iter().sum::<f64>() / lap.len().max(1) as f64;
        for w in lap.windows(2) {
            lag.0 += (w[0] - mean) * (w[1] - mean);
        }
        lag.1 += lap.iter().map(|e| (e - mean).powi(2)).sum::<f64>();
        ex.extend(lap);
    }
    if ex.len() < 10 {
        bail!("lap error statistics: fewer than 10 frames with truth and estimate");
    }
    let sd_x = robust_sd(&ex).max(1e-6);
    let med = crate::io::median(&mut ex.clone());
    let out: Vec<f64> = ex
        .iter()
        .filter(|e| (*e - med).abs() > 3.0 * sd_x)
        .copied()
        .collect();
    let outlier_share = out.len() as f64 / ex.len() as f64;
    let outlier_scale = if out.is_empty() {
        1.0
    } else {
        ((out.iter().map(|e| (e - med).powi(2)).sum::<f64>() / out.len() as f64).sqrt() / sd_x)
            .max(1.0)
    };
    let mut abs: Vec<f64> = ex.iter().map(|e| e.abs()).collect();
    abs.sort_by(f64::total_cmp);
    let cut = abs[(abs.len() * 9) / 10];
    let pos: Vec<bool> = ex.iter().map(|e| e.abs() >= cut).collect();
    Ok(LapErrorStats {
        sd_x_mm: sd_x,
        sd_yaw_deg: robust_sd(&ey).max(1e-6),
        lag1: if lag.1 > 0.0 { lag.0 / lag.1 } else { 0.0 },
        outlier_share,
        outlier_scale,
        sigma_auroc: auroc(&sx, &pos),
    })
}

/// One metric of a run.
type Pick = fn(&RunMetrics) -> Option<f64>;

const METRICS: [(&str, Pick); 6] = [
    ("mae_mm", |m| m.mae_mm),
    ("mean_contour_distance_mm", |m| m.mean_contour_distance_mm),
    ("s100_percent", |m| m.s100_percent),
    ("s100_2mm_percent", |m| m.s100_2mm_percent),
    ("contour_distance_step_rms_mm", |m| {
        m.contour_distance_step_rms_mm
    }),
    ("frames_per_mm", |m| m.frames_per_mm),
];

/// Rows of one experiment by (condition, filter label) → seed → metrics.
type Grouped = BTreeMap<(String, String), BTreeMap<String, RunMetrics>>;

fn group(rows: &[SummaryRow], suffix: &str, into: &mut Grouped) {
    for r in rows {
        let Some(m) = &r.metrics else { continue };
        let get = |k: &str| {
            r.axis_values
                .iter()
                .find(|(key, _)| key == k)
                .map(|(_, v)| v.clone())
        };
        let filter = get("filter").unwrap_or_else(|| "kalman".into());
        into.entry((condition_of(r), format!("{filter}{suffix}")))
            .or_default()
            .insert(get("seed").unwrap_or_default(), m.clone());
    }
}

fn set(table: &mut toml::Table, key: &str, value: toml::Value) {
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().unwrap_or(key);
    let mut t = table;
    for p in parts {
        let e = t
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if !e.is_table() {
            *e = toml::Value::Table(toml::Table::new());
        }
        t = match e {
            toml::Value::Table(t) => t,
            _ => unreachable!("just made a table"),
        };
    }
    t.insert(last.to_string(), value);
}

fn run(table: &toml::Table, origin: &str, out: &Path, jobs: usize) -> Result<Vec<SummaryRow>> {
    let text = toml::to_string(table)?;
    let plan = plan_experiment_limited(&text, origin, 100_000)?;
    let opts = RunOptions {
        resume: true,
        shard: None,
        jobs,
    };
    let report = run_experiment(&plan, out, opts, &|r| {
        if let Some(e) = &r.error {
            eprintln!("study: {}: {e}", r.run);
        }
    })?;
    Ok(report.rows)
}

fn filters_of(table: &toml::Table) -> Vec<FilterChoice> {
    match table.get("filter") {
        Some(toml::Value::Array(a)) => a.iter().filter_map(|v| v.as_str()?.parse().ok()).collect(),
        Some(toml::Value::String(s)) => s.parse().ok().into_iter().collect(),
        _ => vec![FilterChoice::Kalman],
    }
}

/// What [`study`] wrote.
#[derive(Debug, Clone)]
pub struct StudyReport {
    /// `study.md`.
    pub table_md: PathBuf,
    /// `study.csv`.
    pub table_csv: PathBuf,
    /// Runs in the three sweeps (finished now or before).
    pub runs: usize,
}

/// Run the study of `config` into `out` (finished runs are kept: a rerun resumes).
pub fn study(config: &Path, out: &Path, jobs: usize) -> Result<StudyReport> {
    let text = std::fs::read_to_string(config).with_context(|| config.display().to_string())?;
    let origin = config.display().to_string();
    let base: toml::Table =
        toml::from_str(&text).map_err(|e| crate::experiment::toml_error(&origin, &text, e))?;
    let filters = filters_of(&base);
    if !filters.contains(&FilterChoice::None) {
        bail!("{origin}: the study needs `none` among the filters (its laps are the baseline)");
    }
    let mut grouped = Grouped::new();
    let measured = run(&base, &origin, &out.join("measured"), jobs)?;
    group(&measured, "", &mut grouped);
    let mut runs = measured.len();

    // Constant R: every filter that uses R, with R fixed at the job's typical R.
    let first_job = plan_experiment_limited(&text, &origin, 100_000)?
        .runs
        .into_iter()
        .next()
        .map(|r| r.job)
        .context("the study config plans no run")?;
    if let Some(r) = crate::experiment::diagnostics::typical_r(&first_job) {
        let mut t = base.clone();
        let uses_r: Vec<toml::Value> = filters
            .iter()
            .filter(|f| !matches!(f, FilterChoice::None | FilterChoice::KalmanConstantR))
            .map(|f| toml::Value::String(f.as_str().into()))
            .collect();
        if !uses_r.is_empty() {
            set(&mut t, "filter", toml::Value::Array(uses_r));
            set(&mut t, "servo.kalman.constant_r.x_mm2", r.x_mm2.into());
            set(
                &mut t,
                "servo.kalman.constant_r.yaw_deg2",
                r.yaw_deg2.into(),
            );
            let rows = run(&t, &origin, &out.join("constant-r"), jobs)?;
            runs += rows.len();
            group(&rows, " (constant R)", &mut grouped);
        }
    }

    // The oracle per condition, with that condition's `none` laps' statistics.
    let mut stats: BTreeMap<String, LapErrorStats> = BTreeMap::new();
    let mut oracle = Grouped::new();
    let none_dirs = |condition: &str| -> Vec<PathBuf> {
        measured
            .iter()
            .filter(|r| r.metrics.is_some())
            .filter(|r| {
                r.axis_values
                    .iter()
                    .any(|(k, v)| k == "filter" && v == "none")
                    && condition_of(r) == condition
            })
            .map(|r| out.join("measured").join(&r.run))
            .collect()
    };
    let conditions: Vec<String> = grouped.keys().map(|(c, _)| c.clone()).collect();
    let mut seen = std::collections::BTreeSet::new();
    for c in conditions {
        if !seen.insert(c.clone()) {
            continue;
        }
        let dirs = none_dirs(&c);
        if dirs.is_empty() {
            continue;
        }
        let s = lap_error_stats(&dirs)?;
        stats.insert(c.clone(), s);
        let Some(row) = measured.iter().find(|r| condition_of(r) == c) else {
            continue;
        };
        let mut t = base.clone();
        // Every condition axis (shape, scenario, ...) is set to this condition's value, as
        // a one-value list so that it stays an axis and the runs name their condition.
        for (k, v) in row
            .axis_values
            .iter()
            .filter(|(k, _)| k != "filter" && k != "seed")
        {
            set(&mut t, k, toml::Value::Array(vec![axis_value(v)]));
        }
        set(&mut t, "estimator", toml::Value::String("oracle".into()));
        set(&mut t, "sim.image_noise", false.into());
        set(&mut t, "oracle.sd_x_mm", s.sd_x_mm.into());
        set(&mut t, "oracle.sd_yaw_deg", s.sd_yaw_deg.into());
        set(&mut t, "oracle.correlation", s.lag1.clamp(0.0, 0.95).into());
        set(
            &mut t,
            "oracle.outlier_rate",
            s.outlier_share.clamp(0.0, 0.5).into(),
        );
        set(&mut t, "oracle.outlier_scale", s.outlier_scale.into());
        set(
            &mut t,
            "oracle.outliers_flagged",
            (s.sigma_auroc >= 0.7).into(),
        );
        let name = c.replace([' ', '='], "_");
        let rows = run(&t, &origin, &out.join("oracle").join(name), jobs)?;
        runs += rows.len();
        let mut g = Grouped::new();
        group(&rows, "", &mut g);
        for ((rc, f), v) in g {
            if rc == c {
                oracle.insert((c.clone(), f), v);
            }
        }
    }
    let (md, csv) = write_tables(&grouped, &oracle, &stats, out)?;
    Ok(StudyReport {
        table_md: md,
        table_csv: csv,
        runs,
    })
}

/// An axis value from its summary text: a number or a boolean as itself, else a string.
fn axis_value(text: &str) -> toml::Value {
    toml::from_str::<toml::Table>(&format!("v = {text}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .filter(|v| !v.is_str())
        .unwrap_or_else(|| toml::Value::String(text.to_string()))
}

fn condition_of(r: &SummaryRow) -> String {
    r.axis_values
        .iter()
        .filter(|(k, _)| k != "filter" && k != "seed")
        .map(|(k, v)| {
            if k == "shape" {
                v.clone()
            } else {
                format!("{k}={v}")
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// Paired difference (filter − none) over common seeds: (mean, standard error, n).
fn paired(
    a: &BTreeMap<String, RunMetrics>,
    b: &BTreeMap<String, RunMetrics>,
    pick: Pick,
) -> Option<(f64, f64, usize)> {
    let d: Vec<f64> = a
        .iter()
        .filter_map(|(seed, m)| Some(pick(m)? - pick(b.get(seed)?)?))
        .collect();
    if d.len() < 2 {
        return None;
    }
    let (m, sd) = mean_sample_sd(&d);
    Some((m, sd / (d.len() as f64).sqrt(), d.len()))
}

fn write_tables(
    measured: &Grouped,
    oracle: &Grouped,
    stats: &BTreeMap<String, LapErrorStats>,
    out: &Path,
) -> Result<(PathBuf, PathBuf)> {
    let mut csv = String::from("condition,filter,seeds");
    for (k, _) in METRICS {
        let _ = write!(csv, ",{k}_mean,{k}_sd,{k}_diff_vs_none,{k}_se_diff");
    }
    csv.push_str(",oracle_mae_change,measured_mae_change\n");
    let mut md = String::from("# Filter study\n\n");
    for (c, s) in stats {
        let _ = writeln!(
            md,
            "- {c}: lap errors of `none` (pooled over seeds): robust sd x {:.3} mm, yaw {:.2}°; lag-1 {:.2}; outliers (> 3 sd) {:.1} % at {:.1}× sd; AUROC of σ for the 10 % largest errors {:.2}",
            s.sd_x_mm, s.sd_yaw_deg, s.lag1, 100.0 * s.outlier_share, s.outlier_scale, s.sigma_auroc
        );
    }
    md.push_str(
        "\nMean ± sd over seeds; Δ: paired difference to `none` (± its standard error), * where |Δ| > 2 SE. \
         Oracle: the change of the MAE (or, off the disk, the mean contour distance) the oracle estimator with the same lap error statistics predicts, beside the measured change.\n\n\
         | condition | filter | n | MAE mm | Δ | contour dist mm | Δ | S100 % (every step) | Δ | S100 % (2 mm) | step rms mm | frames/mm | oracle Δ % | measured Δ % |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let cell = |v: &[f64], d: usize| -> String {
        if v.is_empty() {
            return "—".into();
        }
        let (m, s) = mean_sample_sd(v);
        format!("{m:.d$} ± {s:.d$}")
    };
    let delta = |x: Option<(f64, f64, usize)>, d: usize| -> String {
        match x {
            Some((m, se, _)) => format!(
                "{m:+.d$} ± {se:.d$}{}",
                if m.abs() > 2.0 * se { "*" } else { "" }
            ),
            None => "—".into(),
        }
    };
    let change = |g: &Grouped, c: &str, f: &str, pick: Pick| -> Option<f64> {
        let mean = |k: &str| -> Option<f64> {
            let v: Vec<f64> = g
                .get(&(c.to_string(), k.to_string()))?
                .values()
                .filter_map(pick)
                .collect();
            (!v.is_empty()).then(|| mean_sample_sd(&v).0)
        };
        let (a, b) = (mean(f)?, mean("none")?);
        (b > 0.0).then(|| 100.0 * (a - b) / b)
    };
    for ((c, f), runs) in measured {
        let none = measured.get(&(c.clone(), "none".to_string()));
        let vals = |pick: Pick| -> Vec<f64> { runs.values().filter_map(pick).collect() };
        let _ = write!(csv, "{c},{f},{}", runs.len());
        for (_, pick) in METRICS {
            let v = vals(pick);
            let (m, s) = if v.is_empty() {
                (f64::NAN, f64::NAN)
            } else {
                mean_sample_sd(&v)
            };
            let p = none.and_then(|n| paired(runs, n, pick));
            let _ = write!(
                csv,
                ",{m:.6},{s:.6},{},{}",
                p.map(|p| format!("{:.6}", p.0)).unwrap_or_default(),
                p.map(|p| format!("{:.6}", p.1)).unwrap_or_default()
            );
        }
        let primary: Pick = if vals(METRICS[0].1).is_empty() {
            METRICS[1].1
        } else {
            METRICS[0].1
        };
        let base_f = f.trim_end_matches(" (constant R)");
        let pred = change(oracle, c, base_f, primary);
        let meas = change(measured, c, f, primary);
        let pct = |x: Option<f64>| x.map(|v| format!("{v:+.1}")).unwrap_or_else(|| "—".into());
        let _ = writeln!(
            csv,
            ",{},{}",
            pred.map(|v| format!("{v:.3}")).unwrap_or_default(),
            meas.map(|v| format!("{v:.3}")).unwrap_or_default()
        );
        let p = |pick: Pick| none.and_then(|n| paired(runs, n, pick));
        let _ = writeln!(
            md,
            "| {c} | {f} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            runs.len(),
            cell(&vals(METRICS[0].1), 3),
            delta(p(METRICS[0].1), 3),
            cell(&vals(METRICS[1].1), 3),
            delta(p(METRICS[1].1), 3),
            cell(&vals(METRICS[2].1), 1),
            delta(p(METRICS[2].1), 1),
            cell(&vals(METRICS[3].1), 1),
            cell(&vals(METRICS[4].1), 3),
            cell(&vals(METRICS[5].1), 2),
            if f.ends_with("(constant R)") {
                "—".into()
            } else {
                pct(pred)
            },
            pct(meas),
        );
    }
    let (md_path, csv_path) = (out.join("study.md"), out.join("study.csv"));
    crate::io::write_atomic(&md_path, md.as_bytes())?;
    crate::io::write_atomic(&csv_path, csv.as_bytes())?;
    Ok((md_path, csv_path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auroc_and_robust_sd() {
        assert_eq!(
            auroc(&[3.0, 1.0, 2.0, 0.5], &[true, false, true, false]),
            1.0
        );
        assert_eq!(auroc(&[1.0, 1.0], &[true, false]), 0.5);
        assert_eq!(auroc(&[0.0, 1.0], &[true, false]), 0.0);
        let v = [-1.0, -0.5, 0.0, 0.5, 1.0, 100.0];
        assert!(robust_sd(&v) < 1.2, "{}", robust_sd(&v));
    }

    #[test]
    fn an_oracle_condition_sets_each_axis_to_its_own_typed_value() {
        assert_eq!(axis_value("lab"), toml::Value::String("lab".into()));
        assert_eq!(axis_value("disk"), toml::Value::String("disk".into()));
        assert_eq!(axis_value("2.0"), toml::Value::Float(2.0));
        assert_eq!(axis_value("3"), toml::Value::Integer(3));
        assert_eq!(axis_value("true"), toml::Value::Boolean(true));
        assert_eq!(axis_value("a b"), toml::Value::String("a b".into()));
    }
}
