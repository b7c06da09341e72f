//! Every numeric flag has a range: NaN, ±inf, out-of-range and negative values are one-line
//! field errors with exit code 2 (never clap's usage text), and a sweep larger than the run
//! limit is refused unless `--max-runs` allows it.

mod common;
use common::{bench, s};

#[test]
fn out_of_range_and_negative_flags_are_one_line_field_errors() {
    let cases: &[(&[&str], &str)] = &[
        (
            &["render", "--x", "1e308", "--yaw", "0", "--out", "r.png"],
            "--x",
        ),
        (
            &["render", "--x", "-1000", "--yaw", "0", "--out", "r.png"],
            "--x",
        ),
        (
            &["render", "--x", "NaN", "--yaw", "0", "--out", "r.png"],
            "--x",
        ),
        (
            &["render", "--x", "0", "--yaw", "inf", "--out", "r.png"],
            "--yaw",
        ),
        (
            &[
                "render",
                "--x",
                "0",
                "--yaw",
                "0",
                "--shear-y",
                "1e6",
                "--out",
                "r.png",
            ],
            "--shear-y",
        ),
        (
            &[
                "render",
                "--x",
                "0",
                "--yaw",
                "0",
                "--shear-x",
                "-1e6",
                "--out",
                "r.png",
            ],
            "--shear-x",
        ),
        (
            &[
                "render",
                "--x",
                "0",
                "--yaw",
                "0",
                "--shear-yaw",
                "1e9",
                "--out",
                "r.png",
            ],
            "--shear-yaw",
        ),
        (&["montage", "--xs", "1e308,0", "--out", "m.png"], "--xs"),
        (&["montage", "--yaws", "0,-inf", "--out", "m.png"], "--yaws"),
        (
            &[
                "metrics",
                "--trajectory",
                "t.csv",
                "--shape",
                "disk",
                "--shape-rotation",
                "1e308",
            ],
            "--shape-rotation",
        ),
        (
            &[
                "metrics",
                "--trajectory",
                "t.csv",
                "--shape",
                "disk",
                "--shape-offset",
                "1e300,0",
            ],
            "--shape-offset",
        ),
        (
            &["shapes", "--points", "100000000", "--out", "o"],
            "--points",
        ),
        (&["generate", "--samples", "-1", "--out", "o"], "--samples"),
        (
            &["generate", "--samples", "5", "--seed", "-5", "--out", "o"],
            "--seed",
        ),
        (
            &["generate", "--samples", "5", "--threads", "0", "--out", "o"],
            "--threads",
        ),
        (
            &["train", "--data", "d", "--out", "m", "--lr", "-1"],
            "--lr",
        ),
        (
            &["tune", "--model", "m", "--data", "d", "--samples", "-1"],
            "--samples",
        ),
        (
            &["experiment", "c.toml", "--out", "o", "--shard", "-1/2"],
            "--shard",
        ),
        (
            &["experiment", "c.toml", "--out", "o", "--max-runs", "0"],
            "--max-runs",
        ),
        (
            &["servo", "--estimator", "oracle", "--x", "nan", "--out", "o"],
            "--x",
        ),
        (
            &[
                "servo",
                "--estimator",
                "oracle",
                "--yaw",
                "1e300",
                "--out",
                "o",
            ],
            "--yaw",
        ),
        (
            &["experiment", "c.toml", "--out", "o", "--jobs", "-2"],
            "--jobs",
        ),
        (
            &["abb-emulator", "--fault", "drop", "--fault-on-move", "0"],
            "--fault-on-move",
        ),
        (
            &["abb-emulator", "--idle-timeout-ms", "-1"],
            "--idle-timeout-ms",
        ),
        (&["abb-emulator", "--stall-ms", "99999999999"], "--stall-ms"),
    ];
    let tmp = tempfile::tempdir().unwrap();
    for (args, field) in cases {
        // Run in an empty folder: nothing may be written there.
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_tactile-bench"))
            .args(*args)
            .current_dir(tmp.path())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(
            err.starts_with("error:") && err.contains(field),
            "{args:?}: {err}"
        );
        assert!(!err.contains("Usage:"), "{args:?}: {err}");
    }
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
}

#[test]
fn a_sweep_of_a_million_runs_is_refused_unless_max_runs_allows_it() {
    let tmp = tempfile::tempdir().unwrap();
    let list = |n: usize, f: &dyn Fn(usize) -> String| (0..n).map(f).collect::<Vec<_>>().join(", ");
    let cfg = tmp.path().join("big.toml");
    std::fs::write(
        &cfg,
        format!(
            "shape = \"disk\"\nestimator = \"oracle\"\nseed = [{}]\n[servo.pi]\nkp_x = [{}]\nkp_yaw = [{}]\n",
            list(100, &|i| i.to_string()),
            list(100, &|i| format!("{}", 0.1 + i as f64 * 0.001)),
            list(100, &|i| format!("{}", 0.1 + i as f64 * 0.001)),
        ),
    )
    .unwrap();
    let out = tmp.path().join("out");
    let r = bench(&["experiment", s(&cfg), "--out", s(&out)]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains("1000000 runs") && err.contains("--max-runs"),
        "{err}"
    );
    assert!(!out.exists());
    // Three runs against a limit of two: refused; with --max-runs 3: they run.
    let small = tmp.path().join("small.toml");
    std::fs::write(
        &small,
        "shape = \"disk\"\nestimator = \"oracle\"\nseed = [1, 2, 3]\n[sim]\nimage_noise = false\n",
    )
    .unwrap();
    let r = bench(&["experiment", s(&small), "--out", s(&out), "--max-runs", "2"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("3 runs"));
    let r = bench(&["experiment", s(&small), "--out", s(&out), "--max-runs", "3"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    for seed in 1..=3 {
        assert!(out.join(format!("s{seed}")).join("metrics.json").exists());
    }
}

#[test]
fn an_output_path_that_is_a_folder_is_refused_without_a_stray_temp_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("d");
    std::fs::create_dir(&dir).unwrap();
    let traj = tmp.path().join("t.csv");
    let mut csv = String::from("x_mm,y_mm\n");
    for i in 0..36 {
        let a = (i as f64 * 10.0).to_radians();
        csv.push_str(&format!("{},{}\n", 50.0 * a.cos(), 50.0 * a.sin()));
    }
    std::fs::write(&traj, csv).unwrap();
    for args in [
        vec!["render", "--x", "0", "--yaw", "0", "--out", s(&dir)],
        vec![
            "metrics",
            "--trajectory",
            s(&traj),
            "--shape",
            "disk",
            "--json",
            s(&dir),
        ],
    ] {
        let r = bench(&args);
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("is a folder"), "{args:?}: {err}");
        let names: Vec<_> = std::fs::read_dir(tmp.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(!names.iter().any(|n| n.ends_with(".tmp")), "{names:?}");
    }
}

#[test]
fn a_huge_trajectory_value_names_its_line() {
    let tmp = tempfile::tempdir().unwrap();
    let traj = tmp.path().join("t.csv");
    std::fs::write(&traj, "x_mm,y_mm\n50,0\n0,50\n1e300,0\n0,-50\n").unwrap();
    let r = bench(&["metrics", "--trajectory", s(&traj), "--shape", "disk"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(
        err.contains("line 4, column x_mm") && err.contains("1e300"),
        "{err}"
    );
}
