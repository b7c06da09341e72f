//! Running the stages in order: generate → train (→ train framework) → tune (→ methods) →
//! evaluate → servo (every shape × filter and variant, two at a time) → report.

use super::config::{ReproduceConfig, PAPER_CONFIG, QUICK_CONFIG};
use super::report::{self, Summary};
use super::stages::{config_key, file_text};
use crate::io::write_atomic;
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::time::Instant;

/// How `reproduce` was asked to run (the command's flags).
#[derive(Debug, Clone, clap::Args)]
pub struct ReproduceOptions {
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
    /// Keep the dataset and models in the work folder whose stages finished with the same
    /// config (`WORK/stages.json`); redo the others.
    #[arg(long)]
    pub resume: bool,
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

/// The (shape, label) of a lap the report reads.
type Lap = (String, String);

/// One servo run of the stage: its shape, report label, filter and job config file.
struct ServoRun {
    shape: String,
    label: String,
    filter: crate::experiment::FilterChoice,
    job: Option<PathBuf>,
}

/// What every stage reads: the config and its parsed stage options, the flags and the
/// folders, and the stage log and timer they record into.
struct Ctx<'a> {
    args: &'a ReproduceOptions,
    cfg: ReproduceConfig,
    /// The config's text (part of the later stages' key).
    text: String,
    stage: super::config::StageOptions,
    out: PathBuf,
    work: PathBuf,
    data: PathBuf,
    model: PathBuf,
    model_fw: PathBuf,
    framework_epochs: usize,
    log: super::stages::StageLog,
    stages: Stages,
}

/// Regenerate the paper's results into `args.out` (see the module docs for the stages):
/// one function a stage, each keyed in `WORK/stages.json` by its config and those before it.
pub fn reproduce(args: &ReproduceOptions) -> Result<()> {
    let (text, origin) = match &args.config {
        Some(p) => (
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            p.display().to_string(),
        ),
        None if args.quick => (
            QUICK_CONFIG.to_string(),
            "configs/reproduce-quick.toml".into(),
        ),
        None => (PAPER_CONFIG.to_string(), "configs/reproduce.toml".into()),
    };
    let cfg = ReproduceConfig::from_toml(&text, &origin)?;
    let stage = cfg.stage_options()?;
    let out = args.out.clone();
    let work = args.work.clone().unwrap_or_else(|| out.join("work"));
    crate::out_dir::check(&out, crate::out_dir::FolderKind::Reproduce)?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
    // Each stage's completion and config, so --resume redoes what did not finish or changed.
    let log = super::stages::StageLog::open(&work)?;
    let framework_epochs = cfg.methods.as_ref().map_or(0, |m| m.framework_epochs);
    let stages = Stages {
        total: 6 + usize::from(cfg.methods.is_some()) + usize::from(framework_epochs > 0),
        done: 0,
        started: Instant::now(),
        timings: Vec::new(),
    };
    let mut c = Ctx {
        args,
        text,
        stage,
        data: work.join("data"),
        model: work.join("model"),
        model_fw: work.join("model-framework"),
        framework_epochs,
        out,
        work,
        cfg,
        log,
        stages,
    };
    let gen_key = generate_stage(&mut c)?;
    let train_key = train_stage(&mut c, &gen_key)?;
    let fw_key = framework_stage(&mut c, &train_key)?;
    // The later stages are always redone; their records say how far a run got.
    let later_key = config_key(&[&fw_key, &c.text]);
    tune_stage(&mut c, &later_key)?;
    let methods_md = methods_stage(&mut c)?;
    let offline = evaluate_stage(&mut c, &later_key)?;
    let (runs, jobs) = servo_runs(&c, &offline)?;
    servo_stage(&mut c, &later_key, &runs)?;
    report_stage(&mut c, &later_key, &jobs, &methods_md)?;
    eprintln!(
        "reproduce: finished in {:.0} s; report in {}",
        c.stages.started.elapsed().as_secs_f64(),
        c.out.join("README.md").display()
    );
    Ok(())
}

