//! Reading the stages' outputs back for the report: CSV columns as numbers, the open-loop
//! slide's and a lap's raw errors from `trajectory.csv`, what σ follows and its profile from
//! `predictions.csv`, and JSON files into their typed structs.

use super::ServoRun;
use crate::stats::{kurtosis, lag1_autocorrelation, mean_population_sd};
use anyhow::{Context, Result};
use serde::Serialize;
use std::path::Path;

/// The named columns of a CSV file as numbers, one array per row (`None` where a cell is
/// empty or not a number); a missing column is an error naming it.
pub(crate) fn csv_columns<const N: usize>(
    path: &Path,
    names: [&str; N],
) -> Result<Vec<[Option<f64>; N]>> {
    let mut rdr =
        csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    let headers = rdr.headers()?.clone();
    let mut idx = [0usize; N];
    for (k, name) in names.iter().enumerate() {
        idx[k] = column(&headers, path, name)?;
    }
    rdr.records()
        .map(|rec| {
            let rec = rec.with_context(|| format!("reading {}", path.display()))?;
            Ok(idx.map(|c| number(&rec, c)))
        })
        .collect()
}

/// The index of column `name` in the `headers` of the CSV file `path`.
fn column(headers: &csv::StringRecord, path: &Path, name: &str) -> Result<usize> {
    headers
        .iter()
        .position(|h| h == name)
        .with_context(|| format!("{}: no column '{name}'", path.display()))
}

/// Field `i` of a CSV record as a number; `None` when it is missing or not one.
fn number(rec: &csv::StringRecord, i: usize) -> Option<f64> {
    rec.get(i).and_then(|v| v.trim().parse::<f64>().ok())
}

/// The open-loop slide's error statistics, from its `trajectory.csv`.
#[derive(Debug, Clone, Serialize)]
pub struct OpenLoopSlide {
    pub shape: String,
    pub x_mm: f64,
    pub yaw_deg: f64,
    pub steps: usize,
    /// Lag-1 autocorrelation of the raw error (estimate − truth), per parameter.
    pub lag1_x: f64,
    pub lag1_yaw: f64,
    /// Mean and standard deviation of the raw error along the slide.
    pub mean_error_x_mm: f64,
    pub sd_error_x_mm: f64,
    pub mean_error_yaw_deg: f64,
    pub sd_error_yaw_deg: f64,
    /// The slide's `metrics.json` lap statistics (kurtosis, release coincidence), when
    /// its metrics have them.
    pub lap: Option<crate::experiment::LapStats>,
    pub dir: String,
}

impl OpenLoopSlide {
    /// Read the slide's raw errors from `dir/trajectory.csv` (rows without an estimate or a
    /// truth are skipped).
    pub(super) fn read(
        stage: &crate::reproduce::config::OpenLoopStage,
        dir: &Path,
    ) -> Result<Self> {
        let path = dir.join("trajectory.csv");
        let (mut ex, mut ey) = (Vec::new(), Vec::new());
        let cols = ["raw_x_mm", "true_x_mm", "raw_yaw_deg", "true_yaw_deg"];
        for row in csv_columns(&path, cols)? {
            if let [Some(a), Some(b), Some(c), Some(d)] = row {
                ex.push(a - b);
                ey.push(shapes::wrap_deg(c - d));
            }
        }
        let ((mean_x, sd_x), (mean_yaw, sd_yaw)) =
            (mean_population_sd(&ex), mean_population_sd(&ey));
        let metrics: crate::experiment::RunMetrics = read_json(&dir.join("metrics.json"))?;
        Ok(Self {
            shape: stage.shape.clone(),
            x_mm: stage.x_mm,
            yaw_deg: stage.yaw_deg,
            steps: ex.len(),
            lag1_x: lag1_autocorrelation(&ex),
            lag1_yaw: lag1_autocorrelation(&ey),
            mean_error_x_mm: mean_x,
            sd_error_x_mm: sd_x,
            mean_error_yaw_deg: mean_yaw,
            sd_error_yaw_deg: sd_yaw,
            lap: metrics.lap,
            dir: dir.display().to_string(),
        })
    }
}

/// The raw errors along one closed-loop lap, from its `trajectory.csv`: whether they have
/// heavy tails and whether σ moves with them (what a per-step R can use).
#[derive(Debug, Clone, Serialize)]
pub struct LapErrors {
    pub shape: String,
    pub filter: String,
    pub steps: usize,
    /// Kurtosis of the raw error (a Gaussian's is 3; heavy tails, outlier frames, above).
    pub kurtosis_x: f64,
    pub kurtosis_yaw: f64,
    /// Standard deviation over mean of the predicted σ along the lap.
    pub sigma_cv_x: f64,
    pub sigma_cv_yaw: f64,
    /// Mean of the true x along the lap, mm: where the loop centres (0 = on the edge).
    pub mean_true_x_mm: f64,
}

