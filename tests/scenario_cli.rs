//! Scenarios end to end (oracle estimator, no network): `servo --scenario lab` records the
//! press depth, surface height and release events per step in `trajectory.csv`, the `lap`
//! statistics in `metrics.json` and `lap.png`; the recorded depth on a tilted disk follows
//! the geometry; `generate --scenario lab` appends the surface column to `targets.csv`; an
//! unknown scenario is a one-line error.

mod common;
use common::{assert_servo_job_refused, bench, s};
use shapes::{Contour, Disk};

type R = Result<(), Box<dyn std::error::Error>>;

fn ok(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "exit {:?}: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_lab_slide_records_depth_and_releases_and_the_tilt_follows_the_geometry() -> R {
    let tmp = tempfile::tempdir()?;
    let job = tmp.path().join("job.toml");
    // The lab's friction, a pure 3° tilt rising towards 120°.
    std::fs::write(
        &job,
        "shape = \"disk\"\nestimator = \"oracle\"\nscenario = \"lab\"\n[sensor.surface]\n\
         tilt_deg = 3.0\ntilt_azimuth_deg = 120.0\nwaviness_amplitude_mm = 0.0\nridge_amplitude_mm = 0.0\n",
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
        "10",
        "--out",
        s(&out),
    ]));
    let config = std::fs::read_to_string(out.join("config.toml"))?;
    assert!(config.contains("scenario = \"lab\""), "{config}");
    assert!(config.contains("mu_static = 1.0"), "{config}");
    let mut rdr = csv::Reader::from_path(out.join("trajectory.csv"))?;
    let h = rdr.headers()?.clone();
    let col = |n: &str| h.iter().position(|c| c == n).ok_or(format!("no {n}"));
    let (cx, cy, cd, ce) = (
        col("x_mm")?,
        col("y_mm")?,
        col("press_depth_mm")?,
        col("release_event")?,
    );
    let (c, _) = Disk::default().circle().ok_or("disk")?;
    let (tilt, az) = (3f64.to_radians(), 120f64.to_radians());
    let mut rows = 0;
    let mut events = 0;
    for row in rdr.records() {
        let row = row?;
        let v = |i: usize| -> Result<f64, Box<dyn std::error::Error>> { Ok(row[i].parse()?) };
        let (dx, dy) = (v(cx)? - c.x, v(cy)? - c.y);
        let want = 3.0 + dx.hypot(dy) * tilt.tan() * (dy.atan2(dx) - az).cos();
        assert!((v(cd)? - want).abs() < 0.01, "{row:?}: geometry {want}");
        events += row[ce].parse::<usize>()?;
        rows += 1;
    }
    assert!(rows > 300, "{rows} steps");
    assert!(events > 0, "no release event along a lab slide");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json"))?)?;
    let lap = &m["lap"];
    assert_eq!(lap["release_events"].as_u64(), Some(events as u64));
    assert!(lap["x"]["lag1"].as_f64().is_some() && lap["yaw"]["kurtosis"].as_f64().is_some());
    let d = lap["depth_max_mm"].as_f64().ok_or("depth")?
        - lap["depth_min_mm"].as_f64().ok_or("depth")?;
    assert!(d > 2.0 * 51.0 * tilt.tan() * 0.95, "depth range {d}");
    assert!(out.join("lap.png").is_file());
    Ok(())
}

#[test]
fn generate_on_the_lab_surface_appends_the_surface_column_and_bad_names_are_refused() -> R {
    let tmp = tempfile::tempdir()?;
    let out = tmp.path().join("data");
    ok(&bench(&[
        "generate",
        "--samples",
        "6",
        "--seed",
        "3",
        "--scenario",
        "lab",
        "--out",
        s(&out),
    ]));
    let targets = std::fs::read_to_string(out.join("targets.csv"))?;
    let header = targets.lines().next().unwrap_or("");
    assert!(
        header.starts_with("sensor_image,pose_x_mm,pose_yaw_deg,")
            && header.ends_with(",seed,surface_height_mm"),
        "{header}"
    );
    assert_eq!(targets.lines().count(), 7);
    let meta = std::fs::read_to_string(out.join("meta.json"))?;
    assert!(
        meta.contains("\"scenario\": \"lab\"") && meta.contains("mu_static"),
        "{meta}"
    );
    // The loaders read it as any dataset.
    let ds = estimator::Dataset::load(&out)?;
    assert_eq!(ds.samples.len(), 6);
    let bad = bench(&[
        "generate",
        "--samples",
        "2",
        "--scenario",
        "moon",
        "--out",
        s(&tmp.path().join("x")),
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("moon"));
    assert_servo_job_refused(
        tmp.path(),
        "shape = \"disk\"\nestimator = \"oracle\"\nscenario = \"moon\"\n",
        "y",
        "moon",
    )?;
    Ok(())
}

/// The calibration sweep expands to 4 × 2 × 3 × 2 parameter sets × 6 seeds of the lab
/// scenario, each set's swept keys inside their documented ranges over the lab's other values.
#[test]
fn the_lab_calibration_sweep_expands_inside_the_ranges() -> R {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let plan = tactile_bench::experiment::plan_experiment_file(&root.join("lab-calibration.toml"))?;
    assert_eq!(plan.runs.len(), 4 * 2 * 3 * 2 * 6);
    for r in &plan.runs {
        let j = &r.job;
        assert_eq!(j.scenario, Some(sim::Scenario::Lab));
        let ratio = j.sensor.friction.mu_static() / j.sensor.friction.mu;
        assert!((1.1..=2.0).contains(&ratio), "{ratio}");
        assert!((0.0..=2.0).contains(&j.sensor.surface.tilt_deg));
        assert!((0.0..=0.3).contains(&j.sensor.surface.waviness_amplitude_mm));
        assert!((1.5..=3.0).contains(&j.sensor.contact.depth_mm));
        assert_eq!(j.sensor.friction.tangential_stiffness_n_per_mm, 0.1);
        assert_eq!(j.sensor.surface.ridge_spacing_mm, 0.2);
        assert_eq!(j.sensor.surface.ridge_amplitude_mm, 0.02);
    }
    Ok(())
}