/// 1. The dataset (kept on `--resume` when it finished with the same config).
fn generate_stage(c: &mut Ctx) -> Result<String> {
    let Ctx {
        args,
        cfg,
        stage,
        data,
        log,
        stages,
        ..
    } = c;

    let data_complete = data.join("targets.csv").exists() && data.join("meta.json").exists();
    let gen_key = config_key(&[
        &format!(
            "{:?}",
            crate::generate::GenerateOptions {
                samples: cfg.generate.samples,
                seed: cfg.seed,
                shape: cfg.generate.shape.clone(),
                out: data.clone(),
                threads: 0,
                resume: false,
                force: false,
                ..stage.generate.clone()
            }
        ),
        &file_text(stage.generate.config.as_deref())?,
    ]);
    let keep_data = args.resume && data_complete && log.finished("generate", &gen_key);
    let same_data = log.started("generate", &gen_key);
    if !keep_data {
        log.start("generate", &gen_key)?;
    }
    stages.run("generate", || {
        if keep_data {
            eprintln!("      keeping the dataset in {}", data.display());
            return Ok(());
        }
        // `--resume` finishes an interrupted dataset; otherwise the run's own work folder is
        // regenerated (its earlier dataset may come from another simulator config).
        let resume = args.resume && data.exists() && same_data;
        let opts = crate::generate::GenerateOptions {
            samples: cfg.generate.samples,
            seed: cfg.seed,
            shape: cfg.generate.shape.clone(),
            out: data.clone(),
            resume,
            force: !resume,
            ..stage.generate.clone()
        };
        println!("{}", crate::generate::generate(&opts)?);
        Ok(())
    })?;
    log.finish("generate", &gen_key)?;

    Ok(gen_key)
}

/// 2. Training the servo model.
fn train_stage(c: &mut Ctx, gen_key: &str) -> Result<String> {
    let Ctx {
        args,
        cfg,
        stage,
        data,
        model,
        log,
        stages,
        ..
    } = c;
    // 2. Training.
    let model_complete =
        model.join("model.safetensors").exists() && model.join("model.json").exists();
    let train_key = config_key(&[
        gen_key,
        &format!("{:?}", stage.train),
        &file_text(stage.train.config.as_deref())?,
    ]);
    let keep_model = args.resume && model_complete && log.finished("train", &train_key);
    if !keep_model {
        log.start("train", &train_key)?;
    }
    stages.run("train", || {
        if keep_model {
            eprintln!("      keeping the model in {}", model.display());
            return Ok(());
        }
        if model.exists() {
            std::fs::remove_dir_all(&model)
                .with_context(|| format!("clearing {}", model.display()))?;
        }
        let opts = crate::train::TrainOptions {
            data: data.clone(),
            out: model.clone(),
            seed: Some(cfg.seed),
            ..stage.train.clone()
        };
        println!("{}", crate::train::train(&opts)?);
        Ok(())
    })?;
    log.finish("train", &train_key)?;

    Ok(train_key)
}

/// 2b. The paper's framework placement on its own model (when the methods compare it).
fn framework_stage(c: &mut Ctx, train_key: &str) -> Result<String> {
    let framework_epochs = c.framework_epochs;
    let Ctx {
        args,
        cfg,
        stage,
        data,
        model_fw,
        log,
        stages,
        ..
    } = c;
    // 2b. The paper's framework placement on its own model (fewer epochs: budget).
    let fw_key = config_key(&[train_key, &framework_epochs.to_string()]);
    if framework_epochs > 0 {
        let keep_fw = args.resume
            && model_fw.join("model.safetensors").exists()
            && log.finished("train framework", &fw_key);
        if !keep_fw {
            log.start("train framework", &fw_key)?;
        }
        stages.run("train framework", || {
            if keep_fw {
                eprintln!("      keeping the model in {}", model_fw.display());
                return Ok(());
            }
            if model_fw.exists() {
                std::fs::remove_dir_all(&model_fw)
                    .with_context(|| format!("clearing {}", model_fw.display()))?;
            }
            let opts = crate::train::TrainOptions {
                data: data.clone(),
                out: model_fw.clone(),
                seed: Some(cfg.seed),
                epochs: Some(framework_epochs),
                method: Some(estimator::Method::AdfMcFramework),
                ..stage.train.clone()
            };
            println!("{}", crate::train::train(&opts)?);
            Ok(())
        })?;
        log.finish("train framework", &fw_key)?;
    }
    Ok(fw_key)
}

/// 3. Tuning p_MC (and σ0² over the methods' grid) by NLL on the validation split.
fn tune_stage(c: &mut Ctx, later_key: &str) -> Result<()> {
    let Ctx {
        cfg,
        stage,
        data,
        model,
        out,
        log,
        stages,
        ..
    } = c;
    // 3. Tuning p_MC by NLL on the validation split. With a methods comparison, σ0² is swept
    // over its grid too: left to `tune`'s default, the sweep would run at whatever σ0² the
    // folder's mc.json holds, which after the methods stage of an earlier run is that run's
    // choice, so a `--resume` would tune differently from a fresh run.
    log.start("tune", later_key)?;
    stages.run("tune", || {
        let input_var = stage.tune.input_var.clone().or_else(|| {
            cfg.methods
                .as_ref()
                .filter(|m| !m.input_vars.is_empty())
                .map(|m| {
                    m.input_vars
                        .iter()
                        .map(|v| format!("{v:e}"))
                        .collect::<Vec<_>>()
                        .join(",")
                })
        });
        let opts = crate::tune::TuneOptions {
            model: model.clone(),
            data: data.clone(),
            input_var,
            ..stage.tune.clone()
        };
        println!("{}", crate::tune::tune(&opts)?);
        report::copy_tune_outputs(model, &out.join("tune"))
    })?;
    log.finish("tune", later_key)?;

    Ok(())
}

