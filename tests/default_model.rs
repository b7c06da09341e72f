//! The default model (`results/model`, or `$TACTILE_BENCH_MODEL`): used by `predict`,
//! `evaluate`, `servo` and `bench estimator` when no `--model` is given; a missing one is a
//! one-line error naming the folder.

mod common;
use common::{s, tiny_training};
use std::path::Path;
use std::process::{Command, Output};

type R = Result<(), Box<dyn std::error::Error>>;

fn bench_env(args: &[&str], model_env: Option<&Path>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_tactile-bench"));
    c.args(args);
    match model_env {
        Some(p) => c.env("TACTILE_BENCH_MODEL", p),
        None => c.env_remove("TACTILE_BENCH_MODEL"),
    };
    c.output().expect("running tactile-bench")
}

const TINY: &str =
    "epochs = 1\nbatch_size = 8\nseed = 3\ntest_fraction = 0.25\n[net]\nwidth = 4\nhidden = 16\n";

#[test]
fn commands_fall_back_to_the_default_model() -> R {
    let tmp = tempfile::tempdir()?;
    let (data, cfg, model) = tiny_training(tmp.path(), 50, 5, TINY)?;
    let out = bench_env(
        &[
            "train",
            "--data",
            s(&data),
            "--out",
            s(&model),
            "--config",
            s(&cfg),
        ],
        None,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let img = data.join("images").join("000003.png");
    // predict without --model reads $TACTILE_BENCH_MODEL: the same numbers as --model.
    let given = bench_env(
        &[
            "predict",
            "--deterministic",
            "--json",
            "--model",
            s(&model),
            s(&img),
        ],
        None,
    );
    let default = bench_env(
        &["predict", "--deterministic", "--json", s(&img)],
        Some(&model),
    );
    assert!(
        default.status.success(),
        "{}",
        String::from_utf8_lossy(&default.stderr)
    );
    assert_eq!(given.stdout, default.stdout);
    let v: serde_json::Value = serde_json::from_slice(&default.stdout)?;
    assert!(v[0]["x_mm"].is_f64() && v[0]["yaw_deg"].is_f64(), "{v}");
    // evaluate too.
    let eval = tmp.path().join("eval");
    let out = bench_env(
        &["evaluate", "--data", s(&data), "--out", s(&eval)],
        Some(&model),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(eval.join("offline.json").is_file());

    // A missing default: one line naming the folder, exit 2, for every command.
    let gone = tmp.path().join("no-such-model");
    let lap = tmp.path().join("lap");
    for args in [
        vec!["predict", s(&img)],
        vec!["evaluate", "--data", s(&data), "--out", s(&eval)],
        vec!["servo", "--shape", "disk", "--out", s(&lap)],
        vec!["bench", "estimator", "--iters", "1", "--no-train"],
    ] {
        let out = bench_env(&args, Some(&gone));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
        assert_eq!(lines.len(), 1, "{args:?}: {err}");
        assert!(
            lines[0].contains("no-such-model") && lines[0].contains("--model"),
            "{args:?}: {err}"
        );
    }
    Ok(())
}

/// The committed default model (results/model) drives a full lap with no model argument.
#[test]
fn servo_without_a_model_completes_a_lap_with_the_committed_model() -> R {
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("results/model");
    assert!(
        committed.join("model.json").is_file(),
        "{} is missing: run `tactile-bench reproduce`",
        committed.display()
    );
    let tmp = tempfile::tempdir()?;
    let lap = tmp.path().join("lap");
    let out = bench_env(&["servo", "--shape", "disk", "--out", s(&lap)], None);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(lap.join("metrics.json"))?)?;
    assert_eq!(m["status"], "completed", "{m}");
    let cfg = std::fs::read_to_string(lap.join("config.toml"))?;
    assert!(cfg.contains("results/model"), "{cfg}");
    Ok(())
}
