//! End-to-end test of the estimator commands on a tiny synthetic dataset: train → predict →
//! tune → evaluate, and the one-line / exit-code-2 contract for bad input.

mod common;
use common::{assert_one_line_error, bench, s, tiny_training};

type R = Result<(), Box<dyn std::error::Error>>;

const TINY: &str = r#"
epochs = 2
batch_size = 8
lr = 0.003
seed = 3
val_fraction = 0.2
test_fraction = 0.2
[net]
width = 4
stem_stride = 4
hidden = 32
"#;

#[test]
fn train_predict_tune_evaluate_and_errors() -> R {
    let tmp = tempfile::tempdir()?;
    let (data, cfg, model) = tiny_training(tmp.path(), 50, 21, TINY)?;

    let out = bench(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&model),
        "--config",
        s(&cfg),
    ]);
    assert!(
        out.status.success(),
        "train: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "model.safetensors",
        "model.json",
        "split.json",
        "train_log.csv",
    ] {
        assert!(model.join(f).exists(), "{f}");
    }
    let log = std::fs::read_to_string(model.join("train_log.csv"))?;
    assert_eq!(log.lines().count(), 3, "{log}");

    let img = data.join("images").join("000000.png");
    let out = bench(&["predict", "--model", s(&model), s(&img)]);
    assert!(
        out.status.success(),
        "predict: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout)?;
    assert!(
        text.contains("x = ") && text.contains("mm") && text.contains('±'),
        "{text}"
    );

    let out = bench(&[
        "tune",
        "--model",
        s(&model),
        "--data",
        s(&data),
        "--p",
        "0.0:0.3:0.1",
        "--samples",
        "5",
    ]);
    assert!(
        out.status.success(),
        "tune: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let tune = std::fs::read_to_string(model.join("tune.csv"))?;
    assert_eq!(tune.lines().count(), 5, "{tune}");
    assert!(model.join("tune.png").exists() && model.join("mc.json").exists());

    let eval = tmp.path().join("eval");
    let out = bench(&[
        "evaluate",
        "--model",
        s(&model),
        "--data",
        s(&data),
        "--out",
        s(&eval),
    ]);
    assert!(
        out.status.success(),
        "evaluate: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let off: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(eval.join("offline.json"))?)?;
    for k in [
        "mae_x_mm",
        "mae_yaw_deg",
        "mae_x_mm_filtered",
        "mae_yaw_deg_filtered",
        "nll",
        "coverage_1sigma",
        "coverage_2sigma",
    ] {
        assert!(off[k].as_f64().is_some_and(f64::is_finite), "{k} in {off}");
    }
    let c1 = off["coverage_1sigma"].as_f64().unwrap();
    let c2 = off["coverage_2sigma"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&c1) && c1 <= c2 && c2 <= 1.0);
    for f in ["offline_x.png", "offline_yaw.png", "sigma_vs_label.png"] {
        assert!(eval.join(f).exists(), "{f}");
    }

    // Bad input: each a one-line error and exit code 2.
    let bad = tmp.path().join("bad.png");
    image::GrayImage::new(64, 128).save(&bad)?;
    assert_one_line_error(
        &bench(&["predict", "--model", s(&model), s(&bad)]),
        "bad.png",
    );
    image::RgbImage::new(128, 128).save(&bad)?;
    assert_one_line_error(
        &bench(&["predict", "--model", s(&model), s(&bad)]),
        "grayscale",
    );
    let missing = tmp.path().join("nope.png");
    assert_one_line_error(
        &bench(&["predict", "--model", s(&model), s(&missing)]),
        "nope.png",
    );
    assert_one_line_error(
        &bench(&["predict", "--model", s(&model), "--p", "1.0", s(&img)]),
        "p_MC",
    );
    assert_one_line_error(
        &bench(&["predict", "--model", s(&model), "--samples", "0", s(&img)]),
        "samples",
    );
    assert_one_line_error(
        &bench(&[
            "tune",
            "--model",
            s(&model),
            "--data",
            s(&data),
            "--p",
            "0.2,1.2",
        ]),
        "p_MC",
    );
    // Checkpoint that does not match model.json.
    let j = model.join("model.json");
    let orig = std::fs::read_to_string(&j)?;
    std::fs::write(&j, orig.replace("\"hidden\": 32", "\"hidden\": 33"))?;
    assert_one_line_error(
        &bench(&["predict", "--model", s(&model), s(&img)]),
        "does not match",
    );
    std::fs::write(&j, orig)?;
    // targets.csv with a NaN label.
    let t = data.join("targets.csv");
    let csv = std::fs::read_to_string(&t)?;
    let mut lines: Vec<String> = csv.lines().map(String::from).collect();
    let mut f: Vec<String> = lines[1].split(',').map(String::from).collect();
    f[2] = "nan".into();
    lines[1] = f.join(",");
    std::fs::write(&t, lines.join("\n"))?;
    let m2 = tmp.path().join("m2");
    assert_one_line_error(
        &bench(&[
            "train",
            "--data",
            s(&data),
            "--out",
            s(&m2),
            "--config",
            s(&cfg),
        ]),
        "pose_yaw_deg",
    );
    // Unknown config field.
    std::fs::write(&cfg, format!("{TINY}\nwidht = 3\n"))?;
    assert_one_line_error(
        &bench(&[
            "train",
            "--data",
            s(&data),
            "--out",
            s(&m2),
            "--config",
            s(&cfg),
        ]),
        "tiny.toml",
    );
    Ok(())
}

#[test]
fn bench_estimator_prints_the_table_and_rejects_a_bad_image() -> R {
    let tmp = tempfile::tempdir()?;
    // A tiny untrained network, a few repetitions: this checks the command, not the speed.
    let json = tmp.path().join("bench.json");
    let out = bench(&[
        "bench",
        "estimator",
        "--width",
        "4",
        "--iters",
        "3",
        "--samples",
        "3",
        "--no-train",
        "--threads",
        "1",
        "--json",
        s(&json),
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("simulated disk-edge image"), "{text}");
    for row in [
        "| deterministic |",
        "head-only dropout |",
        "every-block dropout |",
    ] {
        let line = text
            .lines()
            .find(|l| l.contains(row))
            .unwrap_or_else(|| panic!("{row}: {text}"));
        // Latency and ratio are positive numbers.
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        let latency: f64 = cells[2].parse()?;
        let ratio: f64 = cells[3].parse()?;
        assert!(latency > 0.0 && ratio > 0.0, "{line}");
    }
    // The same numbers as JSON, with the network and thread count.
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json)?)?;
    for key in ["deterministic_ms", "probabilistic_ms", "every_block_ms"] {
        assert!(v[key].as_f64().is_some_and(|t| t > 0.0), "{key}: {v}");
    }
    assert!(v["train_images_per_s"].is_null(), "--no-train: {v}");
    assert_eq!(v["net"]["width"], 4);
    assert_eq!(v["threads"], 1);
    let bad = tmp.path().join("small.png");
    image::GrayImage::new(64, 64).save(&bad)?;
    assert_one_line_error(
        &bench(&[
            "bench",
            "estimator",
            "--width",
            "4",
            "--iters",
            "1",
            "--no-train",
            "--image",
            s(&bad),
        ]),
        "small.png",
    );
    Ok(())
}
