//! `reproduce`: regenerate the paper's results into one folder.
//!
//! The stages are the bench's own library calls, the ones the commands make, driven through
//! their typed options: generate → train → tune → evaluate → servo (every shape × filter
//! and variant, two at a time) → report. The stage sizes and extra flags come from an
//! embedded TOML config (`configs/reproduce.toml`, or `configs/reproduce-quick.toml` with
//! `--quick`), or from `--config FILE` (`config.rs`). The report, `OUT/README.md`
//! (`report/`), puts the paper's figure beside ours for every number it compares, and states
//! each fidelity check it makes (the list is in `docs/fidelity.md`). `WORK/stages.json`
//! (`stages.rs`) records each stage's completion and config for `--resume`.

mod config;
mod methods;
mod report;
mod run;
mod sigma_ceiling;
pub mod stages;
pub mod study;

pub use config::{
    GenerateStage, MethodsStage, ReproduceConfig, ServoStage, ServoVariant, StageArgs,
};
pub use run::{reproduce, ReproduceOptions};
