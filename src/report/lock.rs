//! Run-directory locks: one writer per directory. The lock is a file created atomically
//! (`create_new`) holding the holder's pid, removed when the holder drops it; a lock whose
//! process is gone (a kill -9) is stale and taken over.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// File name of the lock inside a locked directory.
pub const LOCK_FILE: &str = ".paramix.lock";

/// A held lock on a directory; released (its file removed) on drop.
#[derive(Debug)]
pub struct DirLock {
    path: PathBuf,
    pid: u32,
}

/// Whether process `pid` exists (Linux: `/proc/PID`; elsewhere assumed alive, so a lock is
/// never taken from a running process).
fn alive(pid: u32) -> bool {
    if Path::new("/proc/self").exists() {
        Path::new(&format!("/proc/{pid}")).exists()
    } else {
        true
    }
}

impl DirLock {
    /// Locks the existing directory `dir` for this process, or names the process holding it.
    pub fn acquire(dir: &Path) -> Result<Self> {
        let path = dir.join(LOCK_FILE);
        let pid = std::process::id();
        // Two tries: the second after taking over a stale lock.
        for _ in 0..2 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    f.write_all(format!("{pid}\n").as_bytes())
                        .and_then(|_| f.sync_all())
                        .map_err(|e| Error::io(path.display(), e))?;
                    return Ok(Self { path, pid });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let holder = read_pid(&path);
                    match holder {
                        // This process's own lock is held too (another run in this process).
                        Some(h) if h == pid || alive(h) => {
                            return Err(Error::Locked {
                                dir: dir.display().to_string(),
                                pid: h,
                                lock: path.display().to_string(),
                            })
                        }
                        _ => take_over_stale(&path, holder)?,
                    }
                }
                Err(e) => return Err(Error::io(path.display(), e)),
            }
        }
        Err(Error::Locked {
            dir: dir.display().to_string(),
            pid: read_pid(&path).unwrap_or(0),
            lock: path.display().to_string(),
        })
    }
}

/// The pid a lock file holds (None while it is being written or when it is not a pid).
fn read_pid(path: &Path) -> Option<u32> {
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

/// Removes the stale lock at `path` (held by `holder`, a dead process or unreadable): moved
/// aside atomically so that two processes taking it over at once do not remove each other's
/// new lock; a lock that turns out not to be the stale one is put back (without replacing one
/// created meanwhile).
fn take_over_stale(path: &Path, holder: Option<u32>) -> Result<()> {
    let aside = path.with_extension(format!("stale.{}", std::process::id()));
    match std::fs::rename(path, &aside) {
        Ok(()) => {}
        // Someone else took it over first: try again to create ours.
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(Error::io(path.display(), e)),
    }
    if holder.is_some() && read_pid(&aside) != holder {
        // A fresh lock replaced the stale one between our read and the move: restore it.
        let _ = std::fs::hard_link(&aside, path);
    }
    let _ = std::fs::remove_file(&aside);
    Ok(())
}

impl Drop for DirLock {
    fn drop(&mut self) {
        if read_pid(&self.path) == Some(self.pid) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pid of a process that has exited.
    fn dead_pid() -> u32 {
        let mut c = std::process::Command::new("true").spawn().unwrap();
        let pid = c.id();
        c.wait().unwrap();
        pid
    }

    fn tempdir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("paramix-lock-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_held_lock_refuses_a_second_writer_naming_the_pid_and_is_removed_on_drop() {
        let dir = tempdir("held");
        let lock = DirLock::acquire(&dir).unwrap();
        assert_eq!(read_pid(&dir.join(LOCK_FILE)), Some(std::process::id()));
        let e = DirLock::acquire(&dir).unwrap_err();
        assert!(matches!(e, Error::Locked { .. }), "{e}");
        assert!(
            e.to_string().contains(&std::process::id().to_string()),
            "{e}"
        );
        drop(lock);
        assert!(!dir.join(LOCK_FILE).exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_stale_or_unreadable_lock_is_taken_over() {
        let dir = tempdir("stale");
        for stale in [format!("{}\n", dead_pid()), "garbage".to_string()] {
            std::fs::write(dir.join(LOCK_FILE), stale).unwrap();
            let lock = DirLock::acquire(&dir).unwrap();
            assert_eq!(read_pid(&dir.join(LOCK_FILE)), Some(std::process::id()));
            drop(lock);
        }
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert!(left.is_empty(), "{left:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
