//! The dataset layout flags of `train`, `tune` and `evaluate`: a lab's own `targets.csv`
//! column names and the preprocessing of images that are not 128×128 8-bit gray.

use crate::error::{Result, StageError};
use estimator::preprocess::PreprocessConfig;
use estimator::{Columns, Dataset, DatasetLayout};
use std::path::Path;

/// How the dataset folder is laid out (the command's flags).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct LayoutOptions {
    /// The targets.csv columns of x (mm), yaw (degrees) and the image file name (relative to
    /// images/), all three: e.g. `x=pose_2,yaw=pose_6,image=sensor_image`. Default
    /// x=pose_x_mm,yaw=pose_yaw_deg,image=sensor_image. Pass the same mapping to train, tune
    /// and evaluate.
    #[arg(long, value_name = "x=COL,yaw=COL,image=COL")]
    pub columns: Option<String>,
    /// Accept images that are not 128×128 8-bit gray by preprocessing them as the camera
    /// does (gray, crop, area resize to 128×128, adaptive threshold, circular mask):
    /// `camera` for the camera's defaults (no crop, threshold block 61 offset 5, mask radius
    /// 60), or a TOML file with those settings (a hardware config's `[preprocess]` table, or
    /// its keys alone). Images already 128×128 gray are used as they are.
    #[arg(long, value_name = "camera|FILE")]
    pub preprocess: Option<String>,
}

impl LayoutOptions {
    /// The layout these flags describe, checked.
    pub fn layout(&self) -> Result<DatasetLayout> {
        let columns = match &self.columns {
            Some(text) => text
                .parse::<Columns>()
                .map_err(|m| StageError::Flag(format!("--columns {text}: {m}")))?,
            None => Columns::default(),
        };
        let preprocess = match self.preprocess.as_deref() {
            None => None,
            Some("camera") => Some(PreprocessConfig::default()),
            Some(file) => Some(read_preprocess(Path::new(file))?),
        };
        if let Some(p) = &preprocess {
            p.validate().map_err(|e| {
                StageError::Flag(format!(
                    "--preprocess {}: {e}",
                    self.preprocess.as_deref().unwrap_or_default()
                ))
            })?;
        }
        Ok(DatasetLayout {
            columns,
            preprocess,
        })
    }

    /// Load the dataset folder `dir` with this layout.
    pub fn load(&self, dir: &Path) -> Result<Dataset> {
        Ok(Dataset::load_with(dir, &self.layout()?)?)
    }
}

/// A preprocessing TOML: a `[preprocess]` table (as in a hardware config), or its keys alone.
fn read_preprocess(path: &Path) -> Result<PreprocessConfig> {
    let text = std::fs::read_to_string(path).map_err(|source| StageError::Read {
        path: path.display().to_string(),
        source,
    })?;
    let bad = |m: String| StageError::Flag(format!("--preprocess {}: {m}", path.display()));
    let mut table: toml::Table =
        toml::from_str(&text).map_err(|e| bad(crate::io::toml_message(&e)))?;
    let table = match table.remove("preprocess") {
        Some(toml::Value::Table(t)) => t,
        Some(_) => return Err(bad("`preprocess` must be a table".into())),
        None => table,
    };
    toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| bad(crate::io::toml_message(&e)))
}
