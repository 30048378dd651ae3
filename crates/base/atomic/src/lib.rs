//! Atomic file writes: readers see the old file or the whole new one, never a part.
//!
//! The content goes to a uniquely named temporary file in the target's directory (same file system,
//! so the final rename is atomic), is flushed and fsynced, then renamed over the target; the
//! directory is fsynced so the rename itself survives a crash. If writing fails or the process dies,
//! the target is untouched and at most a `.tmp` file is left, which [`write`] never reads.
//!
//! ```
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("index.json");
//! gentrack_atomic::write(&path, |w| w.write_all(b"{}")).unwrap();
//! assert_eq!(std::fs::read(&path).unwrap(), b"{}");
//! # use std::io::Write;
//! ```

use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Writes `path` atomically with whatever `fill` writes into the buffered temporary file.
pub fn write(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>,
) -> io::Result<()> {
    let tmp = temp_path(path);
    let result = (|| {
        let mut w = BufWriter::new(File::create(&tmp)?);
        fill(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        fs::rename(&tmp, path)?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            // Directory fsync is not possible on every platform; the rename already happened.
            let _ = File::open(dir).and_then(|d| d.sync_all());
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Writes `bytes` to `path` atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write(path, |w| w.write_all(bytes))
}

/// A temporary path beside `path`, unique within this process and across processes.
pub fn temp_path(path: &Path) -> PathBuf {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.{n}.tmp", std::process::id()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("data.bin");
        write_bytes(&path, b"old").unwrap();
        let err = write(&path, |w| {
            w.write_all(b"half of the new")?;
            Err(io::Error::other("disk full"))
        });
        assert!(err.is_err());
        assert_eq!(fs::read(&path).unwrap(), b"old");
        let names: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("data.bin")]);
    }

    #[test]
    fn a_leftover_temporary_does_not_block_the_write() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x");
        // Occupy the next few names this process would pick.
        for _ in 0..3 {
            fs::write(temp_path(&path), b"stale").unwrap();
        }
        write_bytes(&path, b"fresh").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"fresh");
    }

    #[test]
    fn temporary_names_are_unique() {
        let p = Path::new("/x/y.npz");
        assert_ne!(temp_path(p), temp_path(p));
        assert_eq!(temp_path(p).parent(), Some(Path::new("/x")));
    }
}
