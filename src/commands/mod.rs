//! One module per subcommand: each has a clap `Args` and a `run`.

pub mod abb_emulator;
pub mod bench_estimator;
pub mod bench_sim;
pub mod evaluate;
pub mod experiment;
pub mod generate;
pub mod metrics;
pub mod montage;
pub mod predict;
pub mod render;
pub mod reproduce;
pub mod servo;
pub mod shapes;
pub mod train;
pub mod tune;
