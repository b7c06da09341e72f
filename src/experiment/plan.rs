//! Sweeps: expand an experiment file (a job config whose values may be lists) to its runs,
//! pick a shard's share, and run them on a thread pool, skipping finished ones on resume.

use super::job::{job_from_table, load_job_shape, EstimatorChoice, JobConfig};
use super::metrics::RunMetrics;
use super::run::{run_servo_job, ModelCache};
use super::summary::{summary_name, summary_text, write_summary_plot, SummaryRow};
use super::{io_err, toml_error, write, ExperimentError};
use std::path::{Path, PathBuf};

/// One sweep axis: a dotted key and its values.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Dotted key, e.g. `servo.pi.kp_x`.
    pub key: String,
    /// The values the sweep takes (at least one).
    pub values: Vec<toml::Value>,
}

/// One run of a plan.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedRun {
    /// Position in the full cartesian product (0-based), the same in every shard.
    pub index: usize,
    /// Folder name under the experiment's output folder: the run's axis values
    /// (`disk_none_s1_kp_x=0.4`), so adding a value to a list keeps every other run's folder;
    /// `run` when nothing is swept. Two runs whose values print the same get their index
    /// appended (`_0007`).
    pub name: String,
    /// (axis key, value as text) for every axis.
    pub axis_values: Vec<(String, String)>,
    /// The run's job, checked.
    pub job: JobConfig,
}

/// An expanded experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct ExperimentPlan {
    /// The sweep axes, ordered shape, filter, seed, then by key.
    pub axes: Vec<Axis>,
    /// Every run of the cartesian product, in index order.
    pub runs: Vec<PlannedRun>,
}

pub(super) fn collect_axes(
    prefix: &str,
    table: &toml::Table,
    out: &mut Vec<Axis>,
) -> Result<(), ExperimentError> {
    for (k, v) in table {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Array(a) if a.is_empty() => {
                return Err(ExperimentError::EmptyList { key })
            }
            toml::Value::Array(a) => out.push(Axis {
                key,
                values: a.clone(),
            }),
            toml::Value::Table(t) => collect_axes(&key, t, out)?,
            _ => {}
        }
    }
    Ok(())
}

fn set_path(table: &mut toml::Table, key: &str, value: toml::Value) {
    let mut parts = key.split('.').peekable();
    let mut t = table;
    while let Some(p) = parts.next() {
        if parts.peek().is_none() {
            t.insert(p.to_string(), value);
            return;
        }
        let Some(toml::Value::Table(next)) = t.get_mut(p) else {
            return;
        };
        t = next;
    }
}

fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// A folder-name-safe short form of an axis value (a CSV path becomes its file stem).
pub(super) fn short(key: &str, v: &toml::Value) -> String {
    let text = value_text(v);
    let text = if key == "shape" && text.contains(['/', '\\', '.']) {
        Path::new(&text)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or(text)
    } else {
        text
    };
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_') {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// How many runs an experiment may have unless `--max-runs` allows more: 1000 runs are
/// hours on two cores (a lap takes seconds) and a few hundred MB of output.
pub const DEFAULT_MAX_RUNS: usize = 1000;

/// Expand an experiment file (a job config whose values may be lists) into its runs.
/// Every run's config is checked (unknown keys, values, shapes) before anything runs.
/// At most [`DEFAULT_MAX_RUNS`] runs ([`plan_experiment_limited`] for another limit).
pub fn plan_experiment(text: &str, origin: &str) -> Result<ExperimentPlan, ExperimentError> {
    plan_experiment_limited(text, origin, DEFAULT_MAX_RUNS)
}

/// The most runs any plan may have, whatever `--max-runs` says: a plan holds every run's
/// checked job in memory (about 1 KB each), so 100 000 runs are about 100 MB.
pub const MAX_RUNS_CAP: usize = 100_000;

/// [`plan_experiment`] refusing a sweep of more than `max_runs` runs (and never more than
/// [`MAX_RUNS_CAP`]) before expanding it.
pub fn plan_experiment_limited(
    text: &str,
    origin: &str,
    max_runs: usize,
) -> Result<ExperimentPlan, ExperimentError> {
    let max_runs = max_runs.min(MAX_RUNS_CAP);
    let table: toml::Table = toml::from_str(text).map_err(|e| toml_error(origin, text, e))?;
    let mut axes = Vec::new();
    collect_axes("", &table, &mut axes)?;
    let rank = |k: &str| match k {
        "shape" => 0,
        "filter" => 1,
        "seed" => 2,
        _ => 3,
    };
    axes.sort_by(|a, b| (rank(&a.key), &a.key).cmp(&(rank(&b.key), &b.key)));
    let total = axes
        .iter()
        .try_fold(1usize, |n, a| n.checked_mul(a.values.len()));
    let total = match total {
        Some(t) if t <= max_runs => t,
        _ => {
            let sizes: Vec<String> = axes
                .iter()
                .map(|a| format!("{} {}", a.values.len(), a.key))
                .collect();
            return Err(ExperimentError::TooManyRuns {
                origin: origin.to_string(),
                runs: total.map_or_else(|| "more than 2^64".into(), |t| t.to_string()),
                axes: sizes.join(" × "),
                max: max_runs,
            });
        }
    };
    let mut runs = Vec::with_capacity(total);
    let mut names = std::collections::BTreeSet::new();
    for index in 0..total {
        // Mixed-radix digits, first axis slowest.
        let mut rem = index;
        let mut picks = vec![0usize; axes.len()];
        for (i, a) in axes.iter().enumerate().rev() {
            picks[i] = rem % a.values.len();
            rem /= a.values.len();
        }
        let mut t = table.clone();
        let mut axis_values = Vec::new();
        let mut name = String::new();
        for (a, &p) in axes.iter().zip(&picks) {
            let v = a.values[p].clone();
            let label = match a.key.as_str() {
                "shape" | "filter" => short(&a.key, &v),
                "seed" => format!("s{}", short(&a.key, &v)),
                k => format!("{}={}", k.rsplit('.').next().unwrap_or(k), short(k, &v)),
            };
            if !name.is_empty() {
                name.push('_');
            }
            name.push_str(&label);
            axis_values.push((a.key.clone(), value_text(&v)));
            set_path(&mut t, &a.key, v);
        }
        if name.is_empty() {
            name.push_str("run");
        }
        if !names.insert(name.clone()) {
            name = format!("{name}_{index:04}");
            names.insert(name.clone());
        }
        let job = job_from_table(t, origin, Some(text))?;
        job.validate()?;
        runs.push(PlannedRun {
            index,
            name,
            axis_values,
            job,
        });
    }
    // Shapes are loaded once per distinct spec, so a bad file is reported before any run.
    let mut seen = std::collections::BTreeSet::new();
    for r in &runs {
        if seen.insert(r.job.shape.clone()) {
            load_job_shape(&r.job)?;
        }
    }
    Ok(ExperimentPlan { axes, runs })
}

/// [`plan_experiment`] on a file.
pub fn plan_experiment_file(path: &Path) -> Result<ExperimentPlan, ExperimentError> {
    plan_experiment_file_limited(path, DEFAULT_MAX_RUNS)
}

/// [`plan_experiment_limited`] on a file.
pub fn plan_experiment_file_limited(
    path: &Path,
    max_runs: usize,
) -> Result<ExperimentPlan, ExperimentError> {
    let text = std::fs::read_to_string(path).map_err(|e| io_err(path, e))?;
    plan_experiment_limited(&text, &path.display().to_string(), max_runs)
}

/// `--shard K/N`: K in 1..=N.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard, from 1.
    pub k: usize,
    /// The number of shards.
    pub n: usize,
}

