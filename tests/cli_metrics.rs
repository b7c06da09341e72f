//! End-to-end tests of `tactile-bench metrics` and `tactile-bench shapes`: run the built
//! binary on good and bad input, check exit codes, messages and the JSON keys.

use std::f64::consts::TAU;
use std::path::Path;
use std::process::{Command, Output};

type R = Result<(), Box<dyn std::error::Error>>;

fn bench(args: &[&str]) -> std::io::Result<Output> {
    Command::new(env!("CARGO_BIN_EXE_tactile-bench"))
        .args(args)
        .output()
}

fn circle_csv(path: &Path, cx: f64, cy: f64, r: f64, n: usize) -> std::io::Result<()> {
    let mut s = String::from("step,x_mm,y_mm,yaw_deg\n");
    for i in 0..n {
        let th = TAU * i as f64 / n as f64;
        s.push_str(&format!(
            "{i},{},{},0\n",
            cx + r * th.cos(),
            cy + r * th.sin()
        ));
    }
    std::fs::write(path, s)
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 temp path")
}

#[test]
fn metrics_on_a_disk_trace_writes_the_contract_json() -> R {
    let dir = tempfile::tempdir()?;
    let traj = dir.path().join("traj.csv");
    let json = dir.path().join("out/m.json");
    circle_csv(&traj, 0.0, 0.0, 50.5, 2000)?;
    let out = bench(&[
        "metrics",
        "--trajectory",
        p(&traj),
        "--shape",
        "disk",
        "--json",
        p(&json),
    ])?;
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout)?;
    assert!(
        stdout.contains("radial MAE") && stdout.contains("S100"),
        "{stdout}"
    );
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json)?)?;
    let obj = v.as_object().ok_or("not an object")?;
    let mut keys: Vec<&str> = obj.keys().map(String::as_str).collect();
    keys.sort_unstable();
    assert_eq!(
        keys,
        [
            "coverage",
            "mae_mm",
            "max_contour_distance_mm",
            "mean_contour_distance_mm",
            "mse_mm2",
            "s100_percent"
        ]
    );
    let mae = v["mae_mm"].as_f64().ok_or("mae not a number")?;
    assert!((mae - 0.5).abs() < 1e-6, "{mae}");
    let mse = v["mse_mm2"].as_f64().ok_or("mse not a number")?;
    assert!((mse - 0.25).abs() < 1e-6, "{mse}");
    let s100 = v["s100_percent"].as_f64().ok_or("s100")?;
    assert!((s100 - 100.0).abs() < 1e-3, "{s100}");
    assert!((v["coverage"].as_f64().ok_or("coverage")? - 1.0).abs() < 1e-12);
    Ok(())
}

#[test]
fn metrics_with_a_moved_shape_and_a_non_disk() -> R {
    let dir = tempfile::tempdir()?;
    let traj = dir.path().join("traj.csv");
    let json = dir.path().join("m.json");
    // A circle about (10, -5): zero error against the disk moved there.
    circle_csv(&traj, 10.0, -5.0, 50.0, 500)?;
    let out = bench(&[
        "metrics",
        "--trajectory",
        p(&traj),
        "--shape",
        "disk",
        "--shape-offset",
        "10,-5",
        "--shape-rotation",
        "-30",
        "--json",
        p(&json),
    ])?;
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json)?)?;
    assert!(v["mae_mm"].as_f64().ok_or("mae")? < 1e-9);
    assert!(v["max_contour_distance_mm"].as_f64().ok_or("max")? < 1e-9);
    // Against the clover the radial metrics are null.
    let out = bench(&[
        "metrics",
        "--trajectory",
        p(&traj),
        "--shape",
        "clover",
        "--json",
        p(&json),
    ])?;
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json)?)?;
    assert!(v["mae_mm"].is_null() && v["mse_mm2"].is_null());
    assert!(v["max_contour_distance_mm"].as_f64().ok_or("max")? > 1.0);
    Ok(())
}

/// Runs the binary on bad input and returns its stderr after checking exit code 2 and that
/// it is one line without a panic.
fn fails(args: &[&str]) -> Result<String, Box<dyn std::error::Error>> {
    let out = bench(args)?;
    let err = String::from_utf8(out.stderr)?;
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    Ok(err)
}

#[test]
fn metrics_bad_input_names_the_problem_and_exits_2() -> R {
    let dir = tempfile::tempdir()?;
    let traj = dir.path().join("bad.csv");
    let t = p(&traj);
    std::fs::write(&traj, "x_mm,y_mm\n1,2\n3,4\n5,abc\n")?;
    let err = fails(&["metrics", "--trajectory", t, "--shape", "disk"])?;
    assert!(
        err.contains("bad.csv") && err.contains("line 4") && err.contains("y_mm"),
        "{err}"
    );
    std::fs::write(&traj, "x_mm,y_mm\n1,2\nNaN,4\n5,6\n")?;
    let err = fails(&["metrics", "--trajectory", t, "--shape", "disk"])?;
    assert!(err.contains("line 3") && err.contains("x_mm"), "{err}");
    std::fs::write(&traj, "x_mm,y_mm\n1,2\n3,4\n")?;
    let err = fails(&["metrics", "--trajectory", t, "--shape", "disk"])?;
    assert!(err.contains("at least 3"), "{err}");
    std::fs::write(&traj, "x,y_mm\n1,2\n3,4\n5,6\n")?;
    let err = fails(&["metrics", "--trajectory", t, "--shape", "disk"])?;
    assert!(err.contains("x_mm"), "{err}");
    let missing = dir.path().join("missing.csv");
    let err = fails(&["metrics", "--trajectory", p(&missing), "--shape", "disk"])?;
    assert!(err.contains("missing.csv"), "{err}");
    std::fs::write(&traj, "x_mm,y_mm\n1,2\n3,4\n5,6\n")?;
    let err = fails(&["metrics", "--trajectory", t, "--shape", "hexagon"])?;
    assert!(err.contains("unknown shape"), "{err}");
    // A bad polygon CSV as the shape.
    let poly = dir.path().join("poly.csv");
    std::fs::write(&poly, "x_mm,y_mm\n0,0\n1,1\n2,2\n")?;
    let err = fails(&["metrics", "--trajectory", t, "--shape", p(&poly)])?;
    assert!(
        err.contains("poly.csv") && err.contains("zero area"),
        "{err}"
    );
    Ok(())
}

#[test]
fn shapes_writes_outlines_and_drawings() -> R {
    let dir = tempfile::tempdir()?;
    let out = bench(&["shapes", "--out", p(dir.path())])?;
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for name in ["disk", "clover", "teardrop"] {
        let csv = std::fs::read_to_string(dir.path().join(format!("{name}.csv")))?;
        assert!(csv.starts_with("x_mm,y_mm\n"));
        assert_eq!(csv.lines().count(), 1 + 1024);
        let png = std::fs::read(dir.path().join(format!("{name}.png")))?;
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        // The outline reads back as a shape of the same area.
        let csv_path = dir.path().join(format!("{name}.csv"));
        let traj = dir.path().join("t.csv");
        std::fs::copy(&csv_path, &traj)?;
        let json = dir.path().join("m.json");
        let out = bench(&[
            "metrics",
            "--trajectory",
            p(&traj),
            "--shape",
            p(&csv_path),
            "--json",
            p(&json),
        ])?;
        assert_eq!(
            out.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json)?)?;
        assert!((v["s100_percent"].as_f64().ok_or("s100")? - 100.0).abs() < 1e-9);
    }
    Ok(())
}
