//! The report's latency timing: batch-1 deterministic and probabilistic prediction.

use anyhow::{Context, Result};
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

/// Batch-1 latency of the deterministic and the probabilistic (tuned ADF + MC) prediction.
#[derive(Debug, Clone, Serialize)]
pub struct Latency {
    pub deterministic_ms: f64,
    pub probabilistic_ms: f64,
    pub ratio: f64,
    pub images: usize,
}

/// Median batch-1 latency over the first `count` images of the dataset.
pub(crate) fn measure_latency(
    model: &estimator::Model,
    data: &Path,
    count: usize,
) -> Result<Latency> {
    let mut names: Vec<_> = std::fs::read_dir(data.join("images"))
        .with_context(|| format!("reading {}", data.join("images").display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    names.sort();
    names.truncate(count.max(1));
    let images = names
        .iter()
        .map(|p| {
            image::open(p)
                .map(|i| i.to_luma8())
                .with_context(|| format!("reading {}", p.display()))
        })
        .collect::<Result<Vec<_>>>()?;
    let mut predictor = model.uncertain(model.tuned_mc(), 0);
    // Warm up both paths once.
    model.predict(&images[..1])?;
    predictor.predict(&images[0])?;
    let mut det = Vec::new();
    let mut prob = Vec::new();
    for img in &images {
        let t = Instant::now();
        model.predict(std::slice::from_ref(img))?;
        det.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        predictor.predict(img)?;
        prob.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let d = crate::io::median(&mut det);
    let p = crate::io::median(&mut prob);
    Ok(Latency {
        deterministic_ms: d,
        probabilistic_ms: p,
        ratio: p / d,
        images: images.len(),
    })
}
