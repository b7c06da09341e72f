//! A model folder knows its dataset: `train` records it in `MODEL/dataset.json`, and
//! `evaluate`/`tune` refuse another dataset with the same file names unless
//! `--other-dataset`; `predict` on an untuned model says which MC settings stand in.

mod common;
use common::{bench, s};

const TINY_TRAIN: &str = r#"
epochs = 1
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
fn evaluate_and_tune_refuse_a_dataset_the_model_was_not_trained_on() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    // The same image names and count; other images and labels (another seed).
    // 60 samples: a test split of 12, enough for evaluate's σ deciles.
    estimator::data::write_synthetic(&a, 60, 5).unwrap();
    estimator::data::write_synthetic(&b, 60, 6).unwrap();
    let cfg = tmp.path().join("tiny.toml");
    std::fs::write(&cfg, TINY_TRAIN).unwrap();
    let model = tmp.path().join("model");
    let r = bench(&[
        "train",
        "--data",
        s(&a),
        "--out",
        s(&model),
        "--config",
        s(&cfg),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(model.join("dataset.json").exists());
    let ev = tmp.path().join("ev");
    for args in [
        vec![
            "evaluate",
            "--model",
            s(&model),
            "--data",
            s(&b),
            "--out",
            s(&ev),
        ],
        vec!["tune", "--model", s(&model), "--data", s(&b), "--p", "0.1"],
    ] {
        let r = bench(&args);
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(
            err.contains("not the dataset") && err.contains("--other-dataset"),
            "{err}"
        );
    }
    assert!(!ev.exists(), "nothing was evaluated");
    // Its own dataset passes the check; --other-dataset lets the other one through.
    let r = bench(&[
        "tune",
        "--model",
        s(&model),
        "--data",
        s(&a),
        "--p",
        "0.1",
        "--samples",
        "2",
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let r = bench(&[
        "evaluate",
        "--model",
        s(&model),
        "--data",
        s(&b),
        "--out",
        s(&ev),
        "--other-dataset",
        "--samples",
        "2",
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
}

#[test]
fn predict_on_an_untuned_model_says_which_settings_it_uses() {
    let tmp = tempfile::tempdir().unwrap();
    let a = tmp.path().join("a");
    estimator::data::write_synthetic(&a, 30, 5).unwrap();
    let cfg = tmp.path().join("tiny.toml");
    std::fs::write(&cfg, TINY_TRAIN).unwrap();
    let model = tmp.path().join("model");
    let r = bench(&[
        "train",
        "--data",
        s(&a),
        "--out",
        s(&model),
        "--config",
        s(&cfg),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let img = a.join("images").join("000000.png");
    let r = bench(&["predict", "--model", s(&model), s(&img)]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{err}");
    assert!(
        err.contains("no mc.json") && err.contains("n = 13"),
        "{err}"
    );
    // Every setting given on the command line: nothing stands in, no note.
    let r = bench(&[
        "predict",
        "--model",
        s(&model),
        s(&img),
        "--samples",
        "3",
        "--p",
        "0.2",
        "--placement",
        "head_only",
    ]);
    assert!(r.status.success());
    assert!(!String::from_utf8_lossy(&r.stderr).contains("mc.json"));
}
