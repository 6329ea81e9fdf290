//! Atomic file writes: a reader sees the old file or the whole new one, never a part.
//!
//! The bytes go to a temporary name in the same folder (so the rename stays on one file
//! system), are flushed and fsynced, and the file is renamed over the target; the folder
//! is fsynced too so that the rename itself survives a crash.

use crate::IoError;
use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Writes to `path` atomically through a buffered writer given to `write`.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), IoError> {
    write_temporary(path, write)?.publish()
}

/// A file written whole under a temporary name beside its target, not yet in place:
/// `publish` puts it there. Dropped unpublished, it is removed.
#[derive(Debug)]
pub struct Temporary {
    file: Option<File>,
    tmp: PathBuf,
    path: PathBuf,
}

/// Writes the file that `write` makes to a temporary beside `path`; see `Temporary`.
pub fn write_temporary(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<Temporary, IoError> {
    let tmp = temp_name(path);
    let file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        // Named by the target: the temporary is an implementation detail.
        .map_err(|e| IoError::new("write", path, e))?;
    // From here on, a failure removes the temporary.
    let mut t = Temporary {
        file: None,
        tmp,
        path: path.to_owned(),
    };
    let mut w = BufWriter::with_capacity(1 << 20, file);
    write(&mut w).map_err(|e| IoError::new("write", path, e))?;
    let file = w
        .into_inner()
        .map_err(|e| IoError::new("write", path, e.into_error()))?;
    t.file = Some(file);
    Ok(t)
}

impl Temporary {
    /// Flushes the file to disk and renames it over its target, then makes the rename
    /// durable too.
    pub fn publish(mut self) -> Result<(), IoError> {
        let path = std::mem::take(&mut self.path);
        if let Some(file) = self.file.take() {
            file.sync_all()
                .map_err(|e| IoError::new("flush to disk", &path, e))?;
        }
        fs::rename(&self.tmp, &path).map_err(|e| IoError::new("rename into place", &path, e))?;
        self.tmp = PathBuf::new();
        sync_parent(&path);
        Ok(())
    }
}

impl Drop for Temporary {
    fn drop(&mut self) {
        if !self.tmp.as_os_str().is_empty() {
            // Best effort: an unpublished file must not leave its temporary behind.
            self.file = None;
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

/// `.NAME.PID.N.tmp` beside `path`: hidden, unique per process and call.
fn temp_name(path: &Path) -> PathBuf {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.{n}.tmp", std::process::id()))
}

/// Whether `name` is one of the temporaries `temp_name` makes (`.NAME.PID.N.tmp`).
pub fn is_temporary(name: &str) -> bool {
    let Some(inner) = name.strip_prefix('.').and_then(|n| n.strip_suffix(".tmp")) else {
        return false;
    };
    let mut parts = inner.rsplitn(3, '.');
    let digits =
        |s: Option<&str>| s.is_some_and(|s| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()));
    digits(parts.next()) && digits(parts.next()) && parts.next().is_some_and(|n| !n.is_empty())
}

/// Makes a rename durable. Not every platform can open a folder; that is not an error.
fn sync_parent(path: &Path) {
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if let Ok(dir) = File::open(parent) {
        let _ = dir.sync_all();
    }
}
