//! Helpers shared by the end-to-end tests that run the `tactile-bench` binary.
// Each test binary uses its own subset of these.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// Run the built `tactile-bench` with `args` and collect its output.
pub fn bench(args: &[&str]) -> Output {
    bench_with_env(&[], args)
}

/// [`bench`] with these environment variables set.
pub fn bench_with_env(env: &[(&str, &str)], args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tactile-bench"))
        .envs(env.iter().copied())
        .args(args)
        .output()
        .expect("running tactile-bench")
}

/// A path as a `&str` argument (test paths are temp dirs, always UTF-8).
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Assert that a run failed with exit code 2 and exactly one `error:` line containing
/// `needle`.
pub fn assert_one_line_error(out: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "stderr: {err}");
    assert!(lines[0].contains(needle), "expected '{needle}' in: {err}");
}
