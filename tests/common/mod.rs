//! Helpers shared by the end-to-end tests that run the `tactile-bench` binary.
// Each test binary uses its own subset of these.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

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

/// A tiny training set-up in `dir`: a synthetic dataset of `samples` images drawn with
/// `seed` in `dir/data`, the train config `config` in `dir/tiny.toml`, and the model folder
/// to train into, `dir/model` (not made). Returns (data, config, model).
pub fn tiny_training(
    dir: &Path,
    samples: usize,
    seed: u64,
    config: &str,
) -> Result<(PathBuf, PathBuf, PathBuf), Box<dyn std::error::Error>> {
    let data = dir.join("data");
    estimator::data::write_synthetic(&data, samples, seed)?;
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, config)?;
    Ok((data, cfg, dir.join("model")))
}

/// Write the servo job config `job` to `dir/job.toml`, run `servo --config` on it into
/// `dir/OUT_NAME`, and assert that it is refused with one `error:` line containing `needle`.
pub fn assert_servo_job_refused(
    dir: &Path,
    job: &str,
    out_name: &str,
    needle: &str,
) -> std::io::Result<()> {
    let path = dir.join("job.toml");
    std::fs::write(&path, job)?;
    let out = dir.join(out_name);
    assert_one_line_error(
        &bench(&["servo", "--config", s(&path), "--out", s(&out)]),
        needle,
    );
    Ok(())
}

/// Start the built `tactile-bench` with `args`, its output piped (for the signal tests).
pub fn spawn_bench(args: &[&str]) -> std::io::Result<Child> {
    Command::new(env!("CARGO_BIN_EXE_tactile-bench"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
}
