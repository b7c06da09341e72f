//! Loading a model folder written by PyTorch (`python/tactile_net.py`), without torch: the
//! fixture in tests/data/torch_tiny was made once with `python/check_interop.py
//! --write-golden` (a width-2 network with random batch-norm statistics, its weights under
//! PyTorch's torchvision-style names, one simulated tactile image and PyTorch's outputs).

use estimator::{McConfig, Model};
use std::path::{Path, PathBuf};

type R = Result<(), Box<dyn std::error::Error>>;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/torch_tiny")
}

#[test]
fn a_pytorch_model_predicts_what_pytorch_predicted() -> R {
    let dir = fixture();
    // The fixture really is in PyTorch's naming (so this exercises the mapping).
    let raw =
        candle_core::safetensors::load(dir.join("model.safetensors"), &candle_core::Device::Cpu)?;
    assert!(raw.contains_key("layer2.0.downsample.1.running_var"));
    assert!(raw.contains_key("bn1.num_batches_tracked"));
    assert!(!raw.contains_key("stem.conv.weight"));

    let want: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json"))?)?;
    let model = Model::load(&dir)?;
    let px = estimator::data::load_image(&dir.join("input.png"))?;
    let p = model.predict_pixels(&[&px])?[0];
    let (wx, wy) = (
        want["x_mm"].as_f64().unwrap(),
        want["yaw_deg"].as_f64().unwrap(),
    );
    assert!((p.x_mm - wx).abs() < 1e-4, "x {} vs PyTorch {wx}", p.x_mm);
    assert!(
        (p.yaw_deg - wy).abs() < 1e-3,
        "yaw {} vs PyTorch {wy}",
        p.yaw_deg
    );
    // The untrained model.json (val_loss null) reads as NaN.
    assert!(model.info().val_loss.is_nan());
    // The uncertainty path runs on it too.
    let u = model
        .uncertain(McConfig::default(), 1)
        .predict_pixels(&[&px])?[0];
    assert!(u.var_x_mm2.is_finite() && u.var_x_mm2 > 0.0, "{u:?}");
    Ok(())
}

#[test]
fn a_shape_mismatch_names_the_pytorch_tensor_and_both_shapes() -> R {
    let tmp = tempfile::tempdir()?;
    for f in ["model.json", "model.safetensors"] {
        std::fs::copy(fixture().join(f), tmp.path().join(f))?;
    }
    let j = tmp.path().join("model.json");
    let text = std::fs::read_to_string(&j)?;
    assert!(text.contains("\"stem_kernel\": 3"), "{text}");
    std::fs::write(&j, text.replace("\"stem_kernel\": 3", "\"stem_kernel\": 5"))?;
    let e = Model::load(tmp.path()).unwrap_err().to_string();
    assert!(
        e.contains("'conv1.weight' (= 'stem.conv.weight')")
            && e.contains("[2, 1, 3, 3]")
            && e.contains("[2, 1, 5, 5]")
            && !e.contains('\n'),
        "{e}"
    );
    Ok(())
}
