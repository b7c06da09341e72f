//! rerun recordings (feature `rerun`): the servo recorder's entities read back from rerun's
//! memory sink, and the files `servo --rerun` and `evaluate --rerun` write.
#![cfg(feature = "rerun")]

mod common;
use common::{bench, s};
use controller::{Measurement, ServoRecord};
use shapes::{EdgePose, Pose2};
use std::collections::BTreeMap;
use tactile_bench::recording::{record_evaluation_to, ServoRecorder, TestPoint};

type R = Result<(), Box<dyn std::error::Error>>;

/// Rows logged per entity path in a memory recording.
fn rows(
    storage: &rerun::sink::MemorySinkStorage,
) -> Result<BTreeMap<String, usize>, Box<dyn std::error::Error>> {
    let mut out = BTreeMap::new();
    let msgs = storage.take();
    assert!(!msgs.is_empty(), "nothing recorded");
    for msg in msgs {
        if let rerun::log::LogMsg::ArrowMsg(_, m) = msg {
            let chunk = rerun::log::Chunk::from_arrow_msg(&m)?;
            *out.entry(chunk.entity_path().to_string()).or_default() += chunk.num_rows();
        }
    }
    Ok(out)
}

#[test]
fn a_servo_recording_holds_every_entity_per_step() -> R {
    let (rec, storage) = rerun::RecordingStreamBuilder::new("test").memory()?;
    let disk = shapes::load_shape("disk")?;
    let mut r = ServoRecorder::to_stream(rec, disk.as_ref(), 2.0);
    let m = |x: f64| Measurement {
        x_mm: x,
        yaw_deg: 2.0 * x,
        var_x_mm2: 0.04,
        var_yaw_deg2: 4.0,
    };
    let steps = 5;
    for step in 0..steps {
        r.image(&image::GrayImage::from_pixel(
            128,
            128,
            image::Luma([step as u8 * 40]),
        ));
        r.step(&ServoRecord {
            step,
            pose: Pose2::new(50.0, 2.0 * step as f64, 0.5 * step as f64),
            true_edge: Some(EdgePose::new(0.1, 1.0)),
            raw: Some(m(0.3)),
            filtered: (step > 0).then(|| m(0.2)),
            frames: 1,
            scheduled: false,
            progress_mm: 2.0 * step as f64,
            step_ms: 1.0,
        });
    }
    r.finish()?;
    let got = rows(&storage)?;
    for (entity, n) in [
        ("/world/contour", 1),
        ("/world/trajectory", steps),
        ("/world/sensor", steps),
        ("/world/sensor/x_axis", steps),
        ("/tactile/image", steps),
        ("/estimate/x_mm/raw", steps),
        ("/estimate/x_mm/raw/plus_sigma", steps),
        ("/estimate/yaw_deg/raw/minus_sigma", steps),
        ("/estimate/x_mm/filtered", steps - 1),
        ("/estimate/yaw_deg/truth", steps),
        ("/edge_pose/raw", steps),
        ("/edge_pose/filtered", steps - 1),
        ("/edge_pose/truth", steps),
        ("/control/correction/x_mm", steps - 1),
        ("/control/correction/yaw_deg", steps - 1),
    ] {
        assert_eq!(got.get(entity).copied(), Some(n), "{entity} in {got:?}");
    }
    Ok(())
}

#[test]
fn an_evaluation_recording_holds_images_predictions_truth_and_sigma() -> R {
    let (rec, storage) = rerun::RecordingStreamBuilder::new("test").memory()?;
    let px = vec![0u8; 128 * 128];
    let p = estimator::PosePrediction {
        x_mm: 1.0,
        yaw_deg: 3.0,
        var_x_mm2: 0.01,
        var_yaw_deg2: 1.0,
    };
    let points: Vec<TestPoint> = (0..3)
        .map(|i| TestPoint {
            pixels: &px,
            prediction: p,
            truth: (i as f64, 0.0),
        })
        .collect();
    record_evaluation_to(rec, &points)?;
    let got = rows(&storage)?;
    for e in [
        "/test/image",
        "/test/x_mm/prediction",
        "/test/x_mm/prediction/plus_sigma",
        "/test/yaw_deg/prediction/minus_sigma",
        "/test/x_mm/truth",
        "/test/yaw_deg/truth",
    ] {
        assert_eq!(got.get(e).copied(), Some(3), "{e} in {got:?}");
    }
    Ok(())
}

fn is_rrd(path: &std::path::Path) -> Result<bool, std::io::Error> {
    let bytes = std::fs::read(path)?;
    Ok(bytes.len() > 1000 && bytes.starts_with(b"RRF2"))
}

#[test]
fn servo_and_evaluate_write_rrd_files() -> R {
    let tmp = tempfile::tempdir()?;
    let rrd = tmp.path().join("lap.rrd");
    let out = bench(&[
        "servo",
        "--shape",
        "disk",
        "--estimator",
        "oracle",
        "--out",
        s(&tmp.path().join("lap")),
        "--rerun",
        s(&rrd),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(is_rrd(&rrd)?, "{}", rrd.display());
    assert!(!tmp.path().join(".lap.rrd.tmp").exists());

    let data = tmp.path().join("data");
    estimator::data::write_synthetic(&data, 50, 4)?;
    let cfg = tmp.path().join("tiny.toml");
    std::fs::write(
        &cfg,
        "epochs = 1\nbatch_size = 8\ntest_fraction = 0.25\n[net]\nwidth = 4\nhidden = 16\n",
    )?;
    let model = tmp.path().join("model");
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
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rrd = tmp.path().join("eval.rrd");
    let out = bench(&[
        "evaluate",
        "--model",
        s(&model),
        "--data",
        s(&data),
        "--out",
        s(&tmp.path().join("eval")),
        "--rerun",
        s(&rrd),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(is_rrd(&rrd)?);
    // A recording that cannot be created (its folder would be inside a file) is a one-line
    // error naming it. (A missing folder is made, as for every file the bench writes.)
    let blocker = tmp.path().join("a-file");
    std::fs::write(&blocker, b"not a folder")?;
    let bad = blocker.join("x.rrd");
    let out = bench(&[
        "servo",
        "--shape",
        "disk",
        "--estimator",
        "oracle",
        "--out",
        s(&tmp.path().join("lap2")),
        "--rerun",
        s(&bad),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("x.rrd"), "{err}");
    Ok(())
}
