//! A lock on a dataset folder while `generate` writes it: `DIR/.generate.lock` holds the
//! writer's process id. A second writer is refused while that process lives; a lock left by
//! a process that is gone (killed mid-run) is stale and taken over. The lock file is created
//! with its content in one step (a hard link of a written temporary), so no reader ever sees
//! it empty. Whether a process lives is read from `/proc` (Linux); elsewhere a lock is
//! always taken as held, and the message says which file to delete.

use crate::SimError;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The lock's file name in the output folder.
pub const LOCK_FILE: &str = ".generate.lock";

/// A held lock; dropping it removes the file.
#[derive(Debug)]
pub(crate) struct OutputLock {
    path: PathBuf,
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

fn alive(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        Path::new(&format!("/proc/{pid}")).exists()
    } else {
        true
    }
}

/// Take the lock on `dir` (created if missing).
pub(crate) fn acquire(dir: &Path) -> Result<OutputLock, SimError> {
    std::fs::create_dir_all(dir).map_err(|e| SimError::io(dir, e))?;
    let path = dir.join(LOCK_FILE);
    let me = std::process::id();
    let tmp = dir.join(format!("{LOCK_FILE}.{me}"));
    {
        let mut f = std::fs::File::create(&tmp).map_err(|e| SimError::io(&tmp, e))?;
        writeln!(f, "{me}").map_err(|e| SimError::io(&tmp, e))?;
    }
    let result = (|| {
        for _ in 0..3 {
            match std::fs::hard_link(&tmp, &path) {
                Ok(()) => return Ok(OutputLock { path: path.clone() }),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let holder = std::fs::read_to_string(&path)
                        .ok()
                        .and_then(|t| t.trim().parse::<u32>().ok());
                    match holder {
                        Some(pid) if pid != me && alive(pid) => {
                            return Err(SimError::Locked {
                                path: path.display().to_string(),
                                pid,
                            })
                        }
                        // Gone (or unreadable, or ours from an earlier call): stale.
                        _ => match std::fs::remove_file(&path) {
                            Ok(()) => {}
                            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                            Err(e) => return Err(SimError::io(&path, e)),
                        },
                    }
                }
                Err(e) => return Err(SimError::io(&path, e)),
            }
        }
        Err(SimError::Locked {
            path: path.display().to_string(),
            pid: 0,
        })
    })();
    let _ = std::fs::remove_file(&tmp);
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_is_locked_while_held_and_a_stale_lock_is_taken_over() {
        let tmp = tempfile::tempdir().unwrap();
        let lock = acquire(tmp.path()).unwrap();
        let path = tmp.path().join(LOCK_FILE);
        assert_eq!(
            std::fs::read_to_string(&path).unwrap().trim(),
            std::process::id().to_string()
        );
        drop(lock);
        assert!(!path.exists());
        // Held by a live process (pid 1 always lives): refused, naming it.
        std::fs::write(&path, "1\n").unwrap();
        if cfg!(target_os = "linux") {
            let e = acquire(tmp.path()).unwrap_err().to_string();
            assert!(e.contains("process 1") && e.contains(LOCK_FILE), "{e}");
            // A process that is gone: the lock is stale and taken over.
            std::fs::write(&path, format!("{}\n", u32::MAX - 1)).unwrap();
            let lock = acquire(tmp.path()).unwrap();
            drop(lock);
        }
        // Only the lock was ever there: no temporaries left.
        let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
        assert!(left.len() <= 1, "{left:?}");
    }
}
