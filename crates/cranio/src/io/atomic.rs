//! Atomic file output: write into a temp file beside the target, then rename it over the target.
//! A failed write removes the temp file, so no half-written file is ever left at the target
//! (an existing file there stays as it was). No fsync: this guards against failed runs, not
//! against power loss.

use super::{IoError, IoErrorKind};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Writes a file through `write`, atomically: the bytes go (buffered) to a temp file in the same
/// folder as `path`, which is renamed to `path` only once `write` and the flush have succeeded.
///
/// # Errors
/// An [`IoError`] naming `path` if the temp file cannot be created, `write` fails, or the rename
/// fails; the temp file is then removed.
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), IoError> {
    let error = |e: std::io::Error| IoError::new(path.display().to_string(), IoErrorKind::Os(e));
    let (temp_path, file) = create_temp_beside(path).map_err(error)?;
    let result = write_and_flush(file, write).and_then(|()| std::fs::rename(&temp_path, path));
    if let Err(e) = result {
        // Best effort: the temp file may already be gone; the write error is what matters.
        let _ = std::fs::remove_file(&temp_path);
        return Err(error(e));
    }
    Ok(())
}

/// Writes `text` to `path` atomically (see [`write_atomic`]).
pub fn write_text_atomic(path: &Path, text: &str) -> Result<(), IoError> {
    write_atomic(path, |w| w.write_all(text.as_bytes()))
}

fn write_and_flush(
    file: File,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let mut buffered = BufWriter::with_capacity(1 << 16, file);
    write(&mut buffered)?;
    buffered.flush()
}

/// Creates a new, uniquely named hidden file `.<name>.<pid>.<n>.tmp` in the folder of `path`.
fn create_temp_beside(path: &Path) -> std::io::Result<(PathBuf, File)> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let folder = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".to_owned());
    loop {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let temp = folder.join(format!(".{name}.{}.{n}.tmp", std::process::id()));
        match OpenOptions::new().write(true).create_new(true).open(&temp) {
            Ok(file) => return Ok((temp, file)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(folder: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(folder)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn writes_the_whole_file_and_no_temp_remains() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.txt");
        write_text_atomic(&path, "hello\n").unwrap();
        write_text_atomic(&path, "replaced\n").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "replaced\n");
        assert_eq!(entries(dir.path()), ["a.txt"]);
    }

    #[test]
    fn a_failing_writer_leaves_no_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("b.ply");
        let err = write_atomic(&path, |w| {
            w.write_all(&[7u8; 100_000])?; // more than the buffer: reaches the temp file
            Err(std::io::Error::other("disk on fire"))
        })
        .unwrap_err();
        assert_eq!(err.to_string(), format!("{}: disk on fire", path.display()));
        assert!(entries(dir.path()).is_empty());
    }

    #[test]
    fn a_failing_writer_keeps_the_previous_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.txt");
        write_text_atomic(&path, "old").unwrap();
        let failed = write_atomic(&path, |w| {
            w.write_all(b"half")?;
            Err(std::io::Error::other("stop"))
        });
        assert!(failed.is_err());
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old");
        assert_eq!(entries(dir.path()), ["c.txt"]);
    }

    #[test]
    fn a_missing_folder_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("no/such/folder/d.txt");
        let err = write_text_atomic(&path, "x").unwrap_err();
        assert!(matches!(err.kind, IoErrorKind::Os(_)));
        assert!(err.to_string().starts_with(&path.display().to_string()));
    }
}