/// 3b. The uncertainty methods side by side; returns their Markdown table (empty without).
fn methods_stage(c: &mut Ctx) -> Result<String> {
    let framework_epochs = c.framework_epochs;
    let Ctx {
        cfg,
        data,
        model,
        model_fw,
        out,
        stages,
        ..
    } = c;
    // 3b. The uncertainty methods side by side; the best by validation NLL becomes mc.json.
    let mut methods_md = String::new();
    if let Some(m) = &cfg.methods {
        stages.run("methods", || {
            let fw = (framework_epochs > 0).then_some(model_fw.as_path());
            let (_, md) =
                super::methods::compare(m, model, fw, data, &out.join("methods"), cfg.seed)?;
            methods_md = md;
            Ok(())
        })?;
    }

    Ok(methods_md)
}

/// 4. The offline evaluation (paper Fig. 4).
fn evaluate_stage(c: &mut Ctx, later_key: &str) -> Result<crate::evaluate::Offline> {
    let Ctx {
        stage,
        data,
        model,
        out,
        log,
        stages,
        ..
    } = c;
    // 4. Offline evaluation with the Kalman filter (paper Fig. 4).
    let offline_dir = out.join("offline");
    log.start("evaluate", later_key)?;
    let offline = stages.run("evaluate", || {
        let opts = crate::evaluate::EvaluateOptions {
            model: Some(model.clone()),
            data: data.clone(),
            out: offline_dir.clone(),
            ..stage.evaluate.clone()
        };
        let offline = crate::evaluate::evaluate(&opts)?;
        println!(
            "{offline}; wrote {}",
            offline_dir.join("offline.json").display()
        );
        Ok(offline)
    })?;
    log.finish("evaluate", later_key)?;

    Ok(offline)
}

/// 5a. The servo runs: every shape × filter, then the variants and the open-loop slide, each
/// with its job config (written into the work folder); and the (shape, label) of the laps
/// the report reads.
fn servo_runs(c: &Ctx, offline: &crate::evaluate::Offline) -> Result<(Vec<ServoRun>, Vec<Lap>)> {
    let Ctx {
        cfg, stage, work, ..
    } = c;
    // 5. Closed-loop servoing: every shape × filter, two runs at a time. Labels are the
    // filter names, plus one per variant, whose overrides go into a job config in the work
    // folder. A `--config JOB.toml` among the stage's args is the base every variant extends.
    let base_job = match &stage.servo.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str::<toml::Table>(&text)
                .map_err(|e| crate::experiment::toml_error(&p.display().to_string(), &text, e))?
        }
        None => toml::Table::new(),
    };
    let mut runs: Vec<ServoRun> = Vec::new();
    for sh in &cfg.servo.shapes {
        for f in &cfg.servo.filters {
            runs.push(ServoRun {
                shape: sh.clone(),
                label: f.to_string(),
                filter: *f,
                job: stage.servo.config.clone(),
            });
        }
        for v in &cfg.servo.variants {
            let mut job = base_job.clone();
            job.insert("shape".into(), toml::Value::String(sh.clone()));
            let mut servo = match job.remove("servo") {
                Some(toml::Value::Table(t)) => t,
                _ => toml::Table::new(),
            };
            servo.extend(v.servo.clone());
            if v.constant_r {
                // kalman-constant-r: R fixed at the validation mean of the method's variance.
                let mut kalman = match servo.remove("kalman") {
                    Some(toml::Value::Table(t)) => t,
                    _ => toml::Table::new(),
                };
                let mut r = toml::Table::new();
                // The same (recalibrated) scale as the per-step R the servo runs with.
                r.insert(
                    "x_mm2".into(),
                    (offline.val_mean_var_x_mm2 * offline.var_scale_x).into(),
                );
                r.insert(
                    "yaw_deg2".into(),
                    (offline.val_mean_var_yaw_deg2 * offline.var_scale_yaw).into(),
                );
                kalman.insert("constant_r".into(), toml::Value::Table(r));
                servo.insert("kalman".into(), toml::Value::Table(kalman));
            }
            job.insert("servo".into(), toml::Value::Table(servo));
            let path = work.join(format!("servo-{}.toml", report::run_name(sh, &v.name)));
            write_atomic(&path, toml::to_string_pretty(&job)?.as_bytes())?;
            runs.push(ServoRun {
                shape: sh.clone(),
                label: v.name.clone(),
                filter: v.filter,
                job: Some(path),
            });
        }
    }
    let jobs: Vec<Lap> = runs
        .iter()
        .map(|r| (r.shape.clone(), r.label.clone()))
        .collect();
    // The open-loop slide runs beside the laps but is reported on its own (its "trajectory"
    // holds the edge pose by construction, so its lap metrics mean nothing).
    if let Some(o) = &cfg.open_loop {
        let mut job = base_job.clone();
        job.insert("shape".into(), toml::Value::String(o.shape.clone()));
        let mut servo = match job.remove("servo") {
            Some(toml::Value::Table(t)) => t,
            _ => toml::Table::new(),
        };
        servo.insert("open_loop".into(), toml::Value::Boolean(true));
        servo.insert("start_x_mm".into(), toml::Value::Float(o.x_mm));
        servo.insert("start_yaw_deg".into(), toml::Value::Float(o.yaw_deg));
        job.insert("servo".into(), toml::Value::Table(servo));
        let label = report::OPEN_LOOP_LABEL.to_string();
        let path = work.join(format!("servo-{}.toml", report::run_name(&o.shape, &label)));
        write_atomic(&path, toml::to_string_pretty(&job)?.as_bytes())?;
        runs.push(ServoRun {
            shape: o.shape.clone(),
            label,
            filter: crate::experiment::FilterChoice::None,
            job: Some(path),
        });
    }
    Ok((runs, jobs))
}

