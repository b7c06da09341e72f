//! The whole bench on a small scale: simulate a tiny dataset, train a tiny net, and servo one
//! lap of the disk through the real estimator (ADF + MC dropout) and the Kalman filter,
//! writing every output file. (Takes ~15 s on the 2-core machine: generation, training and
//! ~600 servo steps.)

mod common;
use common::{bench, s};
use std::process::Output;

type R = Result<(), Box<dyn std::error::Error>>;

fn ok(what: &str, out: &Output) {
    assert!(
        out.status.success(),
        "{what}: exit {:?}: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
}

const TINY_NET: &str = r#"
epochs = 4
batch_size = 16
lr = 0.003
seed = 3
val_fraction = 0.15
test_fraction = 0.15
[net]
width = 4
stem_stride = 4
hidden = 64
"#;

/// Narrower pose ranges than the default (±5 mm, ±45°) and press depths around the servo's
/// nominal 3 mm (default 0.5–4.5 mm) so that the tiny net learns enough from 500 images in 4
/// epochs to stay on the disk; a servo lap stays within them.
const NARROW_RANGES: &str = "[dataset]\nx_range_mm = [-3.0, 3.0]\nyaw_range_deg = [-20.0, 20.0]\ndepth_range_mm = [2.0, 4.0]\n";

#[test]
fn tiny_net_laps_the_disk_and_writes_every_file() -> R {
    let tmp = tempfile::tempdir()?;
    let data = tmp.path().join("data");
    let sim_cfg = tmp.path().join("sim.toml");
    std::fs::write(&sim_cfg, NARROW_RANGES)?;
    ok(
        "generate",
        &bench(&[
            "generate",
            "--samples",
            "500",
            "--seed",
            "3",
            "--config",
            s(&sim_cfg),
            "--out",
            s(&data),
        ]),
    );
    let net_cfg = tmp.path().join("net.toml");
    std::fs::write(&net_cfg, TINY_NET)?;
    let model = tmp.path().join("model");
    ok(
        "train",
        &bench(&[
            "train",
            "--data",
            s(&data),
            "--out",
            s(&model),
            "--config",
            s(&net_cfg),
        ]),
    );
    // Fewer MC samples keep the test short; the loop is the same.
    let job = tmp.path().join("job.toml");
    std::fs::write(&job, "[mc]\nsamples = 5\np = 0.1\n")?;
    let out = tmp.path().join("servo");
    ok(
        "servo",
        &bench(&[
            "servo",
            "--model",
            s(&model),
            "--shape",
            "disk",
            "--filter",
            "kalman",
            "--seed",
            "1",
            "--config",
            s(&job),
            "--out",
            s(&out),
        ]),
    );
    for f in [
        "config.toml",
        "trajectory.csv",
        "trajectory.png",
        "metrics.json",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json"))?)?;
    assert_eq!(m["status"], "completed", "{m}");
    assert!(m["coverage"].as_f64().ok_or("coverage")? > 0.95, "{m}");
    // The network's variances reached the filter: raw and filtered columns are filled.
    let csv = std::fs::read_to_string(out.join("trajectory.csv"))?;
    let header: Vec<&str> = csv.lines().next().ok_or("empty csv")?.split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or(name.to_string())
    };
    let (rv, fv) = (col("raw_var_x_mm2")?, col("filtered_var_x_mm2")?);
    for line in csv.lines().skip(1) {
        let cells: Vec<&str> = line.split(',').collect();
        let raw_var: f64 = cells[rv].parse()?;
        let filt_var: f64 = cells[fv].parse()?;
        assert!(
            raw_var > 0.0 && filt_var > 0.0 && filt_var <= raw_var + 1e-9,
            "{line}"
        );
    }
    Ok(())
}
