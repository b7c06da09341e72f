//! The default model: the folder `reproduce` writes to `results/model/` (the servo model of
//! the committed results), used by `servo`, `predict`, `evaluate`, `tune` and `bench estimator`
//! when no `--model` is given.
//!
//! The folder is found at run time, not embedded in the binary: it is
//! `$TACTILE_BENCH_MODEL` when that variable is set, else `results/model` of the source tree
//! the binary was built from (`CARGO_MANIFEST_DIR`, fixed at compile time). So a rerun of
//! `reproduce` updates the default without a rebuild, and a binary copied to another machine
//! points `TACTILE_BENCH_MODEL` at the folder it should use.

use std::path::{Path, PathBuf};
use thiserror::Error;

/// Environment variable that overrides the default model folder.
pub const ENV: &str = "TACTILE_BENCH_MODEL";

/// No `--model` was given and the default model folder is not there.
#[derive(Debug, Error)]
#[error(
    "no --model given and the default model folder {path} has no model.json \
     (pass --model DIR, set {ENV}, or run `tactile-bench reproduce` to write results/model)"
)]
pub struct DefaultModelMissing {
    /// The folder looked in.
    pub path: String,
}

/// The default model folder (it may not exist; see [`resolve`]).
pub fn dir() -> PathBuf {
    match std::env::var_os(ENV) {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("results")
            .join("model"),
    }
}

/// `given`, or else the default folder when it holds a `model.json`.
pub fn resolve(given: Option<&Path>) -> Result<PathBuf, DefaultModelMissing> {
    if let Some(p) = given {
        return Ok(p.to_path_buf());
    }
    let d = dir();
    if d.join("model.json").is_file() {
        Ok(d)
    } else {
        Err(DefaultModelMissing {
            path: d.display().to_string(),
        })
    }
}

/// Whether `path` is the default folder (so that a missing folder can be reported as such).
pub fn is_default(path: &Path) -> bool {
    path == dir()
}
