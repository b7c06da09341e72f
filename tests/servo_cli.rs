//! The `servo` and `experiment` commands end to end on the simulator with the oracle
//! estimator (no network needed): output files, determinism, bad input (one-line error,
//! exit 2), a robot error mid-run, resuming an interrupted experiment, shards and merge.

mod common;
use common::{assert_one_line_error, assert_servo_job_refused, bench, s};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, SystemTime};

type R = Result<(), Box<dyn std::error::Error>>;

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "exit {:?}: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The CSV without the latency column (wall time differs between runs).
fn without_latency(csv: &str) -> String {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let drop: Vec<usize> = header
        .iter()
        .enumerate()
        .filter(|(_, h)| h.contains("_ms"))
        .map(|(i, _)| i)
        .collect();
    std::iter::once(header.join(","))
        .chain(lines.map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| !drop.contains(i))
                .map(|(_, c)| c)
                .collect::<Vec<_>>()
                .join(",")
        }))
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn servo_with_the_oracle_writes_every_file_deterministically() -> R {
    let tmp = tempfile::tempdir()?;
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    for d in [&a, &b] {
        ok(&bench(&[
            "servo",
            "--estimator",
            "oracle",
            "--shape",
            "disk",
            "--filter",
            "kalman",
            "--seed",
            "4",
            "--out",
            s(d),
        ]));
    }
    for f in [
        "config.toml",
        "trajectory.csv",
        "trajectory.png",
        "metrics.json",
    ] {
        assert!(a.join(f).exists(), "{f}");
    }
    let csv = std::fs::read_to_string(a.join("trajectory.csv"))?;
    assert!(csv.starts_with("step,x_mm,y_mm,yaw_deg,true_x_mm,true_yaw_deg,raw_x_mm"));
    assert!(csv.lines().next().unwrap_or("").contains("step_ms"));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("metrics.json"))?)?;
    for k in [
        "mae_mm",
        "mse_mm2",
        "s100_percent",
        "mean_contour_distance_mm",
        "max_contour_distance_mm",
        "coverage",
        "status",
        "steps",
        "mean_step_ms",
    ] {
        assert!(m.get(k).is_some(), "metrics.json lacks {k}: {m}");
    }
    assert_eq!(m["status"], "completed");
    assert!(m["mae_mm"].as_f64().ok_or("mae")? < 0.5, "{m}");
    assert_eq!(m["steps"].as_u64(), Some(csv.lines().count() as u64 - 1));
    // Same seed, same run (up to latency).
    let csv_b = std::fs::read_to_string(b.join("trajectory.csv"))?;
    assert_eq!(without_latency(&csv), without_latency(&csv_b));
    // The resolved config reruns the same job.
    let c = tmp.path().join("c");
    ok(&bench(&[
        "servo",
        "--config",
        s(&a.join("config.toml")),
        "--out",
        s(&c),
    ]));
    assert_eq!(
        without_latency(&csv),
        without_latency(&std::fs::read_to_string(c.join("trajectory.csv"))?)
    );
    Ok(())
}

#[test]
fn bad_input_is_one_line_and_exit_2() -> R {
    let tmp = tempfile::tempdir()?;
    let out = tmp.path().join("out");
    let o = s(&out);
    assert_one_line_error(
        &bench(&[
            "servo",
            "--estimator",
            "oracle",
            "--shape",
            "hexagon",
            "--out",
            o,
        ]),
        "hexagon",
    );
    let bad_csv = tmp.path().join("bad.csv");
    std::fs::write(&bad_csv, "x_mm,y_mm\n0,0\n1,zero\n")?;
    assert_one_line_error(
        &bench(&[
            "servo",
            "--estimator",
            "oracle",
            "--shape",
            s(&bad_csv),
            "--out",
            o,
        ]),
        "bad.csv",
    );
    assert_one_line_error(
        &bench(&[
            "servo",
            "--model",
            s(&tmp.path().join("no-model")),
            "--shape",
            "disk",
            "--out",
            o,
        ]),
        "no-model",
    );
    let cfg = tmp.path().join("typo.toml");
    std::fs::write(
        &cfg,
        "shape = \"disk\"\nestimator = \"oracle\"\n[servo]\nlost_distanse_mm = 3\n",
    )?;
    assert_one_line_error(
        &bench(&["servo", "--config", s(&cfg), "--out", o]),
        "lost_distanse_mm",
    );
    assert_one_line_error(
        &bench(&["experiment", s(&cfg), "--out", o]),
        "lost_distanse_mm",
    );
    let empty = tmp.path().join("empty.toml");
    std::fs::write(
        &empty,
        "shape = \"disk\"\nestimator = \"oracle\"\nseed = []\n",
    )?;
    assert_one_line_error(
        &bench(&["experiment", s(&empty), "--out", o]),
        "empty parameter list",
    );
    let nomodel = tmp.path().join("nomodel.toml");
    std::fs::write(
        &nomodel,
        format!(
            "shape = \"disk\"\nmodel = \"{}\"\n",
            s(&tmp.path().join("gone"))
        ),
    )?;
    assert_one_line_error(&bench(&["experiment", s(&nomodel), "--out", o]), "gone");
    let fine = tmp.path().join("fine.toml");
    std::fs::write(&fine, "shape = \"disk\"\nestimator = \"oracle\"\n")?;
    assert_one_line_error(
        &bench(&["experiment", s(&fine), "--out", o, "--shard", "3/2"]),
        "3/2",
    );
    // Nothing ran, so nothing was written.
    assert!(!out.join("metrics.json").exists());
    Ok(())
}