impl std::str::FromStr for Shard {
    type Err = ExperimentError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = || ExperimentError::Shard {
            spec: s.to_string(),
        };
        let (k, n) = s.split_once('/').ok_or_else(err)?;
        let k: usize = k.trim().parse().map_err(|_| err())?;
        let n: usize = n.trim().parse().map_err(|_| err())?;
        if n == 0 || k == 0 || k > n {
            return Err(err());
        }
        Ok(Shard { k, n })
    }
}

impl Shard {
    /// Whether run `index` belongs to this shard (every N-th run, starting at K−1).
    pub fn contains(&self, index: usize) -> bool {
        index % self.n == self.k - 1
    }
}

/// How to run a plan.
#[derive(Debug, Clone, Copy, Default)]
pub struct RunOptions {
    /// Skip runs whose folder already has `metrics.json` (with the same config).
    pub resume: bool,
    /// Run only this shard's share of the plan.
    pub shard: Option<Shard>,
    /// Worker threads; 0 = the number of cores.
    pub jobs: usize,
}

/// What [`run_experiment`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct ExperimentReport {
    /// One row per run of the shard, in index order.
    pub rows: Vec<SummaryRow>,
    /// Runs executed now (not skipped).
    pub ran: usize,
    /// Runs skipped because they had finished before.
    pub skipped: usize,
    /// Where the summary was written.
    pub summary_csv: PathBuf,
}

/// The metrics of a run that finished (an interrupted or a failed run, whose metrics.json
/// says so, has not: `--resume` runs it again).
fn finished_metrics(dir: &Path) -> Option<RunMetrics> {
    let text = std::fs::read_to_string(dir.join("metrics.json")).ok()?;
    serde_json::from_str::<RunMetrics>(&text).ok().filter(|m| {
        !matches!(
            m.status,
            controller::ServoStatus::Interrupted | controller::ServoStatus::Failed
        )
    })
}

/// The summary's error text of a run that an interruption stopped or kept from starting.
pub const INTERRUPTED: &str = "interrupted";

/// Run a plan into `out`: one folder per run, then the summary CSV and plot. Runs are
/// spread over `options.jobs` threads. A failing run does not stop the others; if any
/// failed, the summary is still written and [`ExperimentError::SomeFailed`] is returned.
pub fn run_experiment(
    plan: &ExperimentPlan,
    out: &Path,
    options: RunOptions,
    on_run_done: &(dyn Fn(&SummaryRow) + Sync),
) -> Result<ExperimentReport, ExperimentError> {
    run_experiment_until(plan, out, options, on_run_done, &|| false)
}

