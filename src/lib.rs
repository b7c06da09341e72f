//! The `tactile-bench` package: where the four library crates meet.
//!
//! `shapes`, `sim`, `estimator` and `controller` never depend on each other except through
//! `shapes`; this crate adapts them to one another (the sim robot backend, the estimator
//! behind the controller's estimator trait), runs experiments and writes reports. The binary
//! in `main.rs` only parses arguments and calls [`commands`].

pub mod backend;
pub mod commands;
pub mod estimate;
pub mod experiment;
pub mod fsutil;
pub mod report;
pub mod reproduce_report;
pub mod stats;
