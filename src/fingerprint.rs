//! Which dataset a model was trained on: `MODEL/dataset.json` records the dataset's master
//! seed and count (from its `meta.json`, where it has one), its row count and a hash of its
//! `targets.csv` (64-bit FNV-1a, hex: enough to tell datasets apart, not a security hash).
//! `train` writes it; `evaluate` and `tune` compare it with `--data` and refuse another
//! dataset (its splits would index images the model may have trained on) unless
//! `--other-dataset` says so. A model folder without the file (trained before it existed,
//! or by `python/tactile_net.py train`) cannot be checked: they print a one-line warning.

use crate::error::{Result, StageError};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The file in the model folder.
pub const FILE: &str = "dataset.json";

/// What identifies a dataset folder.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetFingerprint {
    /// `meta.json`'s `master_seed` (`None` without a meta.json).
    pub master_seed: Option<u64>,
    /// `meta.json`'s `count` (`None` without a meta.json).
    pub count: Option<u64>,
    /// Data rows of `targets.csv`.
    pub rows: usize,
    /// FNV-1a 64 of `targets.csv`'s bytes, 16 hex digits.
    pub targets_fnv1a64: String,
}

/// 64-bit FNV-1a of `bytes`.
pub(crate) fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| StageError::Read {
        path: path.display().to_string(),
        source,
    })
}

impl DatasetFingerprint {
    /// The fingerprint of the dataset folder `data`.
    pub fn of(data: &Path) -> Result<Self> {
        let targets = read(&data.join("targets.csv"))?;
        let rows = targets
            .split(|&b| b == b'\n')
            .skip(1)
            .filter(|l| !l.iter().all(u8::is_ascii_whitespace))
            .count();
        let meta_path = data.join("meta.json");
        let meta: Option<serde_json::Value> = if meta_path.exists() {
            Some(serde_json::from_slice(&read(&meta_path)?)?)
        } else {
            None
        };
        let field = |k: &str| {
            meta.as_ref()
                .and_then(|m| m.get(k))
                .and_then(|v| v.as_u64())
        };
        Ok(Self {
            master_seed: field("master_seed"),
            count: field("count"),
            rows,
            targets_fnv1a64: format!("{:016x}", fnv1a64(&targets)),
        })
    }
}

/// Record in `model/dataset.json` that the model was trained on `data`.
pub fn record(model: &Path, data: &Path) -> Result<()> {
    let fp = DatasetFingerprint::of(data)?;
    let json = serde_json::to_vec_pretty(&fp)?;
    crate::io::write_atomic(&model.join(FILE), &json)?;
    Ok(())
}

/// Check that `data` is the dataset `model` was trained on (when the model folder records
/// one); `allow_other` skips the check. A model folder without `dataset.json` (one that
/// `python/tactile_net.py train` wrote, or one trained before the file existed) cannot be
/// checked: the result is then a one-line warning saying so, for the caller to print.
pub fn check(model: &Path, data: &Path, allow_other: bool) -> Result<Option<String>> {
    let path = model.join(FILE);
    if allow_other {
        return Ok(None);
    }
    if !path.exists() {
        return Ok(Some(format!(
            "warning: {} has no {FILE}, so its split cannot be checked against the dataset {}: \
             if that is not the set it was trained on, its held-out images may be training images",
            model.display(),
            data.display()
        )));
    }
    let trained: DatasetFingerprint = serde_json::from_slice(&read(&path)?)?;
    let given = DatasetFingerprint::of(data)?;
    if trained == given {
        return Ok(None);
    }
    let show = |f: &DatasetFingerprint| {
        format!(
            "seed {}, count {}, {} rows, targets.csv {}",
            f.master_seed.map_or("?".into(), |s| s.to_string()),
            f.count.map_or("?".into(), |c| c.to_string()),
            f.rows,
            f.targets_fnv1a64
        )
    };
    Err(StageError::OtherDataset {
        model: model.display().to_string(),
        data: data.display().to_string(),
        detail: format!("trained on {}; given {}", show(&trained), show(&given)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dataset(dir: &Path, seed: u64, rows: &str) {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(
            dir.join("targets.csv"),
            format!("sensor_image,pose_x_mm\n{rows}"),
        )
        .unwrap();
        std::fs::write(
            dir.join("meta.json"),
            format!("{{\"master_seed\": {seed}, \"count\": 2}}"),
        )
        .unwrap();
    }

    #[test]
    fn a_model_refuses_a_dataset_other_than_its_own() {
        let tmp = tempfile::tempdir().unwrap();
        let (a, b, model) = (
            tmp.path().join("a"),
            tmp.path().join("b"),
            tmp.path().join("m"),
        );
        dataset(&a, 1, "0.png,1\n1.png,2\n");
        // Same file names, another seed and other targets.
        dataset(&b, 2, "0.png,3\n1.png,4\n");
        std::fs::create_dir_all(&model).unwrap();
        record(&model, &a).unwrap();
        assert_eq!(check(&model, &a, false).unwrap(), None);
        let e = check(&model, &b, false).unwrap_err().to_string();
        assert!(
            e.contains("--other-dataset") && e.contains("seed 1") && e.contains("seed 2"),
            "{e}"
        );
        assert!(!e.contains('\n'));
        assert_eq!(check(&model, &b, true).unwrap(), None);
        // A changed targets.csv alone (same seed) is another dataset too.
        dataset(&b, 1, "0.png,1\n1.png,2.5\n");
        assert!(check(&model, &b, false).is_err());
        let fp = DatasetFingerprint::of(&a).unwrap();
        assert_eq!((fp.master_seed, fp.count, fp.rows), (Some(1), Some(2), 2));
    }

    /// Issue 38: `evaluate` on a model without dataset.json (what `python/tactile_net.py
    /// train` writes) with another seed's data said nothing. It now warns, in one line naming
    /// the model and the dataset, that the split cannot be checked (`--other-dataset`, which
    /// asks for another dataset, stays quiet).
    #[test]
    fn a_model_without_dataset_json_warns_that_its_split_cannot_be_checked() {
        let tmp = tempfile::tempdir().unwrap();
        let (data, model) = (tmp.path().join("b"), tmp.path().join("torch-model"));
        dataset(&data, 2, "0.png,3\n1.png,4\n");
        std::fs::create_dir_all(&model).unwrap();
        let w = check(&model, &data, false).unwrap().expect("a warning");
        assert!(
            w.starts_with("warning: ")
                && w.contains("cannot be checked")
                && w.contains(&model.display().to_string())
                && w.contains(&data.display().to_string()),
            "{w}"
        );
        assert!(!w.contains('\n'));
        assert_eq!(check(&model, &data, true).unwrap(), None);
    }
}