/// [`run_experiment`], asking `stop` before each run and after every step of the runs in
/// flight (the command's SIGINT/SIGTERM): once it says `true`, no new run starts, the runs
/// in flight end with status `interrupted`, the summary is written (runs not done say
/// "interrupted") and [`ExperimentError::Interrupted`] is returned; `--resume` redoes the
/// interrupted runs.
pub fn run_experiment_until(
    plan: &ExperimentPlan,
    out: &Path,
    options: RunOptions,
    on_run_done: &(dyn Fn(&SummaryRow) + Sync),
    stop: &(dyn Fn() -> bool + Sync),
) -> Result<ExperimentReport, ExperimentError> {
    use rayon::prelude::*;
    crate::out_dir::check(out, crate::out_dir::FolderKind::Experiment)?;
    let selected: Vec<&PlannedRun> = plan
        .runs
        .iter()
        .filter(|r| options.shard.is_none_or(|s| s.contains(r.index)))
        .collect();
    // Decide what to skip, checking finished folders against the plan.
    let mut todo = Vec::new();
    let mut done_rows = Vec::new();
    for r in &selected {
        let dir = out.join(&r.name);
        let Some(m) = finished_metrics(&dir) else {
            todo.push(*r);
            continue;
        };
        if !options.resume {
            return Err(ExperimentError::NotEmpty {
                dir: out.display().to_string(),
            });
        }
        let on_disk = std::fs::read_to_string(dir.join("config.toml")).unwrap_or_default();
        if on_disk != r.job.to_toml()? {
            return Err(ExperimentError::ConfigMismatch {
                dir: dir.display().to_string(),
            });
        }
        done_rows.push(SummaryRow {
            run: r.name.clone(),
            index: r.index,
            axis_values: r.axis_values.clone(),
            metrics: Some(m),
            error: None,
        });
    }
    let skipped = done_rows.len();
    // Load every model once, up front: a missing folder fails before any run starts.
    let mut models = ModelCache::default();
    for r in &todo {
        if let (EstimatorChoice::Net, Some(m)) = (r.job.estimator, &r.job.model) {
            models.load(m)?;
        }
    }
    std::fs::create_dir_all(out).map_err(|e| io_err(out, e))?;
    let threads = if options.jobs == 0 {
        std::thread::available_parallelism().map_or(2, |n| n.get())
    } else {
        options.jobs
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| io_err(out, std::io::Error::other(e)))?;
    let new_rows: Vec<SummaryRow> = pool.install(|| {
        todo.par_iter()
            .map(|r| {
                let mut row = SummaryRow {
                    run: r.name.clone(),
                    index: r.index,
                    axis_values: r.axis_values.clone(),
                    metrics: None,
                    error: Some(INTERRUPTED.into()),
                };
                if stop() {
                    return row;
                }
                let mut models = models.clone();
                let dir = out.join(&r.name);
                // A folder left by an interrupted run is redone from scratch.
                if dir.exists() {
                    if let Err(e) = std::fs::remove_dir_all(&dir) {
                        row.error = Some(io_err(&dir, e).to_string());
                        return row;
                    }
                }
                let result = run_servo_job(&r.job, &dir, &mut models, &mut |_| {}, stop);
                match result {
                    Ok(m) if m.status == controller::ServoStatus::Interrupted => {}
                    Ok(m) => {
                        row.metrics = Some(m);
                        row.error = None;
                    }
                    Err(e) => row.error = Some(e.to_string()),
                }
                on_run_done(&row);
                row
            })
            .collect()
    });
    let ran = new_rows.len();
    let mut rows = done_rows;
    rows.extend(new_rows);
    rows.sort_by_key(|r| r.index);
    let axis_keys: Vec<String> = plan.axes.iter().map(|a| a.key.clone()).collect();
    let summary_csv = out.join(summary_name(options.shard));
    let text = summary_text(&axis_keys, &rows).map_err(|e| super::csv_err(&summary_csv, e))?;
    write(&summary_csv, &text)?;
    write_summary_plot(&axis_keys, &rows, &out.join("summary.png"))?;
    let left = rows
        .iter()
        .filter(|r| r.error.as_deref() == Some(INTERRUPTED))
        .count();
    if left > 0 {
        return Err(ExperimentError::Interrupted {
            left,
            total: rows.len(),
            summary: summary_csv.display().to_string(),
        });
    }
    let failed: Vec<&SummaryRow> = rows.iter().filter(|r| r.error.is_some()).collect();
    if let Some(first) = failed.first() {
        return Err(ExperimentError::SomeFailed {
            failed: failed.len(),
            total: rows.len(),
            first: format!("{}: {}", first.run, first.error.clone().unwrap_or_default()),
        });
    }
    Ok(ExperimentReport {
        rows,
        ran,
        skipped,
        summary_csv,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::FilterChoice;

    #[test]
    fn lists_expand_to_the_cartesian_product() -> Result<(), ExperimentError> {
        let text = r#"
            shape = ["disk", "clover"]
            filter = ["none", "kalman"]
            seed = [1, 2, 3]
            estimator = "oracle"
            [servo.pi]
            kp_x = [0.4, 0.5]
        "#;
        let plan = plan_experiment(text, "t.toml")?;
        assert_eq!(plan.runs.len(), 24);
        let keys: Vec<&str> = plan.axes.iter().map(|a| a.key.as_str()).collect();
        assert_eq!(keys, ["shape", "filter", "seed", "servo.pi.kp_x"]);
        let r = &plan.runs[0];
        assert_eq!(r.name, "disk_none_s1_kp_x=0.4");
        assert_eq!(r.job.shape, "disk");
        assert_eq!(r.job.filter, FilterChoice::None);
        assert_eq!(r.job.servo.pi.kp_x, 0.4);
        let last = &plan.runs[23];
        assert_eq!(last.job.shape, "clover");
        assert_eq!(last.job.seed, 3);
        assert_eq!(last.job.filter, FilterChoice::Kalman);
        assert_eq!(last.job.servo.pi.kp_x, 0.5);
        // Names are unique.
        let names: std::collections::BTreeSet<_> = plan.runs.iter().map(|r| &r.name).collect();
        assert_eq!(names.len(), 24);
        Ok(())
    }

    #[test]
    fn run_folders_keep_their_names_when_a_seed_is_added() -> Result<(), ExperimentError> {
        let two = plan_experiment(
            "shape = [\"disk\", \"clover\"]\nseed = [1, 2]\nestimator = \"oracle\"\n",
            "t",
        )?;
        let three = plan_experiment(
            "shape = [\"disk\", \"clover\"]\nseed = [1, 2, 3]\nestimator = \"oracle\"\n",
            "t",
        )?;
        let names = |p: &ExperimentPlan| -> std::collections::BTreeSet<String> {
            p.runs.iter().map(|r| r.name.clone()).collect()
        };
        assert!(names(&two).is_subset(&names(&three)), "{:?}", names(&three));
        // The same folder holds the same job in both plans.
        for r in &two.runs {
            let other = three.runs.iter().find(|o| o.name == r.name).unwrap();
            assert_eq!(other.job, r.job);
        }
        // Nothing swept: one run named `run`; values that print alike stay distinct.
        let one = plan_experiment("shape = \"disk\"\nestimator = \"oracle\"\n", "t")?;
        assert_eq!(one.runs[0].name, "run");
        let dup = plan_experiment(
            "shape = \"disk\"\nseed = [1, 1]\nestimator = \"oracle\"\n",
            "t",
        )?;
        assert_eq!(dup.runs[0].name, "s1");
        assert_eq!(dup.runs[1].name, "s1_0001");
        Ok(())
    }

    #[test]
    fn a_sweep_larger_than_the_limit_is_refused_before_expanding() {
        // 100 × 100 × 100 seeds and gains: 10^6 runs.
        let list = |n: usize| {
            (0..n)
                .map(|i| format!("{}", 0.1 + i as f64 * 0.001))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let seeds: Vec<String> = (0..100).map(|i| i.to_string()).collect();
        let text = format!(
            "shape = \"disk\"\nestimator = \"oracle\"\nseed = [{}]\n[servo.pi]\nkp_x = [{}]\nkp_yaw = [{}]\n",
            seeds.join(", "),
            list(100),
            list(100)
        );
        let e = plan_experiment(&text, "big.toml").unwrap_err().to_string();
        assert!(
            e.contains("big.toml") && e.contains("1000000 runs") && e.contains("--max-runs"),
            "{e}"
        );
        assert!(!e.contains('\n'));
        // With a limit that allows it, a smaller sweep of the same shape expands.
        let small = "shape = \"disk\"\nestimator = \"oracle\"\nseed = [1, 2, 3]\n";
        assert!(plan_experiment_limited(small, "s", 2).is_err());
        assert_eq!(
            plan_experiment_limited(small, "s", 3)
                .map(|p| p.runs.len())
                .ok(),
            Some(3)
        );
    }

    #[test]
    fn bad_experiment_files_are_one_line_errors() {
        use ExperimentError as E;
        let oracle = "shape = \"disk\"\nestimator = \"oracle\"";
        type Check = fn(&ExperimentError) -> bool;
        let cases: Vec<(String, Check)> = vec![
            (
                "shape = []".into(),
                |e| matches!(e, E::EmptyList { key } if key == "shape"),
            ),
            (
                format!("{oracle}\ncolour = 3"),
                |e| matches!(e, E::Parse { message, .. } if message.contains("colour")),
            ),
            (
                "shape = \"hexagon\"\nestimator = \"oracle\"".into(),
                |e| matches!(e, E::Shape { spec, .. } if spec == "hexagon"),
            ),
            (format!("{oracle}\n[servo]\nlost_distance_mm = -1"), |e| {
                matches!(e, E::InvalidPart { field: "servo", source }
                if matches!(source.downcast_ref(), Some(controller::ConfigError::NotPositive {
                    field: "lost_distance_mm", ..
                })))
            }),
            (
                format!("{oracle}\nfilter = \"none\"\n[servo]\nuse_filter = true"),
                |e| matches!(e, E::Invalid { field, .. } if field == "servo.use_filter"),
            ),
            (
                format!("{oracle}\n[oracle]\noutlier_rate = [0.0, 1.5]"),
                |e| matches!(e, E::Invalid { field, .. } if field == "oracle.outlier_rate"),
            ),
            (
                format!("{oracle}\n[oracle]\noutlier_scale = 0.5"),
                |e| matches!(e, E::Invalid { field, .. } if field == "oracle.outlier_scale"),
            ),
            (
                "shape = [\"disk\"".into(),
                |e| matches!(e, E::Parse { path, line: Some(1), .. } if path == "t.toml"),
            ),
            // A type error and an unknown key inside a table name table.key and the line
            // (the file's line, though the run's table was built from the lists).
            (format!("{oracle}\nseed = [1, \"a\"]"), |e| {
                matches!(e, E::Parse { line: Some(3), message, .. }
                    if message.starts_with("seed: invalid type: string \"a\""))
            }),
            (
                format!("{oracle}\n[servo.pi]\nkp_x = [0.4]\nkp_xx = 1"),
                |e| {
                    matches!(e, E::Parse { line: Some(5), message, .. }
                    if message.starts_with("servo.pi.kp_xx: unknown field"))
                },
            ),
            (
                format!("{oracle}\n[servo]\npi = {{ kp_yaw = \"b\" }}"),
                |e| {
                    matches!(e, E::Parse { line: Some(4), message, .. }
                    if message.starts_with("servo.pi.kp_yaw: invalid type"))
                },
            ),
        ];
        for (text, want) in cases {
            let e = plan_experiment(&text, "t.toml").unwrap_err();
            assert!(want(&e), "{text:?}: {e:?}");
            assert!(!e.to_string().contains('\n'), "{e}");
        }
        // No model named: the network runs use the default model folder.
        let plan = plan_experiment("shape = \"disk\"", "t.toml").unwrap();
        assert!(plan
            .runs
            .iter()
            .all(|r| r.job.model == Some(crate::default_model::dir())));
    }

    #[test]
    fn shards_partition_the_runs() -> Result<(), ExperimentError> {
        let shards: Vec<Shard> = ["1/3", "2/3", "3/3"]
            .iter()
            .map(|s| s.parse())
            .collect::<Result<_, _>>()?;
        for i in 0..20 {
            assert_eq!(shards.iter().filter(|s| s.contains(i)).count(), 1);
        }
        for bad in ["0/3", "4/3", "1/0", "x", "1-3"] {
            assert!(
                matches!(bad.parse::<Shard>(), Err(ExperimentError::Shard { .. })),
                "{bad}"
            );
        }
        Ok(())
    }
}