impl LapErrors {
    /// Read the lap's raw errors, σ and true x from `run.dir/trajectory.csv`.
    pub(super) fn read(run: &ServoRun) -> Result<Self> {
        let path = Path::new(&run.dir).join("trajectory.csv");
        let (mut ex, mut ey, mut sx, mut sy) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut tx = Vec::new();
        let cols = [
            "raw_x_mm",
            "true_x_mm",
            "raw_yaw_deg",
            "true_yaw_deg",
            "raw_var_x_mm2",
            "raw_var_yaw_deg2",
        ];
        for row in csv_columns(&path, cols)? {
            if let [Some(a), Some(b), Some(c), Some(d), Some(vx), Some(vy)] = row {
                ex.push(a - b);
                tx.push(b);
                ey.push(shapes::wrap_deg(c - d));
                sx.push(vx.max(0.0).sqrt());
                sy.push(vy.max(0.0).sqrt());
            }
        }
        let cv = |v: &[f64]| match mean_population_sd(v) {
            (m, sd) if m > 0.0 => sd / m,
            _ => 0.0,
        };
        Ok(Self {
            shape: run.shape.clone(),
            filter: run.filter.clone(),
            steps: ex.len(),
            kurtosis_x: kurtosis(&ex),
            kurtosis_yaw: kurtosis(&ey),
            sigma_cv_x: cv(&sx),
            sigma_cv_yaw: cv(&sy),
            mean_true_x_mm: mean_population_sd(&tx).0,
        })
    }
}

/// What the predicted σ follows on the test split: its Spearman rank correlation with the
/// unlabelled nuisances of each test image (press depth, shear magnitude), from the
/// evaluation's `predictions.csv` joined by image name with the dataset's `targets.csv`.
#[derive(Debug, Clone, Serialize)]
pub struct SigmaDrivers {
    pub images: usize,
    pub depth_x: f64,
    pub depth_yaw: f64,
    pub shear_x: f64,
    pub shear_yaw: f64,
}

impl SigmaDrivers {
    /// `None` when the dataset does not record the nuisances (a lab's `targets.csv`).
    pub(super) fn read(predictions: &Path, targets: &Path) -> Result<Option<Self>> {
        let mut rdr = csv::Reader::from_path(targets)
            .with_context(|| format!("reading {}", targets.display()))?;
        let h = rdr.headers()?.clone();
        let col = |n: &str| h.iter().position(|c| c == n);
        let (Some(img), Some(depth), Some(sx), Some(sy)) = (
            col("sensor_image"),
            col("press_depth_mm"),
            col("shear_x_mm"),
            col("shear_y_mm"),
        ) else {
            return Ok(None);
        };
        let mut nuisance = std::collections::HashMap::new();
        for rec in rdr.records() {
            let rec = rec.with_context(|| format!("reading {}", targets.display()))?;
            let num = |i: usize| number(&rec, i);
            if let (Some(name), Some(d), Some(x), Some(y)) =
                (rec.get(img), num(depth), num(sx), num(sy))
            {
                nuisance.insert(name.to_string(), (d, x.hypot(y)));
            }
        }
        let mut rdr = csv::Reader::from_path(predictions)
            .with_context(|| format!("reading {}", predictions.display()))?;
        let h = rdr.headers()?.clone();
        let (img, sx, sy) = (
            column(&h, predictions, "sensor_image")?,
            column(&h, predictions, "sigma_x_mm")?,
            column(&h, predictions, "sigma_yaw_deg")?,
        );
        let (mut d, mut sh, mut sig_x, mut sig_y) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for rec in rdr.records() {
            let rec = rec.with_context(|| format!("reading {}", predictions.display()))?;
            let found = rec.get(img).and_then(|n| nuisance.get(n));
            if let (Some(&(depth, shear)), Some(a), Some(b)) =
                (found, number(&rec, sx), number(&rec, sy))
            {
                d.push(depth);
                sh.push(shear);
                sig_x.push(a);
                sig_y.push(b);
            }
        }
        if d.len() < 3 {
            return Ok(None);
        }
        let rho =
            |a: &[f64], b: &[f64]| estimator::quality::spearman(a, b).map_err(anyhow::Error::from);
        Ok(Some(Self {
            images: d.len(),
            depth_x: rho(&d, &sig_x)?,
            depth_yaw: rho(&d, &sig_y)?,
            shear_x: rho(&sh, &sig_x)?,
            shear_yaw: rho(&sh, &sig_y)?,
        }))
    }
}

