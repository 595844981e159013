//! An exclusive claim on a run directory, so that two processes never train into one: interleaved
//! `metrics.jsonl` lines and a `best.ckpt` of one run beside the `latest.ckpt` of another are worse than a
//! refusal. The claim is a file holding the owner's process id; a claim whose process is gone (a run killed
//! with SIGKILL) is taken over.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::TrainError;
use super::io_error;

/// Name of the claim file in a run directory.
pub const LOCK_FILE: &str = ".monomrn.lock";

/// Holds a run directory until dropped (the claim file is removed then).
#[derive(Debug)]
pub struct RunLock {
    path: PathBuf,
}

impl RunLock {
    /// Claims `dir` (which must exist) for this process.
    ///
    /// # Errors
    /// [`TrainError::Locked`] naming the process that holds it; I/O errors naming the claim file.
    pub fn acquire(dir: &Path) -> Result<Self, TrainError> {
        let path = dir.join(LOCK_FILE);
        // Twice at most: the second attempt follows the removal of a dead process's claim.
        for _ in 0..2 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    // A claim that cannot be written (a full disk) is removed: an empty claim would be left.
                    if let Err(e) =
                        writeln!(f, "{}", std::process::id()).and_then(|()| f.sync_all())
                    {
                        let _ = std::fs::remove_file(&path);
                        return Err(io_error(&path)(e));
                    }
                    return Ok(Self { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let holder = std::fs::read_to_string(&path)
                        .ok()
                        .and_then(|t| t.trim().parse::<u32>().ok());
                    match holder {
                        Some(pid) if process_alive(pid) => {
                            return Err(TrainError::Locked {
                                dir: dir.to_path_buf(),
                                pid,
                            });
                        }
                        // Dead, or a claim cut short before its id was written: take it over.
                        _ => std::fs::remove_file(&path)
                            .or_else(ignore_missing)
                            .map_err(io_error(&path))?,
                    }
                }
                Err(e) => return Err(io_error(&path)(e)),
            }
        }
        Err(TrainError::Locked {
            dir: dir.to_path_buf(),
            pid: 0,
        })
    }
}

impl RunLock {
    /// Removes the temporary files an atomic write leaves behind when its process is killed between
    /// creating and renaming one (`ssc_core::atomic::write_atomic` names them `.tmp*`). Only the holder of the
    /// directory may: no live writer can own them then.
    ///
    /// # Errors
    /// I/O errors of reading the directory or removing a file, naming it.
    pub fn remove_stale_temporaries(&self) -> Result<usize, TrainError> {
        let dir = self.path.parent().unwrap_or(Path::new("."));
        let mut removed = 0;
        for entry in std::fs::read_dir(dir).map_err(io_error(dir))? {
            let path = entry.map_err(io_error(dir))?.path();
            let stale = path
                .file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(".tmp"));
            if stale && path.is_file() {
                std::fs::remove_file(&path).map_err(io_error(&path))?;
                removed += 1;
            }
        }
        Ok(removed)
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

fn ignore_missing(e: std::io::Error) -> std::io::Result<()> {
    if e.kind() == std::io::ErrorKind::NotFound {
        Ok(())
    } else {
        Err(e)
    }
}

/// Whether process `pid` exists (Linux: `/proc/<pid>`; elsewhere every holder counts as alive, so a stale
/// claim must be removed by hand there).
fn process_alive(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        Path::new("/proc").join(pid.to_string()).exists()
    } else {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A live holder is refused by name, a dead one's claim is taken over, and dropping releases.
    #[test]
    fn claims_are_exclusive_and_stale_ones_are_taken_over() {
        let dir = tempfile::tempdir().unwrap();
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        std::fs::write(dir.path().join(LOCK_FILE), format!("{}\n", child.id())).unwrap();
        let e = RunLock::acquire(dir.path()).unwrap_err();
        assert!(
            matches!(e, TrainError::Locked { pid, .. } if pid == child.id()),
            "{e}"
        );
        assert!(e.to_string().contains(&child.id().to_string()), "{e}");
        child.kill().unwrap();
        child.wait().unwrap();
        let lock = RunLock::acquire(dir.path()).unwrap();
        let held = std::fs::read_to_string(dir.path().join(LOCK_FILE)).unwrap();
        assert_eq!(held.trim(), std::process::id().to_string());
        assert!(matches!(
            RunLock::acquire(dir.path()),
            Err(TrainError::Locked { .. })
        ));
        drop(lock);
        assert!(!dir.path().join(LOCK_FILE).exists());
        let lock = RunLock::acquire(dir.path()).unwrap();
        // What a write killed before its rename leaves, and a file that is not one.
        std::fs::write(dir.path().join(".tmpA1b2C3"), b"half a checkpoint").unwrap();
        std::fs::write(dir.path().join("latest.ckpt"), b"kept").unwrap();
        assert_eq!(lock.remove_stale_temporaries().unwrap(), 1);
        assert!(dir.path().join("latest.ckpt").exists());
    }
}
