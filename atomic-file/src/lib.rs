//! The one way every crate of the bench writes a file: into a temporary beside it
//! (`.NAME.tmp`, in the same folder so the rename stays on one file system), then renamed
//! over the target. A reader (or a resumed run) sees either the old file or the complete
//! new one, never a prefix; a failed write removes its temporary and leaves the target as
//! it was.
//!
//! Two kinds of file, one choice each:
//! - [`Durability::Synced`] (results, models, configs, plots): the temporary is synced to
//!   disk before the rename, so a power cut cannot leave an empty file under the final name.
//! - [`Durability::Unsynced`] (a dataset's thousands of images): no fsync per file; a crash
//!   can lose the most recent files, never leave a partial one under its final name (a
//!   resumed run finds and redoes them).
//!
//! [`write()`] writes bytes; [`write_with`] hands a writer its temporary's path (for a
//! library that only writes to a path, such as a plot backend or a tensor format) and then
//! does the same sync and rename. Streamed files (a trajectory written row by row) are not
//! written here: they stay streamed, whole rows at a time.

use std::path::{Path, PathBuf};
use thiserror::Error;

/// A file operation that failed, naming the file.
#[derive(Debug, Error)]
#[error("{what}: {source}")]
pub struct WriteError {
    /// What was being done, with the file: "creating FILE", "renaming TMP to FILE".
    pub what: String,
    /// The file (or folder) the failed operation was on.
    pub path: PathBuf,
    /// The I/O error.
    #[source]
    pub source: std::io::Error,
}

