//! What `reproduce` runs: the stage sizes and each stage's extra flags, from a TOML file
//! (`configs/reproduce.toml`, `configs/reproduce-quick.toml` or the user's own).
//!
//! A stage's `args` are the flags a user would give that command. They are parsed once, when
//! the config is loaded, into the stage's typed options ([`StageOptions`]), the same structs
//! the commands parse their flags into, so `reproduce` cannot drift from what the commands do
//! and a bad flag is reported before any stage runs.

use crate::evaluate::EvaluateOptions;
use crate::experiment::{FilterChoice, ServoOptions};
use crate::generate::GenerateOptions;
use crate::train::TrainOptions;
use crate::tune::TuneOptions;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

/// The embedded paper-sized config.
pub(crate) const PAPER_CONFIG: &str = include_str!("../../configs/reproduce.toml");
/// The embedded `--quick` config.
pub(crate) const QUICK_CONFIG: &str = include_str!("../../configs/reproduce-quick.toml");

/// What `reproduce` runs. Every stage may pass extra flags to its command verbatim.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ReproduceConfig {
    /// A name for the report ("paper", "quick").
    pub name: String,
    /// Master seed: the dataset, the split, training, MC dropout and the servo noise all derive from it.
    pub seed: u64,
    /// The dataset stage.
    pub generate: GenerateStage,
    /// Extra `train` flags.
    pub train: StageArgs,
    /// Extra `tune` flags.
    pub tune: StageArgs,
    /// Extra `evaluate` flags.
    pub evaluate: StageArgs,
    /// The closed-loop stage.
    pub servo: ServoStage,
    /// The uncertainty methods side by side (absent: only the tuned one is evaluated).
    #[serde(default)]
    pub methods: Option<MethodsStage>,
    /// An open-loop slide with the trained model (no correction applied), to measure how the
    /// estimator's error persists from one step to the next along a slide.
    #[serde(default)]
    pub open_loop: Option<OpenLoopStage>,
}

/// The methods stage: each method tuned on validation and assessed on the test split
/// (`estimator::assess`), the one with the lowest validation NLL becoming the model's.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MethodsStage {
    /// Methods run on the trained model (`adf-mc-head`, `hetero`, `hetero-mc`, ...).
    pub compare: Vec<estimator::Method>,
    /// p_MC values swept for the sampling methods.
    pub p: Vec<f64>,
    /// ADF input variances σ0² swept jointly with p (empty: the model's).
    #[serde(default)]
    pub input_vars: Vec<f64>,
    /// Epochs of a second model trained with the framework's dropout placement for
    /// `adf-mc-framework` (0: not trained). Same data, split and seed.
    #[serde(default)]
    pub framework_epochs: usize,
    /// Validation images used to tune and baseline the framework model (0 = all; its every
    /// MC sample runs the whole network, ≈ 10–40 ms an image on 2 cores).
    #[serde(default)]
    pub framework_max_images: usize,
    /// p_MC values swept for the framework model (empty: `p`).
    #[serde(default)]
    pub framework_p: Vec<f64>,
}

/// The open-loop slide: one lap of `shape` holding the edge pose (`x_mm`, `yaw_deg`), no
/// filter, written to `servo/<shape>-open-loop/`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OpenLoopStage {
    /// Shape to slide along.
    pub shape: String,
    /// The held distance from the edge along the outward normal, mm.
    pub x_mm: f64,
    /// The held heading relative to the edge normal, degrees.
    pub yaw_deg: f64,
}

/// The dataset stage.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GenerateStage {
    /// Number of training samples (paper: the disk dataset; we use 10 000).
    pub samples: usize,
    /// Shape the dataset is collected on (paper: part of the disk).
    pub shape: String,
    /// Extra `generate` flags.
    #[serde(default)]
    pub args: Vec<String>,
}

/// A stage that takes only extra flags.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StageArgs {
    #[serde(default)]
    /// Extra flags of the stage's command.
    pub args: Vec<String>,
}

/// The closed-loop stage: every shape × filter, and the variants.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ServoStage {
    /// Shapes to servo around.
    pub shapes: Vec<String>,
    /// Filters per shape (any `--filter` value: `none`, `kalman`, `kalman-compensated`, ...).
    pub filters: Vec<FilterChoice>,
    /// Extra `servo` flags; a `--config JOB.toml` among them is the base every variant extends.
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
    /// The filter (any `--filter` value).
    pub filter: FilterChoice,
    /// `kalman-constant-r`: fix the filter's R at the validation mean of the method's
    /// variance (from `evaluate`), instead of the per-step R_k. Default false.
    #[serde(default)]
    pub constant_r: bool,
    /// Keys of the job config's `[servo]` table, e.g. `{ compensate_motion = true }`.
    #[serde(default)]
    pub servo: toml::Table,
}

