//! `tactile-bench reproduce`: regenerate the paper's results into one folder.
//!
//! The stages are the bench's own commands, run in-process with the flags a user would type
//! (so `reproduce` cannot drift from what the commands do): generate → train → tune →
//! evaluate → servo (every shape × filter, both cores) → report. The stage sizes come from an
//! embedded TOML config (`configs/reproduce.toml`, or `configs/reproduce-quick.toml` with
//! `--quick`), or from `--config FILE`. The report, `OUT/README.md`, puts the paper's figure
//! beside ours for every number in design.md §8.

use anyhow::{bail, Context, Result};
use clap::ArgMatches;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::commands;
use crate::fsutil::write_atomic;
use crate::reproduce_report::{self as report, Summary};

const PAPER_CONFIG: &str = include_str!("../../configs/reproduce.toml");
const QUICK_CONFIG: &str = include_str!("../../configs/reproduce-quick.toml");

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The small variant (configs/reproduce-quick.toml): the whole pipeline in under 3 minutes.
    #[arg(long)]
    pub quick: bool,
    /// Folder for README.md, tables and plots.
    #[arg(long, default_value = "results")]
    pub out: PathBuf,
    /// A reproduce config (TOML) instead of the embedded one.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Folder for the dataset and the model (large; never committed). Default: OUT/work.
    #[arg(long)]
    pub work: Option<PathBuf>,
    /// Keep a complete dataset and trained model found in the work folder instead of redoing them.
    #[arg(long)]
    pub resume: bool,
}

/// What `reproduce` runs. Every stage may pass extra flags to its command verbatim.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ReproduceConfig {
    /// A name for the report ("paper", "quick").
    pub name: String,
    /// Master seed: the dataset, the split, training, MC dropout and the servo noise all derive from it.
    pub seed: u64,
    pub generate: GenerateStage,
    pub train: StageArgs,
    pub tune: StageArgs,
    pub evaluate: StageArgs,
    pub servo: ServoStage,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GenerateStage {
    /// Number of training samples (paper: the disk dataset; we use 10 000).
    pub samples: usize,
    /// Shape the dataset is collected on (paper: part of the disk).
    pub shape: String,
    #[serde(default)]
    pub args: Vec<String>,
}

#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StageArgs {
    #[serde(default)]
    pub args: Vec<String>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ServoStage {
    pub shapes: Vec<String>,
    pub filters: Vec<String>,
    #[serde(default)]
    pub args: Vec<String>,
    /// Extra runs per shape beyond the paper's filter on/off, each with its own overrides of
    /// the servo job config (the `[servo]` table of `tactile-bench servo --config`).
    #[serde(default)]
    pub variants: Vec<ServoVariant>,
}

/// A named servo variant: a filter choice plus job-config overrides.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ServoVariant {
    /// Label in the report and run-folder suffix (`disk-<name>`).
    pub name: String,
    /// `kalman` or `none`.
    pub filter: String,
    /// Keys of the job config's `[servo]` table, e.g. `{ compensate_motion = true }`.
    #[serde(default)]
    pub servo: toml::Table,
}

impl ReproduceConfig {
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        let cfg: Self =
            toml::from_str(text).map_err(|e| crate::experiment::toml_error(origin, text, &e))?;
        if cfg.generate.samples == 0 {
            bail!("{origin}: generate.samples must be > 0");
        }
        if cfg.servo.shapes.is_empty() || cfg.servo.filters.is_empty() {
            bail!("{origin}: servo.shapes and servo.filters must not be empty");
        }
        let variant_filters = cfg.servo.variants.iter().map(|v| &v.filter);
        for f in cfg.servo.filters.iter().chain(variant_filters) {
            if f != "kalman" && f != "none" {
                bail!("{origin}: servo: unknown filter '{f}' (kalman|none)");
            }
        }
        for v in &cfg.servo.variants {
            if v.name.is_empty() || cfg.servo.filters.contains(&v.name) {
                bail!(
                    "{origin}: servo.variants: name '{}' must be non-empty and differ from the filters",
                    v.name
                );
            }
        }
        Ok(cfg)
    }
}

