//! What an output folder holds, so no command writes into a folder of another kind: a
//! dataset, a model, an evaluation, a servo run, an experiment or a reproduce report is
//! known by the files its command writes, and a command refuses a non-empty `--out` that
//! is not its own kind (`evaluate --out` into a servo run folder, `generate --force` into a
//! model). `train` also never overwrites a model ([`TrainTarget`]).
//!
//! Names starting with `.` (the temporary files of [`crate::io::write_atomic`], a lock)
//! do not count: a folder holding only those is empty.

use std::path::{Path, PathBuf};
use thiserror::Error;

/// The kinds of folder the commands write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FolderKind {
    /// `generate`: `images/`, `targets.csv`, `meta.json`.
    Dataset,
    /// `train`: `model.json`, `model.safetensors`, `split.json`, `last.*`, `train_log.csv`.
    Model,
    /// `evaluate`: `offline.json`, `predictions.csv`.
    Evaluation,
    /// `servo`: `trajectory.csv`, `metrics.json`.
    ServoRun,
    /// `experiment`: `summary.csv`, or run folders with a `config.toml`.
    Experiment,
    /// `reproduce`: `summary.json`, `reproduce-config.toml`, or its stage folders (`work/`,
    /// `tune/`, `offline/`, `servo/`).
    Reproduce,
}

impl FolderKind {
    /// The files that mark a folder as this kind (any one is enough).
    fn markers(self) -> &'static [&'static str] {
        match self {
            FolderKind::Dataset => &["meta.json", "targets.csv", "images"],
            FolderKind::Model => &[
                "model.json",
                "model.safetensors",
                "last.safetensors",
                "last.json",
                "split.json",
                "train_log.csv",
            ],
            FolderKind::Evaluation => &["offline.json", "predictions.csv"],
            FolderKind::ServoRun => &["trajectory.csv", "metrics.json"],
            FolderKind::Experiment => &["summary.csv"],
            // An interrupted run has its stage folders before the report files.
            FolderKind::Reproduce => &[
                "summary.json",
                "reproduce-config.toml",
                "work",
                "tune",
                "offline",
                "servo",
            ],
        }
    }

    const ALL: [FolderKind; 6] = [
        FolderKind::Reproduce,
        FolderKind::Experiment,
        FolderKind::Dataset,
        FolderKind::Model,
        FolderKind::Evaluation,
        FolderKind::ServoRun,
    ];

    /// How messages name it.
    pub fn name(self) -> &'static str {
        match self {
            FolderKind::Dataset => "a dataset",
            FolderKind::Model => "a model",
            FolderKind::Evaluation => "an evaluation",
            FolderKind::ServoRun => "a servo run",
            FolderKind::Experiment => "an experiment",
            FolderKind::Reproduce => "a reproduce report",
        }
    }
}

/// An output folder that may not be written.
#[derive(Debug, Error)]
pub enum OutDirError {
    /// A non-empty folder of another kind (or of none).
    #[error("{dir}: not empty, and {holds}, not {want}: use a new or empty folder")]
    OtherKind {
        /// The folder.
        dir: String,
        /// What it holds ("it holds a model (model.json)", "it holds files of no command").
        holds: String,
        /// The kind the command writes.
        want: &'static str,
    },
    /// A model folder `train` would overwrite.
    #[error(
        "{dir}: holds a model ({file}); train never overwrites one: give a new --out, \
         --resume to continue its training, or --force to replace it whole once the new \
         training has finished"
    )]
    ModelExists {
        /// The folder.
        dir: String,
        /// The file that shows it.
        file: String,
    },
    /// `--out` is a file.
    #[error("{dir}: is a file, not a folder")]
    NotAFolder {
        /// The path.
        dir: String,
    },
    /// Reading or replacing the folder failed.
    #[error(transparent)]
    Io(#[from] crate::io::IoError),
}

