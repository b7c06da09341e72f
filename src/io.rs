//! File and parsing helpers shared by every stage: the one atomic write (an interrupted run
//! never leaves a half-written result behind), one-line TOML and CSV errors, and the median.

use std::io::Write;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// A file operation that failed, naming the file.
#[derive(Debug, Error)]
#[error("{what}: {source}")]
pub struct IoError {
    /// What was being done, with the file: "creating FILE", "renaming TMP to FILE".
    pub what: String,
    #[source]
    /// The I/O error.
    pub source: std::io::Error,
}

impl IoError {
    pub(crate) fn new(verb: &str, path: &Path, source: std::io::Error) -> Self {
        Self {
            what: format!("{verb} {}", path.display()),
            source,
        }
    }
}

/// Write `bytes` to `path` via a temporary file in the same folder (`.NAME.tmp`), synced to
/// disk, then renamed into place. Readers see either the old file or the complete new one,
/// never a prefix. Creates the folder if needed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| IoError::new("creating", dir, e))?;
    let tmp = temp_path(path);
    {
        let mut f = std::fs::File::create(&tmp).map_err(|e| IoError::new("creating", &tmp, e))?;
        f.write_all(bytes)
            .map_err(|e| IoError::new("writing", &tmp, e))?;
        f.sync_all().ok();
    }
    std::fs::rename(&tmp, path).map_err(|source| IoError {
        what: format!("renaming {} to {}", tmp.display(), path.display()),
        source,
    })
}

/// The temporary name [`write_atomic`] uses for `path`: `.NAME.tmp` beside it.
fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp"))
}

/// The 1-based line of `text` where a TOML error starts (`None` when it has no position).
pub(crate) fn toml_line(text: &str, e: &toml::de::Error) -> Option<usize> {
    e.span()
        .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
}

/// A TOML error's message on one line.
pub(crate) fn toml_message(e: &toml::de::Error) -> String {
    e.message().trim().replace('\n', " ")
}

/// A CSV writer into memory with `\n` line ends, quoting a field only where it must (a
/// comma, quote or line break in it).
pub(crate) fn csv_writer() -> csv::Writer<Vec<u8>> {
    csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new())
}

/// A CSV writer's output as bytes (its buffer is a `Vec`, so flushing cannot fail on I/O).
pub(crate) fn csv_bytes(w: csv::Writer<Vec<u8>>) -> Result<Vec<u8>, csv::Error> {
    w.into_inner().map_err(|e| e.into_error().into())
}

/// The median of `v` (sorted in place; the mean of the two middle values for an even count;
/// NaN when empty).
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() -> Result<(), Box<dyn std::error::Error>> {
        let dir = tempfile::tempdir()?;
        let p = dir.path().join("a.json");
        write_atomic(&p, b"one")?;
        write_atomic(&p, b"two")?;
        assert_eq!(std::fs::read(&p)?, b"two");
        assert!(!temp_path(&p).exists());
        Ok(())
    }

    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median(&mut []).is_nan());
    }

    #[test]
    fn toml_errors_name_their_line() {
        let text = "a = 1\nb = = 2\n";
        let e = toml::from_str::<toml::Table>(text).unwrap_err();
        assert_eq!(toml_line(text, &e), Some(2));
        assert!(!toml_message(&e).contains('\n'));
    }
}