/// Issue 38: a refused move ended the run with exit 2 and no metrics.json (a lost lap had
/// one). The trajectory so far and a metrics.json whose status is `failed`, the fault
/// named in its note, are saved; the exit code stays 2.
#[test]
fn a_robot_error_mid_run_saves_the_trajectory_and_a_failed_status() -> R {
    let tmp = tempfile::tempdir()?;
    let cfg = tmp.path().join("tight.toml");
    // The limiter refuses the first servo step that rotates more than 0.001°.
    std::fs::write(
        &cfg,
        "shape = \"disk\"\nestimator = \"oracle\"\n[limiter]\nmax_rotation_deg = 0.001\n",
    )?;
    let out = tmp.path().join("run");
    assert_one_line_error(
        &bench(&["servo", "--config", s(&cfg), "--out", s(&out)]),
        "trajectory so far saved",
    );
    let csv = std::fs::read_to_string(out.join("trajectory.csv"))?;
    assert!(csv.lines().count() >= 2, "{csv}");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json"))?)?;
    assert_eq!(m["status"], "failed", "{m}");
    let note = m["note"].as_str().unwrap_or_default();
    assert!(note.contains("refused"), "{m}");
    Ok(())
}

const SWEEP: &str = r#"
shape = ["disk", "teardrop"]
filter = ["none", "kalman"]
seed = [1, 2]
estimator = "oracle"
"#;

fn finished(dir: &Path) -> BTreeMap<PathBuf, (Vec<u8>, SystemTime)> {
    let mut m = BTreeMap::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let metrics = e.path().join("metrics.json");
        if let Ok(meta) = std::fs::metadata(&metrics) {
            let bytes = std::fs::read(e.path().join("trajectory.csv")).unwrap_or_default();
            m.insert(
                e.path(),
                (bytes, meta.modified().unwrap_or(SystemTime::UNIX_EPOCH)),
            );
        }
    }
    m
}

