//! Helpers of the unit tests: seeded random data, a Monte Carlo reference for the ADF
//! rules, tiny networks and datasets.

use crate::config::*;
use crate::data::{write_synthetic, Dataset};
use crate::train::TrainConfig;
use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

pub(crate) type R = std::result::Result<(), Box<dyn std::error::Error>>;

pub(crate) fn randn(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let z: f64 = StandardNormal.sample(rng);
            (scale * z) as f32
        })
        .collect()
}

/// Draw `draws` samples of x ~ N(m, v) element-wise, apply `f`, return sample mean and
/// variance per output element.
pub(crate) fn monte_carlo(
    m: &[f32],
    v: &[f32],
    draws: usize,
    rng: &mut ChaCha8Rng,
    mut f: impl FnMut(&[f32]) -> Vec<f32>,
) -> (Vec<f64>, Vec<f64>) {
    let mut s1: Vec<f64> = Vec::new();
    let mut s2: Vec<f64> = Vec::new();
    let mut x = vec![0f32; m.len()];
    for _ in 0..draws {
        for i in 0..m.len() {
            let z: f64 = StandardNormal.sample(rng);
            x[i] = m[i] + (v[i] as f64).sqrt() as f32 * z as f32;
        }
        let y = f(&x);
        if s1.is_empty() {
            s1 = vec![0.0; y.len()];
            s2 = vec![0.0; y.len()];
        }
        for (j, yj) in y.iter().enumerate() {
            s1[j] += *yj as f64;
            s2[j] += (*yj as f64).powi(2);
        }
    }
    let n = draws as f64;
    let mean: Vec<f64> = s1.iter().map(|s| s / n).collect();
    let var = s2
        .iter()
        .zip(&mean)
        .map(|(s, mu)| s / n - mu * mu)
        .collect();
    (mean, var)
}

pub(crate) fn close(a: f64, b: f64, abs: f64, rel: f64) -> bool {
    (a - b).abs() <= abs + rel * b.abs()
}

pub(crate) fn tiny_net() -> NetConfig {
    NetConfig {
        width: 2,
        stem_kernel: 5,
        stem_stride: 4,
        stem_pool: true,
        hidden: 16,
        p_tr: 0.1,
        train_dropout: DropoutPlacement::HeadOnly,
        log_var: false,
    }
}

pub(crate) fn random_images(n: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            (0..IMAGE_SIZE * IMAGE_SIZE)
                .map(|_| if rng.random_bool(0.3) { 255 } else { 0 })
                .collect()
        })
        .collect()
}

/// Give batch-norm non-trivial running statistics so the BN folding is exercised.
pub(crate) fn perturb_bn(varmap: &candle_nn::VarMap, seed: u64) -> R {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = varmap.data().lock().unwrap();
    for (name, var) in data.iter() {
        let n = var.as_tensor().elem_count();
        let vals: Option<Vec<f32>> = if name.ends_with("running_mean")
            || name.contains(".bn") && name.ends_with("bias")
        {
            Some((0..n).map(|_| rng.random_range(-0.3..0.3)).collect())
        } else if name.ends_with("running_var") || name.contains("bn") && name.ends_with("weight") {
            Some((0..n).map(|_| rng.random_range(0.5..1.5)).collect())
        } else {
            None
        };
        if let Some(v) = vals {
            var.set(&Tensor::from_vec(v, n, &Device::Cpu)?)?;
        }
    }
    Ok(())
}

pub(crate) fn synth(
    n: usize,
    seed: u64,
) -> Result<(tempfile::TempDir, Dataset), Box<dyn std::error::Error>> {
    let dir = tempfile::tempdir()?;
    write_synthetic(dir.path(), n, seed)?;
    let ds = Dataset::load(dir.path())?;
    Ok((dir, ds))
}

pub(crate) fn tiny_train_config(epochs: usize) -> TrainConfig {
    TrainConfig {
        net: NetConfig {
            width: 4,
            stem_kernel: 7,
            stem_stride: 4,
            stem_pool: false,
            hidden: 32,
            p_tr: 0.1,
            train_dropout: DropoutPlacement::HeadOnly,
            log_var: false,
        },
        epochs,
        batch_size: 8,
        lr: 0.003,
        // Constant: with cosine, a 1-epoch run then `--resume` to 2 epochs follows a
        // different schedule than a 2-epoch run (by design), which the resume test compares.
        lr_schedule: crate::train::LrSchedule::Constant,
        // No warm-up either: its length follows the run's, so it would re-time too.
        warmup_epochs: 0,
        seed: 5,
        val_fraction: 0.2,
        test_fraction: 0.1,
        ..Default::default()
    }
}

// ---- bad input -------------------------------------------------------------------------

pub(crate) fn err_string<T: std::fmt::Debug>(r: crate::Result<T>) -> String {
    let e = r.expect_err("expected an error").to_string();
    assert!(!e.contains('\n'), "error is not one line: {e}");
    e
}

/// Every instruction set `pulp` can dispatch to on this CPU, scalar first: kernels that
/// promise the same bits everywhere are checked on each.
pub(crate) use kernels::simd::available as instruction_sets;

/// The bit patterns of a tensor's values, flattened: for "the same bits" assertions.
pub(crate) fn bits(t: &candle_core::Tensor) -> candle_core::Result<Vec<u32>> {
    Ok(t.flatten_all()?
        .to_vec1::<f32>()?
        .iter()
        .map(|v| v.to_bits())
        .collect())
}

/// `f` on a rayon pool of `threads` threads.
pub(crate) fn on_threads<T: Send>(
    threads: usize,
    f: impl FnOnce() -> candle_core::Result<T> + Send,
) -> candle_core::Result<T> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(candle_core::Error::wrap)?
        .install(f)
}
