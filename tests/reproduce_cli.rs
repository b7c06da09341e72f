//! `tactile-bench reproduce` end to end on a tiny config: every stage runs through the real
//! commands and the report names every number it promises.

use std::path::Path;
use std::process::Command;

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn bench() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tactile-bench"))
}

fn write_tiny_config(dir: &Path) -> std::io::Result<std::path::PathBuf> {
    let job = dir.join("servo-job.toml");
    std::fs::write(&job, "shape = \"disk\"\n[servo]\nmax_steps = 25\n")?;
    let cfg = dir.join("tiny.toml");
    std::fs::write(
        &cfg,
        format!(
            r#"name = "tiny"
seed = 3
[generate]
samples = 120
shape = "disk"
[train]
args = ["--epochs", "1", "--width", "4"]
[tune]
args = ["--p", "0.0:0.5:0.25", "--samples", "3"]
[evaluate]
args = []
[servo]
shapes = ["disk"]
filters = ["none", "kalman"]
args = ["--config", "{}"]
[methods]
compare = ["adf-mc-head"]
p = [0.1, 0.5]
input_vars = [1e-4, 1e-2]
[[servo.variants]]
name = "kalman-compensated"
filter = "kalman"
servo = {{ compensate_motion = true, max_steps = 25 }}
"#,
            job.display()
        ),
    )?;
    Ok(cfg)
}

#[test]
fn tiny_reproduce_writes_the_report() -> TestResult {
    let tmp = tempfile::tempdir()?;
    let cfg = write_tiny_config(tmp.path())?;
    let out = tmp.path().join("out");
    let run = bench()
        .args(["reproduce", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()?;
    assert!(
        run.status.success(),
        "reproduce failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    let md = std::fs::read_to_string(out.join("README.md"))?;
    for needle in [
        "## Offline pose estimation",
        "MAE x, raw (mm) | 0.325 |",
        "| disk | none |",
        "| disk | kalman |",
        "| disk | kalman-compensated |",
        "## Fidelity checks",
        "probabilistic / deterministic",
    ] {
        assert!(md.contains(needle), "README.md lacks {needle:?}:\n{md}");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json"))?)?;
    assert_eq!(summary["servo"].as_array().map(Vec::len), Some(3));
    let variant: String =
        std::fs::read_to_string(out.join("servo/disk-kalman-compensated/config.toml"))?;
    assert!(variant.contains("compensate_motion = true"), "{variant}");
    assert!(summary["offline"]["mae_x_mm"].as_f64().is_some());
    for f in [
        "disk-trajectories.png",
        "offline/offline.json",
        "tune/tune.csv",
        "servo/disk-kalman/trajectory.csv",
        "reproduce-config.toml",
        "model/model.json",
        "model/model.safetensors",
        "model/mc.json",
        "model/train_log.csv",
    ] {
        assert!(out.join(f).exists(), "missing {f}");
    }
    // The published default model is the servo model, and loads.
    let published = estimator::Model::load(&out.join("model"))?;
    assert!(published.is_tuned());
    // A rerun into the same folder replaces its servo runs (`servo` alone refuses a
    // non-empty folder; the report owns these), and resuming tunes as the fresh run did
    // (the tune stage sweeps the methods' σ0² grid, not the σ0² the methods stage left in
    // the model's mc.json).
    let fresh_tune = std::fs::read_to_string(out.join("tune/tune.csv"))?;
    let fresh_offline = std::fs::read_to_string(out.join("offline/offline.json"))?;
    let again = bench()
        .args(["reproduce", "--resume", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()?;
    assert!(
        again.status.success(),
        "reproduce --resume into its own folder failed: {}",
        String::from_utf8_lossy(&again.stderr)
    );
    assert!(out.join("servo/disk-kalman/trajectory.csv").exists());
    assert_eq!(
        std::fs::read_to_string(out.join("tune/tune.csv"))?,
        fresh_tune,
        "tune/tune.csv after --resume"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("offline/offline.json"))?,
        fresh_offline,
        "offline/offline.json after --resume"
    );
    Ok(())
}

#[test]
fn a_bad_reproduce_config_is_one_line_and_exit_2() -> TestResult {
    let tmp = tempfile::tempdir()?;
    let cfg = tmp.path().join("bad.toml");
    std::fs::write(&cfg, "name = \"x\"\nseed = 1\nsamplez = 4\n")?;
    let run = bench()
        .args(["reproduce", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(tmp.path().join("o"))
        .output()?;
    assert_eq!(run.status.code(), Some(2));
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("bad.toml"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    Ok(())
}
