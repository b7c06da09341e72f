//! The `tactile-bench` package: where the library crates meet.
//!
//! `shapes`, `sim`, `estimator`, `controller` and `hardware` never depend on each other
//! except through `shapes` and `controller`; this crate adapts them to one another (the sim
//! robot backend, the estimator behind the controller's estimator trait), runs the stages a
//! user runs (generate, train, tune, evaluate, servo, experiments, reproduce) and writes their
//! reports. The binary in `src/bin/tactile-bench` only parses arguments and calls one
//! function here (or in a library crate) per command.
//!
//! A stage takes a typed options struct ([`generate::GenerateOptions`],
//! [`train::TrainOptions`], [`tune::TuneOptions`], [`evaluate::EvaluateOptions`],
//! [`experiment::ServoOptions`]) and returns a typed result or a typed error
//! ([`error::StageError`], [`experiment::ExperimentError`]). The options derive
//! `clap::Args`, so the command line and `reproduce`'s config parse the same flags the same
//! way.

#![warn(missing_docs)]

pub mod args;
pub mod backend;
pub mod default_model;
pub mod error;
pub mod estimate;
pub mod evaluate;
pub mod experiment;
pub mod fingerprint;
pub mod generate;
pub mod interrupt;
pub mod io;
pub mod layout;
pub mod out_dir;
mod plot;
#[cfg(feature = "rerun")]
pub mod recording;
pub mod reproduce;
pub mod stats;
pub mod train;
pub mod tune;
