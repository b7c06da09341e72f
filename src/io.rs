//! File and parsing helpers shared by every stage: the one atomic write (an interrupted run
//! never leaves a half-written result behind), one-line TOML and CSV errors, and the median.

use std::path::Path;

/// A file operation that failed, naming the file (the shared crate's error).
pub use atomic_file::WriteError as IoError;

/// Write `bytes` to `path` through the bench's one atomic write ([`atomic_file`]): a
/// temporary beside it (`.NAME.tmp`), synced to disk, then renamed into place. Readers see
/// either the old file or the complete new one, never a prefix. Creates the folder if needed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    atomic_file::write(path, bytes, atomic_file::Durability::Synced)
}

/// The 1-based line of `text` where a TOML error starts (`None` when it has no position).
pub(crate) fn toml_line(text: &str, e: &toml::de::Error) -> Option<usize> {
    e.span()
        .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
}

/// Where the error deserialising `table` into `T` lies, for a table that has no positions
/// of its own (one built from a file and command-line overrides, or one run of a sweep):
/// the dotted key path (`servo.pi.kp_x`) and, when `text` (the file it came from) has that
/// key, its 1-based line there. `None` when `table` deserialises or the key cannot be
/// found. The table is written out as TOML and read back, so the reader's error position
/// names the key.
pub(crate) fn locate_table_error<T: serde::de::DeserializeOwned>(
    table: &toml::Table,
    text: Option<&str>,
) -> Option<(String, Option<usize>)> {
    let regen = toml::to_string(table).ok()?;
    let e = toml::from_str::<T>(&regen).err()?;
    let at = e.span()?.start.min(regen.len());
    let line_idx = regen[..at].matches('\n').count();
    let header_of = |l: &str| {
        let l = l.trim();
        l.starts_with('[')
            .then(|| l.trim_matches(|c| c == '[' || c == ']').trim().to_string())
    };
    let key_of = |l: &str| {
        let l = l.split('#').next().unwrap_or("");
        l.split_once('=')
            .map(|(k, _)| k.trim().trim_matches('"').to_string())
            .filter(|k| !k.is_empty() && !k.starts_with('['))
    };
    let join = |h: &str, k: &str| {
        if h.is_empty() {
            k.to_string()
        } else {
            format!("{h}.{k}")
        }
    };
    let mut header = String::new();
    let mut path = None;
    for (i, l) in regen.lines().enumerate().take(line_idx + 1) {
        if let Some(h) = header_of(l) {
            header = h;
            path = (i == line_idx).then(|| header.clone());
        } else if i == line_idx {
            path = Some(key_of(l).map_or_else(|| header.clone(), |k| join(&header, &k)));
        }
    }
    let path = path.filter(|p| !p.is_empty())?;
    // The line in the original file: the key itself, else the inline table holding it.
    let line = text.and_then(|text| {
        let mut header = String::new();
        let mut prefix_line = None;
        for (i, l) in text.lines().enumerate() {
            if let Some(h) = header_of(l) {
                header = h;
                if header == path {
                    return Some(i + 1);
                }
                continue;
            }
            if let Some(k) = key_of(l) {
                let full = join(&header, &k);
                if full == path {
                    return Some(i + 1);
                }
                if path.starts_with(&format!("{full}.")) && prefix_line.is_none() {
                    prefix_line = Some(i + 1);
                }
            }
        }
        prefix_line
    });
    Some((path, line))
}

/// A TOML error's message on one line.
pub(crate) fn toml_message(e: &toml::de::Error) -> String {
    e.message().trim().replace('\n', " ")
}

/// A CSV writer into memory with `\n` line ends, quoting a field only where it must (a
/// comma, quote or line break in it).
pub(crate) fn csv_writer() -> csv::Writer<Vec<u8>> {
    csv_writer_to(Vec::new())
}

/// [`csv_writer`] into `out`.
pub(crate) fn csv_writer_to<W: std::io::Write>(out: W) -> csv::Writer<W> {
    csv::WriterBuilder::new()
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(out)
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