/// Parse `argv` (no program name) into a command's clap `Args`, exactly as the CLI would.
fn parse_stage<A: clap::Args>(name: &'static str, argv: &[String]) -> Result<A> {
    let cmd = A::augment_args(clap::Command::new(name).no_binary_name(true));
    let matches: ArgMatches = cmd
        .try_get_matches_from(argv)
        .with_context(|| format!("reproduce: bad flags for '{name}': {}", argv.join(" ")))?;
    Ok(A::from_arg_matches(&matches)?)
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

struct Stages {
    total: usize,
    done: usize,
    started: Instant,
    timings: Vec<(String, f64)>,
}

impl Stages {
    fn run<T>(&mut self, name: &str, f: impl FnOnce() -> Result<T>) -> Result<T> {
        self.done += 1;
        eprintln!(
            "[{}/{}] {name} (t = {:.0} s)",
            self.done,
            self.total,
            self.started.elapsed().as_secs_f64()
        );
        let t = Instant::now();
        let out = f().with_context(|| format!("reproduce stage '{name}'"))?;
        let secs = t.elapsed().as_secs_f64();
        eprintln!("      {name} done in {secs:.1} s");
        self.timings.push((name.to_string(), secs));
        Ok(out)
    }
}

pub fn run(args: Args) -> Result<()> {
    let (text, origin) = match &args.config {
        Some(p) => (
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            s(p),
        ),
        None if args.quick => (
            QUICK_CONFIG.to_string(),
            "configs/reproduce-quick.toml".into(),
        ),
        None => (PAPER_CONFIG.to_string(), "configs/reproduce.toml".into()),
    };
    let cfg = ReproduceConfig::from_toml(&text, &origin)?;
    let out = args.out.clone();
    let work = args.work.clone().unwrap_or_else(|| out.join("work"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
    let data = work.join("data");
    let model = work.join("model");
    let seed = cfg.seed.to_string();

    let mut stages = Stages {
        total: 6,
        done: 0,
        started: Instant::now(),
        timings: Vec::new(),
    };

    // 1. Data.
    let data_complete = data.join("targets.csv").exists() && data.join("meta.json").exists();
    stages.run("generate", || {
        if args.resume && data_complete {
            eprintln!("      keeping the dataset in {}", data.display());
            return Ok(());
        }
        let mut argv = vec![
            "--samples".to_string(),
            cfg.generate.samples.to_string(),
            "--seed".into(),
            seed.clone(),
            "--shape".into(),
            cfg.generate.shape.clone(),
            "--out".into(),
            s(&data),
        ];
        argv.push(if data.exists() { "--resume" } else { "--force" }.into());
        argv.extend(cfg.generate.args.iter().cloned());
        commands::generate::run(parse_stage("generate", &argv)?)
    })?;

    // 2. Training.
    let model_complete =
        model.join("model.safetensors").exists() && model.join("model.json").exists();
    stages.run("train", || {
        if args.resume && model_complete {
            eprintln!("      keeping the model in {}", model.display());
            return Ok(());
        }
        if model.exists() {
            std::fs::remove_dir_all(&model)
                .with_context(|| format!("clearing {}", model.display()))?;
        }
        let mut argv = vec![
            "--data".to_string(),
            s(&data),
            "--out".into(),
            s(&model),
            "--seed".into(),
            seed.clone(),
        ];
        argv.extend(cfg.train.args.iter().cloned());
        commands::train::run(parse_stage("train", &argv)?)
    })?;

    // 3. Tuning p_MC by NLL on the validation split.
    stages.run("tune", || {
        let mut argv = vec!["--model".to_string(), s(&model), "--data".into(), s(&data)];
        argv.extend(cfg.tune.args.iter().cloned());
        commands::tune::run(parse_stage("tune", &argv)?)?;
        report::copy_tune_outputs(&model, &out.join("tune"))
    })?;

    // 4. Offline evaluation with the Kalman filter (paper Fig. 4).
    let offline_dir = out.join("offline");
    stages.run("evaluate", || {
        let mut argv = vec![
            "--model".to_string(),
            s(&model),
            "--data".into(),
            s(&data),
            "--out".into(),
            s(&offline_dir),
        ];
        argv.extend(cfg.evaluate.args.iter().cloned());
        commands::evaluate::run(parse_stage("evaluate", &argv)?)
    })?;

    // 5. Closed-loop servoing: every shape × filter, two runs at a time.
    let servo_dir = out.join("servo");
    // Each run: (shape, label, filter, job config file). Labels are the filter names, plus
    // one per variant, whose overrides go into a job config in the work folder.
    // A `--config JOB.toml` among the stage's args is the base every variant extends.
    let (base_job, stage_args) = split_config_arg(&cfg.servo.args)?;
    let mut runs: Vec<(String, String, String, Option<PathBuf>)> = Vec::new();
    for sh in &cfg.servo.shapes {
        for f in &cfg.servo.filters {
            runs.push((sh.clone(), f.clone(), f.clone(), base_job.1.clone()));
        }
        for v in &cfg.servo.variants {
            let mut job = base_job.0.clone();
            job.insert("shape".into(), toml::Value::String(sh.clone()));
            let mut servo = match job.remove("servo") {
                Some(toml::Value::Table(t)) => t,
                _ => toml::Table::new(),
            };
            servo.extend(v.servo.clone());
            job.insert("servo".into(), toml::Value::Table(servo));
            let path = work.join(format!("servo-{}.toml", report::run_name(sh, &v.name)));
            write_atomic(&path, toml::to_string_pretty(&job)?.as_bytes())?;
            runs.push((sh.clone(), v.name.clone(), v.filter.clone(), Some(path)));
        }
    }
    let jobs: Vec<(String, String)> = runs.iter().map(|r| (r.0.clone(), r.1.clone())).collect();
    stages.run("servo", || {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .context("building the servo thread pool")?;
        let results: Vec<Result<()>> = pool.install(|| {
            use rayon::prelude::*;
            runs.par_iter()
                .map(|(shape, label, filter, job)| {
                    let dir = servo_dir.join(report::run_name(shape, label));
                    let mut argv = vec![
                        "--model".to_string(),
                        s(&model),
                        "--shape".into(),
                        shape.clone(),
                        "--filter".into(),
                        filter.clone(),
                        "--seed".into(),
                        seed.clone(),
                        "--out".into(),
                        s(&dir),
                    ];
                    argv.extend(stage_args.iter().cloned());
                    if let Some(job) = job {
                        argv.extend(["--config".to_string(), s(job)]);
                    }
                    commands::servo::run(parse_stage("servo", &argv)?)
                        .with_context(|| format!("servo {shape} / {label}"))
                })
                .collect()
        });
        results.into_iter().collect::<Result<Vec<()>>>().map(|_| ())
    })?;

    // 6. Latency, tables, plots, README.
    let timings = stages.timings.clone();
    let started = stages.started;
    stages.run("report", || {
        let trained = estimator::Model::load(&model)?;
        let latency = report::measure_latency(&trained, &data, 40)?;
        let summary = Summary::collect(
            &cfg,
            &trained,
            &offline_dir,
            &servo_dir,
            &jobs,
            latency,
            timings,
            started.elapsed().as_secs_f64(),
        )?;
        report::plot_servo_overlays(&summary, &out)?;
        let json = serde_json::to_vec_pretty(&summary)?;
        write_atomic(&out.join("summary.json"), &json)?;
        let cfg_toml = toml::to_string_pretty(&cfg)?;
        write_atomic(&out.join("reproduce-config.toml"), cfg_toml.as_bytes())?;
        write_atomic(
            &out.join("README.md"),
            report::markdown(&summary).as_bytes(),
        )?;
        Ok(())
    })?;
    eprintln!(
        "reproduce: finished in {:.0} s; report in {}",
        stages.started.elapsed().as_secs_f64(),
        out.join("README.md").display()
    );
    Ok(())
}

/// The job config named by `--config FILE` in `args` (its table and path, or empty), and
/// the other args.
type BaseJob = (toml::Table, Option<PathBuf>);
fn split_config_arg(args: &[String]) -> Result<(BaseJob, Vec<String>)> {
    let mut rest = Vec::new();
    let mut base: BaseJob = (toml::Table::new(), None);
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let path = if a == "--config" {
            it.next().cloned()
        } else {
            a.strip_prefix("--config=").map(str::to_string)
        };
        match path {
            Some(p) => {
                let text = std::fs::read_to_string(&p).with_context(|| format!("reading {p}"))?;
                let table: toml::Table = toml::from_str(&text)
                    .map_err(|e| crate::experiment::toml_error(&p, &text, &e))?;
                base = (table, Some(PathBuf::from(p)));
            }
            None if a == "--config" => bail!("servo.args: --config needs a file"),
            None => rest.push(a.clone()),
        }
    }
    Ok((base, rest))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_configs_parse() -> Result<()> {
        let p = ReproduceConfig::from_toml(PAPER_CONFIG, "paper")?;
        let q = ReproduceConfig::from_toml(QUICK_CONFIG, "quick")?;
        assert_eq!(p.generate.samples, 10_000);
        assert!(q.generate.samples < p.generate.samples);
        Ok(())
    }

    #[test]
    fn unknown_key_is_an_error() {
        let bad = QUICK_CONFIG.replace("[generate]", "[generate]\nsamplez = 3");
        let e = ReproduceConfig::from_toml(&bad, "x").unwrap_err();
        assert!(format!("{e:#}").contains("samplez"), "{e:#}");
    }
}
