//! Helpers shared by the end-to-end tests that run the `tactile-bench` binary.
// Each test binary uses its own subset of these.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// Run the built `tactile-bench` with `args` and collect its output.
pub fn bench(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tactile-bench"))
        .args(args)
        .output()
        .expect("running tactile-bench")
}

/// A path as a `&str` argument (test paths are temp dirs, always UTF-8).
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}
