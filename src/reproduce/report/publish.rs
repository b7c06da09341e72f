//! Publishing what the stages made: the tuning outputs beside the report, and the servo
//! model as the default model (`OUT/model/`), replaced whole.

use anyhow::{Context, Result};
use std::path::Path;

/// Copy what `tune` left in the model folder (tune.csv, plots, mc.json) into `dest`.
pub(crate) fn copy_tune_outputs(model: &Path, dest: &Path) -> Result<()> {
    std::fs::create_dir_all(dest).with_context(|| format!("creating {}", dest.display()))?;
    let entries =
        std::fs::read_dir(model).with_context(|| format!("reading {}", model.display()))?;
    for e in entries {
        let path = e?.path();
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let wanted = name.starts_with("tune") || name == "mc.json";
        if wanted && path.is_file() {
            std::fs::copy(&path, dest.join(&name))
                .with_context(|| format!("copying {}", path.display()))?;
        }
    }
    Ok(())
}

/// The files of the servo model that `reproduce` publishes as the default model
/// (`OUT/model/`, see [`crate::default_model`]); `mc.json` only when tuned, `dataset.json`
/// (the training set's fingerprint) where the model has one.
pub(crate) const MODEL_FILES: [&str; 6] = [
    "model.json",
    "model.safetensors",
    "mc.json",
    "split.json",
    "train_log.csv",
    "dataset.json",
];

/// Copy the model's [`MODEL_FILES`] into `dest`, replacing it whole: they are copied into a
/// sibling temporary folder first, which is then renamed, so `dest` is never half-written.
pub(crate) fn publish_model(model: &Path, dest: &Path) -> Result<()> {
    let parent = dest.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let tmp = parent.join(".model.tmp");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).with_context(|| format!("clearing {}", tmp.display()))?;
    }
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    for name in MODEL_FILES {
        let src = model.join(name);
        if src.is_file() {
            std::fs::copy(&src, tmp.join(name))
                .with_context(|| format!("copying {}", src.display()))?;
        } else if name != "mc.json" && name != "dataset.json" {
            anyhow::bail!("{}: missing, cannot publish the model", src.display());
        }
    }
    if dest.exists() {
        std::fs::remove_dir_all(dest).with_context(|| format!("clearing {}", dest.display()))?;
    }
    std::fs::rename(&tmp, dest).with_context(|| format!("renaming to {}", dest.display()))?;
    Ok(())
}