#[test]
fn an_interrupted_experiment_resumes_without_redoing_finished_runs() -> R {
    let tmp = tempfile::tempdir()?;
    let cfg = tmp.path().join("sweep.toml");
    std::fs::write(&cfg, SWEEP)?;
    let out = tmp.path().join("exp");

    // Start it on one thread and kill it once two runs have finished.
    let mut child = Command::new(env!("CARGO_BIN_EXE_tactile-bench"))
        .args(["experiment", s(&cfg), "--out", s(&out), "--jobs", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    for _ in 0..600 {
        if finished(&out).len() >= 2 || child.try_wait()?.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().ok();
    child.wait()?;

    // Also fake a run that died half-way: a folder with a partial trajectory, no metrics.
    let partial = out.join("0007_teardrop_kalman_s2");
    std::fs::create_dir_all(&partial)?;
    std::fs::write(partial.join("trajectory.csv"), "step,x_mm\n0,1")?;
    std::fs::remove_file(partial.join("metrics.json")).ok();

    let before = finished(&out);
    assert!(
        !before.is_empty() && before.len() < 8,
        "{} finished",
        before.len()
    );

    // Without --resume the folder is refused; with it, only the missing runs run.
    assert_one_line_error(
        &bench(&["experiment", s(&cfg), "--out", s(&out)]),
        "--resume",
    );
    let o = bench(&["experiment", s(&cfg), "--out", s(&out), "--resume"]);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains(&format!("{} already finished", before.len())),
        "{stdout}"
    );
    let after = finished(&out);
    assert_eq!(after.len(), 8);
    for (dir, (bytes, mtime)) in &before {
        let (b2, t2) = &after[dir];
        assert_eq!(bytes, b2, "{} was rewritten", dir.display());
        assert_eq!(mtime, t2, "{} was redone", dir.display());
    }
    let summary = std::fs::read_to_string(out.join("summary.csv"))?;
    assert_eq!(summary.lines().count(), 9, "{summary}");
    assert!(out.join("summary.png").exists());

    // The resumed results equal a clean run's.
    let clean = tmp.path().join("clean");
    ok(&bench(&["experiment", s(&cfg), "--out", s(&clean)]));
    for dir in after.keys() {
        let name = dir.file_name().ok_or("name")?;
        assert_eq!(
            without_latency(&std::fs::read_to_string(dir.join("trajectory.csv"))?),
            without_latency(&std::fs::read_to_string(
                clean.join(name).join("trajectory.csv")
            )?),
            "{}",
            dir.display()
        );
    }
    // A changed config is not mixed with the old results.
    std::fs::write(&cfg, format!("{SWEEP}[servo]\nlost_distance_mm = 9\n"))?;
    assert_one_line_error(
        &bench(&["experiment", s(&cfg), "--out", s(&out), "--resume"]),
        "different config",
    );
    Ok(())
}

#[test]
fn shards_merge_into_the_full_summary() -> R {
    let tmp = tempfile::tempdir()?;
    let cfg = tmp.path().join("sweep.toml");
    std::fs::write(
        &cfg,
        "shape = [\"disk\", \"clover\"]\nseed = [1, 2, 3]\nestimator = \"oracle\"\n",
    )?;
    let (a, b, full) = (
        tmp.path().join("a"),
        tmp.path().join("b"),
        tmp.path().join("full"),
    );
    ok(&bench(&[
        "experiment",
        s(&cfg),
        "--out",
        s(&a),
        "--shard",
        "1/2",
    ]));
    ok(&bench(&[
        "experiment",
        s(&cfg),
        "--out",
        s(&b),
        "--shard",
        "2/2",
    ]));
    assert!(a.join("summary-shard-1-of-2.csv").exists());
    assert_eq!(
        std::fs::read_dir(&a)?
            .filter(|e| e.as_ref().is_ok_and(|e| e.path().is_dir()))
            .count(),
        3
    );
    let merged = tmp.path().join("merged");
    ok(&bench(&[
        "experiment",
        "merge",
        s(&a),
        s(&b),
        "--out",
        s(&merged),
    ]));
    ok(&bench(&["experiment", s(&cfg), "--out", s(&full)]));
    let m = std::fs::read_to_string(merged.join("summary.csv"))?;
    let f = std::fs::read_to_string(full.join("summary.csv"))?;
    assert_eq!(without_latency(&m), without_latency(&f));
    assert!(merged.join("summary.png").exists());
    // --merge is the same as the subcommand.
    let merged2 = tmp.path().join("merged2");
    ok(&bench(&[
        "experiment",
        "--merge",
        s(&a),
        s(&b),
        "--out",
        s(&merged2),
    ]));
    assert_eq!(m, std::fs::read_to_string(merged2.join("summary.csv"))?);
    Ok(())
}

#[test]
fn the_shipped_configs_expand() -> Result<(), Box<dyn std::error::Error>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let paper = tactile_bench::experiment::plan_experiment_file(&root.join("paper.toml"))?;
    assert_eq!(paper.runs.len(), 3 * 2 * 3);
    assert!(paper.runs.iter().all(|r| r.job.servo
        == controller::ServoConfig {
            use_filter: r.job.servo.use_filter,
            ..controller::ServoConfig::default()
        }));
    let quick = tactile_bench::experiment::plan_experiment_file(&root.join("quick.toml"))?;
    assert_eq!(quick.runs.len(), 12);
    let study = tactile_bench::experiment::plan_experiment_file(&root.join("filter-study.toml"))?;
    assert_eq!(study.runs.len(), 2 * 4 * 2 * 2 * 2);
    let study2 =
        tactile_bench::experiment::plan_experiment_file(&root.join("filter-study-2.toml"))?;
    assert_eq!(study2.runs.len(), 2 * 3 * 7 * 6);
    let net = tactile_bench::experiment::plan_experiment_file(&root.join("filter-net.toml"))?;
    assert_eq!(net.runs.len(), 2 * 6);
    Ok(())
}

/// `servo --open-loop --x --yaw` slides along the true contour at that edge pose (every
/// recorded true pose is it), records the estimates, and writes the resolved flags into
/// config.toml; the oracle's AR(1) option makes its errors persist from step to step.
#[test]
fn open_loop_servo_holds_the_edge_pose_and_records_the_estimates() -> R {
    let tmp = tempfile::tempdir()?;
    let job = tmp.path().join("job.toml");
    std::fs::write(
        &job,
        "shape = \"disk\"\nestimator = \"oracle\"\n[oracle]\ncorrelation = 0.9\n[sim]\nimage_noise = false\n",
    )?;
    let out = tmp.path().join("slide");
    ok(&bench(&[
        "servo",
        "--config",
        s(&job),
        "--filter",
        "none",
        "--open-loop",
        "--x",
        "1",
        "--yaw",
        "-10",
        "--out",
        s(&out),
    ]));
    let config = std::fs::read_to_string(out.join("config.toml"))?;
    assert!(config.contains("open_loop = true"), "{config}");
    let mut rdr = csv::Reader::from_path(out.join("trajectory.csv"))?;
    let h = rdr.headers()?.clone();
    let col = |n: &str| h.iter().position(|c| c == n).ok_or(format!("no {n}"));
    let (tx, ty, rx) = (col("true_x_mm")?, col("true_yaw_deg")?, col("raw_x_mm")?);
    let mut errors = Vec::new();
    for row in rdr.records() {
        let row = row?;
        let v = |i: usize| -> Result<f64, Box<dyn std::error::Error>> { Ok(row[i].parse()?) };
        assert!(
            (v(tx)? - 1.0).abs() < 1e-6 && (v(ty)? + 10.0).abs() < 1e-6,
            "{row:?}"
        );
        errors.push(v(rx)? - v(tx)?);
    }
    assert!(errors.len() > 300, "{} steps", errors.len());
    let n = errors.len() as f64;
    let m = errors.iter().sum::<f64>() / n;
    let var: f64 = errors.iter().map(|e| (e - m).powi(2)).sum();
    let lag1: f64 = errors
        .windows(2)
        .map(|w| (w[0] - m) * (w[1] - m))
        .sum::<f64>()
        / var;
    assert!(lag1 > 0.8, "lag-1 autocorrelation {lag1}");
    // A correlation of 1 would never mix: refused with the field named.
    assert_servo_job_refused(
        tmp.path(),
        "shape = \"disk\"\nestimator = \"oracle\"\n[oracle]\ncorrelation = 1.0\n",
        "x",
        "oracle.correlation",
    )?;
    Ok(())
}

/// `--filter` takes every filter; metrics.json has the sampling-free smoothness, the cost
/// (frames, path length) and the loop diagnostics; a loop past its stability boundary is
/// warned about on stdout and recorded.
#[test]
fn servo_takes_every_filter_and_warns_of_an_unstable_loop() -> R {
    let tmp = tempfile::tempdir()?;
    let cfg = tmp.path().join("job.toml");
    std::fs::write(
        &cfg,
        "[sim]\nimage_noise = false\n[servo]\nmax_steps = 40\n[servo.particle]\nparticles = 100\n",
    )?;
    for f in ["ukf", "particle", "robust", "kalman-compensated"] {
        let out = tmp.path().join(f);
        let args = [
            "servo",
            "--estimator",
            "oracle",
            "--shape",
            "teardrop",
            "--filter",
            f,
            "--config",
        ];
        let mut all: Vec<&str> = args.to_vec();
        all.extend([s(&cfg), "--out", s(&out)]);
        ok(&bench(&all));
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json"))?)?;
        for k in [
            "contour_distance_step_rms_mm",
            "frames",
            "path_length_mm",
            "frames_per_mm",
        ] {
            assert!(m.get(k).is_some(), "{f}: metrics.json lacks {k}: {m}");
        }
        assert_eq!(m["frames"].as_u64(), Some(40), "{f}");
        let d = &m["loop_diagnostics"];
        assert_eq!(d["filter"], f, "{m}");
        assert_eq!(d["r_source"], "oracle", "{m}");
        assert!(
            d["x"]["spectral_radius"].as_f64().ok_or("rho")? < 0.9,
            "{m}"
        );
    }
    // The paper's filter with R = 20 Q in x: unstable when linearised.
    std::fs::write(
        &cfg,
        "[servo]\nmax_steps = 40\n[servo.kalman.constant_r]\nx_mm2 = 2.0\nyaw_deg2 = 9.0\n",
    )?;
    let out = tmp.path().join("unstable");
    let run = bench(&[
        "servo",
        "--estimator",
        "oracle",
        "--shape",
        "disk",
        "--filter",
        "kalman-constant-r",
        "--config",
        s(&cfg),
        "--out",
        s(&out),
    ]);
    ok(&run);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        stdout.contains("warning: the linearised x loop is unstable"),
        "{stdout}"
    );
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json"))?)?;
    let d = &m["loop_diagnostics"];
    assert_eq!(d["r_source"], "constant_r");
    assert!(
        d["x"]["spectral_radius"].as_f64().ok_or("rho")? > 1.0,
        "{m}"
    );
    assert!(d["warning"]
        .as_str()
        .is_some_and(|w| w.contains("unstable")));
    // A filter name that does not exist is a one-line error.
    let bad = bench(&[
        "servo",
        "--estimator",
        "oracle",
        "--shape",
        "disk",
        "--filter",
        "kalmann",
        "--out",
        s(&tmp.path().join("bad")),
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("kalmann"));
    Ok(())
}
