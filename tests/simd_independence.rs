//! The same seed trains the same model bytes, and predicts the same bits, on every
//! instruction set: `TACTILE_BENCH_SIMD=scalar` (and `avx2` where the CPU has AVX-512)
//! against the best the CPU has. This is what makes a `results/` folder reproducible on
//! another machine, not only on the one that wrote it.

mod common;
use common::{assert_one_line_error, bench_with_env, s};
use std::path::Path;
use std::process::Output;

type R = Result<(), Box<dyn std::error::Error>>;

/// The default width (its last stage is 64 channels wide, past the narrow layers' input
/// gradient), the heteroscedastic head and its refit: every kind of product training has.
const SMALL: &str = r#"
epochs = 1
batch_size = 16
lr = 0.003
seed = 4
val_fraction = 0.2
test_fraction = 0.2
log_var_refit_epochs = 1
[net]
width = 8
stem_stride = 4
hidden = 48
log_var = true
"#;

fn bench_with(simd: &str, args: &[&str]) -> Output {
    bench_with_env(
        &[("TACTILE_BENCH_SIMD", simd), ("RAYON_NUM_THREADS", "2")],
        args,
    )
}

fn ok(out: Output, what: &str) -> Output {
    assert!(
        out.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Train on `data` with `simd` into `dir/simd`; the checkpoint's bytes and the predictions
/// (with their uncertainty) for `images`.
fn train_and_predict(
    simd: &str,
    dir: &Path,
    data: &Path,
    cfg: &Path,
    images: &[String],
) -> Result<(Vec<u8>, Vec<u8>), Box<dyn std::error::Error>> {
    let model = dir.join(simd);
    ok(
        bench_with(
            simd,
            &[
                "train",
                "--data",
                s(data),
                "--out",
                s(&model),
                "--config",
                s(cfg),
            ],
        ),
        simd,
    );
    let mut args = vec!["predict", "--model", s(&model), "--json"];
    args.extend(images.iter().map(String::as_str));
    let pred = ok(bench_with(simd, &args), simd).stdout;
    Ok((std::fs::read(model.join("model.safetensors"))?, pred))
}

#[test]
fn every_instruction_set_trains_the_same_bytes() -> R {
    let tmp = tempfile::tempdir()?;
    let data = tmp.path().join("data");
    estimator::data::write_synthetic(&data, 64, 8)?;
    let cfg = tmp.path().join("small.toml");
    std::fs::write(&cfg, SMALL)?;
    let mut images: Vec<String> = std::fs::read_dir(data.join("images"))?
        .map(|e| e.map(|e| e.path().to_string_lossy().into_owned()))
        .collect::<Result<_, _>>()?;
    images.sort();
    images.truncate(6);

    let best = train_and_predict("auto", tmp.path(), &data, &cfg, &images)?;
    #[allow(unused_mut)]
    let mut others = vec!["scalar"];
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("fma") {
        others.push("avx2");
    }
    for simd in others {
        let got = train_and_predict(simd, tmp.path(), &data, &cfg, &images)?;
        assert!(got.0 == best.0, "{simd}: the checkpoint's bytes differ");
        assert_eq!(
            String::from_utf8_lossy(&got.1),
            String::from_utf8_lossy(&best.1),
            "{simd}: the predictions differ"
        );
    }
    Ok(())
}

#[test]
fn an_unknown_instruction_set_is_a_one_line_error() {
    let tmp = tempfile::tempdir().unwrap();
    let out = bench_with("sse9", &["shapes", "--out", s(tmp.path())]);
    assert_one_line_error(&out, "TACTILE_BENCH_SIMD");
    // Nothing was written before the check.
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
}
