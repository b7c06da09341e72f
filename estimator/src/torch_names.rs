//! Loading weights written by PyTorch (`python/tactile_net.py`, or any `state_dict` saved
//! with `safetensors.torch.save_file`).
//!
//! A model folder's `model.safetensors` may use this crate's names (`net.rs`) or PyTorch's
//! torchvision-style names; [`canonical_name`] maps the latter:
//!
//! | PyTorch | here |
//! |---|---|
//! | `conv1.*`, `bn1.*` (top level) | `stem.conv.*`, `stem.bn.*` |
//! | `layer{i}.{j}.…` (j from 0) | `stage{i}.block{j+1}.…` |
//! | `….downsample.0.*`, `….downsample.1.*` | `….downsample.conv.*`, `….downsample.bn.*` |
//! | `fc1.*`, `fc2.*`, `fc2_logvar.*` | unchanged |
//!
//! A leading `module.` (`nn.DataParallel`) is stripped, the batch-norm counters
//! `*.num_batches_tracked` are dropped, and float tensors of other precisions are converted
//! to f32. Batch-norm running statistics (`running_mean`, `running_var`) keep their names.

use crate::error::{EstimatorError, Result};
use candle_core::{DType, Tensor};
use std::collections::HashMap;
use std::path::Path;

/// This crate's name for a PyTorch parameter name (unchanged when it is one already).
pub fn canonical_name(name: &str) -> String {
    let name = name.strip_prefix("module.").unwrap_or(name);
    if let Some(rest) = name.strip_prefix("conv1.") {
        return format!("stem.conv.{rest}");
    }
    if let Some(rest) = name.strip_prefix("bn1.") {
        return format!("stem.bn.{rest}");
    }
    if let Some(rest) = name.strip_prefix("layer") {
        let mut parts = rest.splitn(3, '.');
        if let (Some(stage), Some(block), Some(tail)) = (parts.next(), parts.next(), parts.next()) {
            if let (Ok(s), Ok(b)) = (stage.parse::<usize>(), block.parse::<usize>()) {
                let tail = tail
                    .replacen("downsample.0.", "downsample.conv.", 1)
                    .replacen("downsample.1.", "downsample.bn.", 1);
                return format!("stage{s}.block{}.{tail}", b + 1);
            }
        }
    }
    name.to_string()
}

/// A tensor of the loaded file: its name there and its value under this crate's name.
#[derive(Debug, Clone)]
pub struct Mapped {
    /// Canonical name → (name in the file, tensor as f32).
    pub tensors: HashMap<String, (String, Tensor)>,
}

/// Map a loaded safetensors file (either naming) to this crate's names; two file names that
/// map to one tensor are an error naming both.
pub fn map_names(raw: HashMap<String, Tensor>, path: &Path) -> Result<Mapped> {
    let mut tensors: HashMap<String, (String, Tensor)> = HashMap::new();
    let mut names: Vec<String> = raw.keys().cloned().collect();
    names.sort();
    for file_name in names {
        if file_name.ends_with("num_batches_tracked") {
            continue;
        }
        let t = &raw[&file_name];
        let t = match t.dtype() {
            DType::F32 => t.clone(),
            DType::F16 | DType::BF16 | DType::F64 => t.to_dtype(DType::F32)?,
            other => {
                return Err(EstimatorError::Checkpoint {
                    path: path.to_path_buf(),
                    message: format!("tensor '{file_name}' has dtype {other:?}, expected a float"),
                })
            }
        };
        let canon = canonical_name(&file_name);
        if let Some((first, _)) = tensors.get(&canon) {
            return Err(EstimatorError::Checkpoint {
                path: path.to_path_buf(),
                message: format!("tensors '{first}' and '{file_name}' are both '{canon}'"),
            });
        }
        tensors.insert(canon, (file_name, t));
    }
    Ok(Mapped { tensors })
}

impl Mapped {
    /// How a tensor is named in errors: `'file name'`, plus ` (= 'ours')` when they differ.
    pub fn describe(&self, canon: &str) -> String {
        match self.tensors.get(canon) {
            Some((f, _)) if f != canon => format!("'{f}' (= '{canon}')"),
            _ => format!("'{canon}'"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::canonical_name as c;

    #[test]
    fn torchvision_names_map_to_ours() {
        assert_eq!(c("conv1.weight"), "stem.conv.weight");
        assert_eq!(c("bn1.running_var"), "stem.bn.running_var");
        assert_eq!(c("module.bn1.bias"), "stem.bn.bias");
        assert_eq!(c("layer1.0.conv1.weight"), "stage1.block1.conv1.weight");
        assert_eq!(
            c("layer4.1.bn2.running_mean"),
            "stage4.block2.bn2.running_mean"
        );
        assert_eq!(
            c("layer2.0.downsample.0.weight"),
            "stage2.block1.downsample.conv.weight"
        );
        assert_eq!(
            c("layer3.0.downsample.1.running_var"),
            "stage3.block1.downsample.bn.running_var"
        );
        for ours in [
            "stem.conv.weight",
            "stage1.block2.bn1.weight",
            "stage2.block1.downsample.bn.bias",
            "fc1.weight",
            "fc2.bias",
            "fc2_logvar.weight",
        ] {
            assert_eq!(c(ours), ours);
        }
    }
}