/// The entries of `dir` that count (not starting with `.`); empty when `dir` does not exist.
fn entries(dir: &Path) -> Result<Vec<String>, OutDirError> {
    match std::fs::read_dir(dir) {
        Ok(rd) => {
            let mut names = Vec::new();
            for e in rd {
                let e = e.map_err(|e| crate::io::IoError::new("reading", dir, e))?;
                let name = e.file_name().to_string_lossy().into_owned();
                if !name.starts_with('.') {
                    names.push(name);
                }
            }
            Ok(names)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(_) if dir.exists() && !dir.is_dir() => Err(OutDirError::NotAFolder {
            dir: dir.display().to_string(),
        }),
        Err(e) => Err(crate::io::IoError::new("reading", dir, e).into()),
    }
}

/// The kind `names` (a folder's entries) show, with the first marker found; `None` when no
/// command's files are there. An experiment is also known by a run folder (a subfolder with
/// a `config.toml`).
fn kind_of(dir: &Path, names: &[String]) -> Option<(FolderKind, String)> {
    for kind in FolderKind::ALL {
        if let Some(m) = kind
            .markers()
            .iter()
            .find(|m| names.iter().any(|n| n == *m))
        {
            return Some((kind, (*m).to_string()));
        }
    }
    names
        .iter()
        .find(|n| dir.join(n).join("config.toml").is_file())
        .map(|n| (FolderKind::Experiment, format!("{n}/config.toml")))
}

/// Whether `dir` is absent or empty (names starting with `.` aside).
pub fn is_empty(dir: &Path) -> Result<bool, OutDirError> {
    Ok(entries(dir)?.is_empty())
}

/// Refuse `dir` unless it is absent, empty, or already a `want` folder. Returns whether it
/// is non-empty (a `want` folder).
pub fn check(dir: &Path, want: FolderKind) -> Result<bool, OutDirError> {
    let names = entries(dir)?;
    if names.is_empty() {
        return Ok(false);
    }
    match kind_of(dir, &names) {
        Some((kind, _)) if kind == want => Ok(true),
        found => Err(OutDirError::OtherKind {
            dir: dir.display().to_string(),
            holds: match found {
                Some((kind, marker)) => format!("it holds {} ({marker})", kind.name()),
                None => format!("it holds files of no command ({})", names[0]),
            },
            want: want.name(),
        }),
    }
}

/// Where `train` writes, so that it never overwrites a model: `--out` itself when it is new,
/// empty, or a training that has not yet saved a model (no `model.json` or
/// `model.safetensors`) or `--resume` continues; with `--force` on an existing model, a
/// fresh folder beside it (`.NAME.training`), which [`TrainTarget::finish`] swaps in
/// whole once training has finished — until then the old model is untouched, and an
/// interrupted or failed training leaves it as it was.
#[derive(Debug)]
pub struct TrainTarget {
    /// The folder the user named.
    pub out: PathBuf,
    /// The folder to train into (`out`, or the fresh one beside it).
    pub dir: PathBuf,
}

impl TrainTarget {
    /// Decide where `train --out OUT` writes (see the type's docs).
    pub fn new(out: &Path, resume: bool, force: bool) -> Result<Self, OutDirError> {
        let keep = Self {
            out: out.to_path_buf(),
            dir: out.to_path_buf(),
        };
        if !check(out, FolderKind::Model)? {
            return Ok(keep);
        }
        let saved = ["model.json", "model.safetensors"]
            .into_iter()
            .find(|f| out.join(f).exists());
        match saved {
            None => Ok(keep),
            Some(_) if resume => Ok(keep),
            Some(_) if force => {
                let name = out
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "model".into());
                let dir = out.with_file_name(format!(".{name}.training"));
                if dir.exists() {
                    std::fs::remove_dir_all(&dir)
                        .map_err(|e| crate::io::IoError::new("clearing", &dir, e))?;
                }
                Ok(Self {
                    out: out.to_path_buf(),
                    dir,
                })
            }
            Some(file) => Err(OutDirError::ModelExists {
                dir: out.display().to_string(),
                file: file.into(),
            }),
        }
    }

    /// Put the finished model in place: with `--force`, the old folder is renamed aside, the
    /// new one renamed in, and the old one removed (each rename atomic; should the second
    /// fail, the old folder is renamed back).
    pub fn finish(&self) -> Result<(), OutDirError> {
        if self.dir == self.out {
            return Ok(());
        }
        // A signal's exit waits until both renames are done.
        crate::interrupt::critical(|| self.swap())
    }

    fn swap(&self) -> Result<(), OutDirError> {
        let old = self.dir.with_extension("replaced");
        let io = |what: String, source| crate::io::IoError {
            what,
            path: self.out.clone(),
            source,
        };
        if old.exists() {
            std::fs::remove_dir_all(&old)
                .map_err(|e| crate::io::IoError::new("clearing", &old, e))?;
        }
        std::fs::rename(&self.out, &old).map_err(|e| {
            io(
                format!("renaming {} to {}", self.out.display(), old.display()),
                e,
            )
        })?;
        if let Err(e) = std::fs::rename(&self.dir, &self.out) {
            let _ = std::fs::rename(&old, &self.out);
            return Err(io(
                format!("renaming {} to {}", self.dir.display(), self.out.display()),
                e,
            )
            .into());
        }
        std::fs::remove_dir_all(&old).map_err(|e| crate::io::IoError::new("removing", &old, e))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folders_are_known_by_their_files() -> Result<(), Box<dyn std::error::Error>> {
        let t = tempfile::tempdir()?;
        let d = t.path().join("run");
        assert!(!check(&d, FolderKind::Evaluation)?, "absent is fine");
        std::fs::create_dir(&d)?;
        std::fs::write(d.join(".offline.json.tmp"), b"")?;
        assert!(!check(&d, FolderKind::Model)?, "dot files do not count");
        std::fs::write(d.join("trajectory.csv"), b"step\n")?;
        assert!(check(&d, FolderKind::ServoRun)?);
        let e = check(&d, FolderKind::Evaluation).unwrap_err().to_string();
        assert!(
            e.contains("a servo run (trajectory.csv)") && e.contains("an evaluation"),
            "{e}"
        );
        std::fs::write(t.path().join("notes.txt"), b"")?;
        let e = check(t.path(), FolderKind::Dataset)
            .unwrap_err()
            .to_string();
        assert!(e.contains("files of no command"), "{e}");
        Ok(())
    }
}