impl WriteError {
    /// `verb` ("creating", "writing") done on `path` failed with `source`.
    pub fn new(verb: &str, path: &Path, source: std::io::Error) -> Self {
        Self {
            what: format!("{verb} {}", path.display()),
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Whether the temporary is synced to disk before it is renamed into place.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Durability {
    /// fsync, then rename: the file survives a power cut once the call returns.
    Synced,
    /// Rename only: never a partial file under the final name, but a crash may lose it.
    Unsynced,
}

/// Write `bytes` to `path` atomically (see the crate docs); creates the folder if needed.
pub fn write(path: &Path, bytes: &[u8], durability: Durability) -> Result<(), WriteError> {
    let pending = Pending::begin(path, durability)?;
    std::fs::write(pending.temp(), bytes)
        .map_err(|e| WriteError::new("writing", pending.temp(), e))?;
    pending.commit()
}

/// Let `fill` write the file at the temporary path it is given (`fill` may create,
/// truncate or replace it; the temporary keeps the target's extension, `.STEM.tmp.EXT`, for
/// a writer that picks its format from the name), then sync it (for [`Durability::Synced`]) and rename it to
/// `path`. An error from `fill` is returned as is, after its temporary is removed; an error
/// of the sync or the rename is converted with `From<WriteError>`. Creates the folder if
/// needed; refuses a `path` that is a folder.
pub fn write_with<E: From<WriteError>>(
    path: &Path,
    durability: Durability,
    fill: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    let mut pending = Pending::begin(path, durability)?;
    pending.temp = temp_path_keeping_extension(path);
    fill(pending.temp())?;
    pending.commit().map_err(E::from)
}

/// A file being written under its temporary name, for a writer that fills it over time
/// (a recording streamed during a lap): [`Pending::commit`] syncs and renames it into place;
/// dropping it uncommitted removes the temporary and leaves the target as it was.
#[derive(Debug)]
pub struct Pending {
    temp: PathBuf,
    path: PathBuf,
    durability: Durability,
    committed: bool,
}

impl Pending {
    /// Make `path`'s folder and refuse a `path` that is a folder; nothing is written yet.
    pub fn begin(path: &Path, durability: Durability) -> Result<Self, WriteError> {
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir).map_err(|e| WriteError::new("creating", dir, e))?;
        if path.is_dir() {
            return Err(WriteError::new(
                "writing",
                path,
                std::io::Error::new(
                    std::io::ErrorKind::IsADirectory,
                    "is a folder; give a file name",
                ),
            ));
        }
        Ok(Self {
            temp: temp_path(path),
            path: path.to_path_buf(),
            durability,
            committed: false,
        })
    }

    /// The temporary path to write (`.NAME.tmp` beside the target).
    pub fn temp(&self) -> &Path {
        &self.temp
    }

    /// The target path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Sync the temporary (for [`Durability::Synced`]) and rename it over the target.
    pub fn commit(mut self) -> Result<(), WriteError> {
        if self.durability == Durability::Synced {
            // Best effort: a file system without fsync (some network mounts) still gets
            // the rename.
            if let Ok(f) = std::fs::File::open(&self.temp) {
                f.sync_all().ok();
            }
        }
        std::fs::rename(&self.temp, &self.path).map_err(|source| WriteError {
            what: format!(
                "renaming {} to {}",
                self.temp.display(),
                self.path.display()
            ),
            path: self.path.clone(),
            source,
        })?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        if !self.committed {
            // Leave nothing behind: the target is untouched, the temporary goes.
            let _ = std::fs::remove_file(&self.temp);
        }
    }
}

/// The temporary name [`write()`] uses for `path`: `.NAME.tmp` beside it.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp"))
}

/// The temporary name [`write_with`] uses for `path`: `.STEM.tmp.EXT` beside it (`.NAME.tmp`
/// when it has no extension).
pub fn temp_path_keeping_extension(path: &Path) -> PathBuf {
    match (path.file_stem(), path.extension()) {
        (Some(stem), Some(ext)) => path.with_file_name(format!(
            ".{}.tmp.{}",
            stem.to_string_lossy(),
            ext.to_string_lossy()
        )),
        _ => temp_path(path),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type TestResult = Result<(), Box<dyn std::error::Error>>;

    #[test]
    fn writing_replaces_the_file_and_leaves_no_temporary() -> TestResult {
        let t = tempfile::tempdir()?;
        let p = t.path().join("sub/out.json");
        write(&p, b"first", Durability::Synced)?;
        write(&p, b"second", Durability::Unsynced)?;
        assert_eq!(std::fs::read(&p)?, b"second");
        assert!(!temp_path(&p).exists());
        Ok(())
    }

    #[test]
    fn writing_over_a_folder_fails_and_leaves_no_temporary() -> TestResult {
        let t = tempfile::tempdir()?;
        let e = write(t.path(), b"x", Durability::Synced).unwrap_err();
        assert!(e.to_string().contains("is a folder"), "{e}");
        let names: Vec<_> = std::fs::read_dir(t.path())?.collect();
        assert!(names.is_empty(), "{names:?}");
        Ok(())
    }

    /// A writer that fails half-way leaves the old file whole and no temporary.
    #[test]
    fn a_failed_writer_keeps_the_old_file() -> TestResult {
        let t = tempfile::tempdir()?;
        let p = t.path().join("plot.png");
        write(&p, b"old", Durability::Synced)?;
        let r: Result<(), WriteError> = write_with(&p, Durability::Synced, |tmp| {
            std::fs::write(tmp, b"half")?;
            Err(WriteError::new(
                "drawing",
                tmp,
                std::io::Error::other("font missing"),
            ))
        });
        assert!(r.unwrap_err().to_string().contains("font missing"));
        assert_eq!(std::fs::read(&p)?, b"old");
        assert!(!temp_path_keeping_extension(&p).exists());
        assert_eq!(
            temp_path_keeping_extension(&p).file_name(),
            Some(std::ffi::OsStr::new(".plot.tmp.png"))
        );
        Ok(())
    }

    impl From<std::io::Error> for WriteError {
        fn from(source: std::io::Error) -> Self {
            WriteError::new("test", Path::new(""), source)
        }
    }
}
