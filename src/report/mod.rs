//! Results on disk: atomic writes (temp file + rename, so a crash never leaves half a file),
//! CSV tables, JSON, and figures (`plot`).

pub mod lock;
pub mod plot;

use std::io::Write;
use std::path::Path;

use crate::error::{Error, Result};

/// Writes `bytes` to `path` atomically: a sibling temp file, fsync, then rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir.display(), e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    // Errors name the target; the temp file is removed on failure.
    let written = std::fs::File::create(&tmp)
        .and_then(|mut f| f.write_all(bytes).and_then(|_| f.sync_all()))
        .and_then(|_| std::fs::rename(&tmp, path));
    written.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path.display(), e)
    })
}

/// Checks, before any work, that results can be written into `dir`, so that a run is not
/// thrown away at its end for want of a writable output directory: `dir`, or its nearest
/// existing ancestor where it is still to be created, must be a directory that takes a probe
/// file (written and removed; nothing is left behind).
pub fn check_output_dir(dir: &Path) -> Result<()> {
    let fail = |at: &Path, msg: String| Error::Write {
        path: dir.display().to_string(),
        msg: if at == dir {
            msg
        } else {
            format!("{msg} (at {}, where it would be created)", at.display())
        },
    };
    let mut at = dir;
    loop {
        match std::fs::metadata(if at.as_os_str().is_empty() {
            Path::new(".")
        } else {
            at
        }) {
            Ok(m) if m.is_dir() => break,
            Ok(_) => return Err(fail(at, "not a directory".into())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => match at.parent() {
                Some(p) => at = p,
                None => return Err(fail(at, e.to_string())),
            },
            Err(e) if e.kind() == std::io::ErrorKind::NotADirectory => {
                return Err(fail(at, "a part of the path is not a directory".into()))
            }
            Err(e) => return Err(fail(at, e.to_string())),
        }
    }
    let base = if at.as_os_str().is_empty() {
        Path::new(".")
    } else {
        at
    };
    let probe = base.join(format!(".paramix-probe-{}", std::process::id()));
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
        .map_err(|e| fail(at, format!("not writable: {e}")))?;
    std::fs::remove_file(&probe).map_err(|e| fail(at, e.to_string()))
}

/// [`check_output_dir`] for the directory of the file `path` (which must name a file).
pub fn check_output_file(path: &Path) -> Result<()> {
    if path.is_dir() || path.file_name().is_none() {
        return Err(Error::Write {
            path: path.display().to_string(),
            msg: "is a directory; give a file name".into(),
        });
    }
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    check_output_dir(dir).map_err(|e| match e {
        Error::Write { msg, .. } => Error::Write {
            path: path.display().to_string(),
            msg: format!("its directory {}: {msg}", dir.display()),
        },
        other => other,
    })
}

/// Reads a JSON file written by [`write_json`].
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path.display(), e))?;
    serde_json::from_str(&text)
        .map_err(|e| Error::config("json", format!("cannot read {}: {e}", path.display())))
}

/// Writes `value` as pretty JSON, atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| Error::io(path.display(), std::io::Error::other(e)))?;
    write_atomic(path, text.as_bytes())
}

/// The temp path beside `path` that an atomic write goes through.
pub fn temp_path(path: &Path) -> std::path::PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp{}.{ext}", std::process::id()))
}

/// A CSV table built in memory and written atomically.
pub struct Csv {
    w: csv::Writer<Vec<u8>>,
}

impl Csv {
    pub fn new(header: &[&str]) -> Result<Self> {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.write_record(header).map_err(|e| Error::Write {
            path: "CSV table (header)".into(),
            msg: e.to_string(),
        })?;
        Ok(Self { w })
    }

    pub fn row<I: IntoIterator<Item = String>>(&mut self, fields: I) -> Result<()> {
        self.w
            .write_record(fields.into_iter().collect::<Vec<_>>())
            .map_err(|e| Error::Write {
                path: "CSV table (row)".into(),
                msg: e.to_string(),
            })
    }

    /// The table's bytes, as [`Csv::save`] writes them.
    pub fn into_bytes(self) -> Result<Vec<u8>> {
        self.w.into_inner().map_err(|e| Error::Write {
            path: "CSV table".into(),
            msg: e.to_string(),
        })
    }

    pub fn save(self, path: &Path) -> Result<()> {
        let bytes = self.w.into_inner().map_err(|e| Error::Write {
            path: path.display().to_string(),
            msg: e.to_string(),
        })?;
        write_atomic(path, &bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sub/out.csv");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(p.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
    }

    #[test]
    fn a_failed_atomic_write_names_the_target_once_and_removes_its_temp() {
        let dir = tempfile::tempdir().unwrap();
        // The target is a non-empty directory: the rename into place fails.
        let p = dir.path().join("taken");
        std::fs::create_dir_all(p.join("inside")).unwrap();
        let e = write_atomic(&p, b"x").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains(&p.display().to_string()), "{msg}");
        assert!(!msg.contains(".taken.tmp"), "names the temp file: {msg}");
        assert!(
            std::error::Error::source(&e).is_none(),
            "OS text would repeat: {msg}"
        );
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "temp left: {names:?}");
    }

    #[test]
    fn output_dirs_are_checked_without_leaving_anything() {
        let dir = tempfile::tempdir().unwrap();
        check_output_dir(&dir.path().join("a/b/c")).unwrap();
        assert!(!dir.path().join("a").exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        let file = dir.path().join("f");
        std::fs::write(&file, b"").unwrap();
        let e = check_output_dir(&file.join("x")).unwrap_err().to_string();
        assert!(e.contains("not a directory"), "{e}");
        let e = check_output_dir(Path::new("/proc/paramix-out"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("/proc/paramix-out") && e.contains("not writable"),
            "{e}"
        );
    }
}