impl ReproduceConfig {
    /// Parse and check a config; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        let cfg: Self =
            toml::from_str(text).map_err(|e| crate::experiment::toml_error(origin, text, e))?;
        if cfg.generate.samples == 0 {
            bail!("{origin}: generate.samples must be > 0");
        }
        if cfg.servo.shapes.is_empty() || cfg.servo.filters.is_empty() {
            bail!("{origin}: servo.shapes and servo.filters must not be empty");
        }
        if let Some(o) = &cfg.open_loop {
            if !(o.x_mm.is_finite() && o.yaw_deg.is_finite()) {
                bail!("{origin}: open_loop: x_mm and yaw_deg must be finite");
            }
        }
        for v in &cfg.servo.variants {
            if v.name == "open-loop" {
                bail!("{origin}: servo.variants: the name 'open-loop' is the open-loop slide's");
            }
            if v.name.is_empty() || cfg.servo.filters.iter().any(|f| f.as_str() == v.name) {
                bail!(
                    "{origin}: servo.variants: name '{}' must be non-empty and differ from the filters",
                    v.name
                );
            }
        }
        Ok(cfg)
    }

    /// Each stage's options from its `args`. The flags `reproduce` sets itself (paths, the
    /// seed, shape and filter) hold placeholders here, replaced per run; giving one of them
    /// in `args` is an error, as it would be on the command line.
    pub(crate) fn stage_options(&self) -> Result<StageOptions> {
        const P: &str = "-";
        let generate = parse_stage(
            "generate",
            &["--samples", "1", "--seed", "0", "--shape", P, "--out", P],
            &self.generate.args,
        )?;
        let train = parse_stage(
            "train",
            &["--data", P, "--out", P, "--seed", "0"],
            &self.train.args,
        )?;
        let tune = parse_stage("tune", &["--model", P, "--data", P], &self.tune.args)?;
        let evaluate = parse_stage(
            "evaluate",
            &["--model", P, "--data", P, "--out", P],
            &self.evaluate.args,
        )?;
        let servo = parse_stage(
            "servo",
            &[
                "--model", P, "--shape", P, "--filter", "none", "--seed", "0", "--out", P,
            ],
            &self.servo.args,
        )?;
        Ok(StageOptions {
            generate,
            train,
            tune,
            evaluate,
            servo,
        })
    }
}

/// The stages' typed options, as the config's `args` set them.
#[derive(Debug, Clone)]
pub(crate) struct StageOptions {
    pub(crate) generate: GenerateOptions,
    pub(crate) train: TrainOptions,
    pub(crate) tune: TuneOptions,
    pub(crate) evaluate: EvaluateOptions,
    pub(crate) servo: ServoOptions,
}

/// Parse `fixed` + `extra` flags (no program name) into a stage's options, exactly as the
/// command line would.
fn parse_stage<A: clap::Args + clap::FromArgMatches>(
    name: &'static str,
    fixed: &[&str],
    extra: &[String],
) -> Result<A> {
    let cmd = A::augment_args(clap::Command::new(name).no_binary_name(true));
    let argv = fixed
        .iter()
        .map(|s| s.to_string())
        .chain(extra.iter().cloned());
    let matches = cmd
        .try_get_matches_from(argv)
        .with_context(|| format!("reproduce: bad flags for '{name}': {}", extra.join(" ")))?;
    Ok(A::from_arg_matches(&matches)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_configs_parse() -> Result<()> {
        let p = ReproduceConfig::from_toml(PAPER_CONFIG, "paper")?;
        let q = ReproduceConfig::from_toml(QUICK_CONFIG, "quick")?;
        assert_eq!(p.generate.samples, 12_000);
        assert!(q.generate.samples < p.generate.samples);
        let full = p.stage_options()?;
        assert_eq!(
            (full.train.epochs, full.train.cal_fraction),
            (Some(40), Some(0.1))
        );
        let stages = q.stage_options()?;
        assert_eq!(stages.train.epochs, Some(12));
        assert_eq!(stages.tune.samples, 13);
        Ok(())
    }

    #[test]
    fn unknown_key_is_an_error() {
        let bad = QUICK_CONFIG.replace("[generate]", "[generate]\nsamplez = 3");
        let e = ReproduceConfig::from_toml(&bad, "x").unwrap_err();
        let parse = e.downcast_ref::<crate::experiment::ExperimentError>();
        assert!(
            matches!(parse, Some(crate::experiment::ExperimentError::Parse { message, .. })
                if message.contains("samplez")),
            "{e:#}"
        );
    }

    /// `servo.filters` is typed (`FilterChoice`): an unknown name is a one-line error naming
    /// the file, its line and the value (it used to be a string matched with a Kalman
    /// fallback); every known name parses to itself.
    #[test]
    fn an_unknown_servo_filter_is_a_one_line_error_naming_the_file_and_value() -> Result<()> {
        let bad = QUICK_CONFIG.replace(
            "filters = [\"none\", \"kalman\"]",
            "filters = [\"none\", \"kalmann\"]",
        );
        assert_ne!(bad, QUICK_CONFIG);
        // The message (the binary prints it; the TOML parser's own cause it quotes).
        let e = ReproduceConfig::from_toml(&bad, "my-reproduce.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("my-reproduce.toml") && e.contains("kalmann") && !e.contains('\n'),
            "{e}"
        );
        // (Two names are the quick config's variant labels, which must differ from filters.)
        let labels = ["kalman-constant-r", "kalman-compensated"];
        for f in FilterChoice::ALL
            .into_iter()
            .filter(|f| !labels.contains(&f.as_str()))
        {
            let text = QUICK_CONFIG.replace(
                "filters = [\"none\", \"kalman\"]",
                &format!("filters = [\"{}\"]", f.as_str()),
            );
            assert_eq!(ReproduceConfig::from_toml(&text, "x")?.servo.filters, [f]);
        }
        Ok(())
    }

    #[test]
    fn a_flag_reproduce_sets_itself_is_refused() -> Result<()> {
        let mut cfg = ReproduceConfig::from_toml(QUICK_CONFIG, "quick")?;
        cfg.train.args = vec!["--seed".into(), "9".into()];
        let e = cfg.stage_options().unwrap_err();
        assert!(e.downcast_ref::<clap::Error>().is_some(), "{e:#}");
        Ok(())
    }
}