/// Parse the JSON file `path` into `T`, naming the file on failure.
/// The `scenario` a servo run's `config.toml` records (none for a run before scenarios).
pub(super) fn scenario_of(dir: &Path) -> Result<Option<String>> {
    let path = dir.join("config.toml");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    Ok(table
        .get("scenario")
        .and_then(|v| v.as_str())
        .map(str::to_string))
}

pub(super) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Mean predicted σ in the middle fifth of each label range and in its outer fifths
/// (paper: (0.3 mm, 1°) in the middle, (0.75 mm, 2.5°) at the ends).
#[derive(Debug, Clone, Serialize)]
pub struct SigmaProfile {
    pub x_centre_mm: f64,
    pub x_ends_mm: f64,
    pub yaw_centre_deg: f64,
    pub yaw_ends_deg: f64,
}

impl SigmaProfile {
    /// From `evaluate`'s `predictions.csv` (label and σ columns).
    pub(crate) fn from_predictions(path: &Path) -> Result<Self> {
        let cols = ["x_mm", "yaw_deg", "sigma_x_mm", "sigma_yaw_deg"];
        let rows: Vec<[f64; 4]> = csv_columns(path, cols)?
            .into_iter()
            .enumerate()
            .map(|(i, r)| {
                let [Some(a), Some(b), Some(c), Some(d)] = r else {
                    anyhow::bail!("{}: line {}: bad number", path.display(), i + 2)
                };
                Ok([a, b, c, d])
            })
            .collect::<Result<_>>()?;
        let band = |label: usize, sigma: usize, centre: bool| -> f64 {
            let lo = rows.iter().map(|r| r[label]).fold(f64::INFINITY, f64::min);
            let hi = rows
                .iter()
                .map(|r| r[label])
                .fold(f64::NEG_INFINITY, f64::max);
            let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
            let sel: Vec<f64> = rows
                .iter()
                .filter(|r| {
                    let u = (r[label] - mid).abs() / half.max(f64::MIN_POSITIVE);
                    if centre {
                        u <= 0.2
                    } else {
                        u >= 0.8
                    }
                })
                .map(|r| r[sigma])
                .collect();
            sel.iter().sum::<f64>() / sel.len().max(1) as f64
        };
        Ok(Self {
            x_centre_mm: band(0, 2, true),
            x_ends_mm: band(0, 2, false),
            yaw_centre_deg: band(1, 3, true),
            yaw_ends_deg: band(1, 3, false),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// σ joined with the nuisances by image name: a σ that falls with depth gives ρ = −1
    /// with depth and, with shear drawn independently of it, a small ρ with shear; images
    /// missing from targets.csv are skipped; a dataset without the columns gives None.
    #[test]
    fn sigma_drivers_join_by_image() {
        let dir = tempfile::tempdir().unwrap();
        let (pred, targets) = (dir.path().join("p.csv"), dir.path().join("t.csv"));
        let mut p = String::from("sensor_image,x_mm,sigma_x_mm,sigma_yaw_deg\n");
        let mut t = String::from("sensor_image,press_depth_mm,shear_x_mm,shear_y_mm\n");
        for i in 0..200 {
            let depth = 0.5 + i as f64 * 0.02;
            let shear = ((i * 37) % 101) as f64 / 20.0;
            t.push_str(&format!("{i:06}.png,{depth},{shear},0\n"));
            p.push_str(&format!("{i:06}.png,0,{},{}\n", 1.0 / depth, 5.0 - depth));
        }
        p.push_str("missing.png,0,1,1\n");
        std::fs::write(&pred, p).unwrap();
        std::fs::write(&targets, t).unwrap();
        let d = SigmaDrivers::read(&pred, &targets).unwrap().unwrap();
        assert_eq!(d.images, 200);
        assert!((d.depth_x + 1.0).abs() < 1e-9 && (d.depth_yaw + 1.0).abs() < 1e-9);
        assert!(d.shear_x.abs() < 0.2 && d.shear_yaw.abs() < 0.2, "{d:?}");
        std::fs::write(&targets, "sensor_image,x_mm\n000000.png,0\n").unwrap();
        assert!(SigmaDrivers::read(&pred, &targets).unwrap().is_none());
    }
}
