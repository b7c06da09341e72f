//! `tactile-bench experiment`: batch servo runs over the cartesian product of a config's
//! lists.
//!
//! `experiment CONFIG.toml --out DIR [--resume] [--shard K/N] [--jobs N] [--max-runs N]`:
//! CONFIG is a job config (the keys of `configs/quick.toml`) in which any value may be a
//! list; every combination becomes a run folder named by its values
//! (`DIR/disk_kalman_s1_kp_x=0.4/`; adding a value to a list keeps the other folders) with
//! `config.toml`,
//! `trajectory.csv`, `trajectory.png` and, written last, `metrics.json` (its presence means
//! the run finished). `DIR/summary.csv` (one row per run) and `DIR/summary.png` sum it up.
//! `--resume` skips finished runs (their config must match); `--shard K/N` (1 ≤ K ≤ N) runs
//! only runs K−1, K−1+N, ... and writes `summary-shard-K-of-N.csv`, so a cluster array job
//! can split a sweep; `experiment merge DIR... [--out OUT]` (or `--merge DIR...`) joins the
//! shards' summaries into `OUT/summary.csv` (default: the first DIR). A sweep of more than
//! 1000 runs is refused before anything runs unless `--max-runs` allows it. SIGINT/SIGTERM
//! start no new run, end the runs in flight after their current step (status
//! `interrupted`), write the summary and exit 130; `--resume` redoes those runs.

use anyhow::{bail, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::path::PathBuf;
use tactile_bench::experiment::{
    merge_summaries, plan_experiment_file_limited, run_experiment_until, ExperimentError,
    RunOptions, Shard, DEFAULT_MAX_RUNS, MAX_RUNS_CAP,
};
use tactile_bench::interrupt::{Interrupt, Interrupted};

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    pub command: Option<Command>,
    /// Experiment config TOML (lists expand to the cartesian product).
    pub config: Option<PathBuf>,
    /// Output folder (for merge: where the merged summary goes; default the first DIR).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Skip runs that already finished (their metrics.json exists).
    #[arg(long)]
    pub resume: bool,
    /// Run only shard K of N (1-based): runs K−1, K−1+N, K−1+2N, ...
    #[arg(long, value_name = "K/N", allow_hyphen_values = true)]
    pub shard: Option<String>,
    /// Allow a sweep of up to this many runs (default 1000), in [1, 100000] (a plan holds
    /// every run in memory, about 1 KB each).
    #[arg(long, value_name = "N", default_value_t = DEFAULT_MAX_RUNS,
          value_parser = tactile_bench::args::int_in(1usize, MAX_RUNS_CAP))]
    pub max_runs: usize,
    /// Parallel runs, in [0, 256] (0, the default: one per core).
    #[arg(long, default_value_t = 0, value_parser = tactile_bench::args::int_in(0usize, 256))]
    pub jobs: usize,
    /// Merge the summaries of these experiment folders instead of running.
    #[arg(long, value_name = "DIR", num_args = 1..)]
    pub merge: Vec<PathBuf>,
}

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Join shards' summaries into one summary.csv and summary.png.
    Merge {
        /// Experiment (or shard) output folders.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Where to write the merged summary (default: the first DIR).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

fn merge(dirs: Vec<PathBuf>, out: Option<PathBuf>) -> Result<()> {
    let out = match out.or_else(|| dirs.first().cloned()) {
        Some(o) => o,
        None => bail!("merge needs at least one folder"),
    };
    println!("{}", merge_summaries(&dirs, &out)?);
    Ok(())
}

pub fn run(args: Args) -> Result<()> {
    if let Some(Command::Merge { dirs, out }) = args.command {
        return merge(dirs, out);
    }
    if !args.merge.is_empty() {
        return merge(args.merge, args.out);
    }
    let Some(config) = args.config else {
        bail!("missing CONFIG.toml (or `experiment merge DIR...`)");
    };
    let Some(out) = args.out else {
        bail!("missing --out DIR");
    };
    let shard: Option<Shard> = args.shard.as_deref().map(str::parse).transpose()?;
    let plan = plan_experiment_file_limited(&config, args.max_runs)?;
    let selected = plan
        .runs
        .iter()
        .filter(|r| shard.is_none_or(|s| s.contains(r.index)))
        .count();
    let bar = ProgressBar::with_draw_target(Some(selected as u64), ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template("experiment [{bar:40}] {pos}/{len} runs {msg} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let options = RunOptions {
        resume: args.resume,
        shard,
        jobs: args.jobs,
    };
    let on_done = |row: &tactile_bench::experiment::SummaryRow| {
        bar.set_message(row.run.clone());
        bar.inc(1);
    };
    let stop = Interrupt::install()?;
    let report = run_experiment_until(&plan, &out, options, &on_done, &|| stop.requested());
    bar.finish_and_clear();
    let report = match report {
        Err(e @ ExperimentError::Interrupted { .. }) => {
            return Err(Interrupted(e.to_string()).into())
        }
        r => r?,
    };
    println!(
        "{} runs: {} ran, {} already finished; summary in {}",
        report.rows.len(),
        report.ran,
        report.skipped,
        report.summary_csv.display()
    );
    Ok(())
}