/// 5b. Closed-loop servoing, two runs at a time.
fn servo_stage(c: &mut Ctx, later_key: &str, runs: &[ServoRun]) -> Result<()> {
    let Ctx {
        cfg,
        stage,
        model,
        out,
        log,
        stages,
        ..
    } = c;
    let servo_dir = out.join("servo");
    log.start("servo", later_key)?;
    stages.run("servo", || {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .context("building the servo thread pool")?;
        let results: Vec<Result<()>> = pool.install(|| {
            use rayon::prelude::*;
            runs.par_iter()
                .map(|r| {
                    let opts = crate::experiment::ServoOptions {
                        model: Some(model.clone()),
                        shape: Some(r.shape.clone()),
                        filter: Some(r.filter),
                        seed: Some(cfg.seed),
                        out: servo_dir.join(report::run_name(&r.shape, &r.label)),
                        config: r.job.clone(),
                        ..stage.servo.clone()
                    };
                    // The run folders are this report's own: a rerun (or `--resume`) replaces
                    // them, while `servo` itself never overwrites a non-empty folder.
                    if opts.out.exists() {
                        std::fs::remove_dir_all(&opts.out)
                            .with_context(|| format!("clearing {}", opts.out.display()))?;
                    }
                    let done = crate::experiment::servo(&opts)
                        .with_context(|| format!("servo {} / {}", r.shape, r.label))?;
                    println!("{done}");
                    Ok(())
                })
                .collect()
        });
        results.into_iter().collect::<Result<Vec<()>>>().map(|_| ())
    })?;
    log.finish("servo", later_key)?;

    Ok(())
}

/// 6. Latency, tables, plots, README (and the servo model published as the default model).
fn report_stage(c: &mut Ctx, later_key: &str, jobs: &[Lap], methods_md: &str) -> Result<()> {
    let Ctx {
        cfg,
        data,
        model,
        out,
        log,
        stages,
        ..
    } = c;
    let offline_dir = out.join("offline");
    let servo_dir = out.join("servo");
    // 6. Latency, tables, plots, README.
    let timings = stages.timings.clone();
    let started = stages.started;
    log.start("report", later_key)?;
    stages.run("report", || {
        report::publish_model(model, &out.join("model"))?;
        let trained = estimator::Model::load(model)?;
        let latency = report::measure_latency(&trained, data, 40)?;
        let summary = Summary::collect(
            cfg,
            &trained,
            &offline_dir,
            data,
            &servo_dir,
            jobs,
            latency,
            timings,
            started.elapsed().as_secs_f64(),
        )?;
        report::plot_servo_overlays(&summary, out)?;
        let json = serde_json::to_vec_pretty(&summary)?;
        write_atomic(&out.join("summary.json"), &json)?;
        let cfg_toml = toml::to_string_pretty(&cfg)?;
        write_atomic(&out.join("reproduce-config.toml"), cfg_toml.as_bytes())?;
        let mut md = report::markdown(&summary);
        if !methods_md.is_empty() {
            md.push('\n');
            md.push_str(methods_md);
        }
        write_atomic(&out.join("README.md"), md.as_bytes())?;
        Ok(())
    })?;
    log.finish("report", later_key)?;
    Ok(())
}
