//! Atomic file output: write into a temp file beside the target, then rename it over the target;
//! [`OutputFolder`] does the same for a folder of outputs.
//! A failed write (an error or a panic) removes the temp file, so no half-written file is ever
//! left at the target (an existing file there stays as it was, and a replaced file keeps its
//! permissions). Temp files that a killed run left behind (its own naming pattern, older than
//! [`STALE_AFTER`]) are removed by the next write into the same folder. No fsync: this guards
//! against failed runs, not against power loss.

use super::{IoError, IoErrorKind};
use std::collections::HashSet;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Duration;

/// How old a temp file of the naming pattern `.<name>.<pid>.<n>.tmp` must be before a later run
/// removes it: no live write keeps its temp file that long without touching it.
pub const STALE_AFTER: Duration = Duration::from_secs(3600);

/// Writes a file through `write`, atomically: the bytes go (buffered) to a temp file in the same
/// folder as `path`, which is renamed to `path` only once `write` and the flush have succeeded.
/// An existing file at `path` keeps its permissions.
///
/// # Errors
/// An [`IoError`] naming `path` if the temp file cannot be created, `write` fails, or the rename
/// fails; the temp file is then removed (also when `write` panics).
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), IoError> {
    let error = |e: std::io::Error| IoError::new(path.display().to_string(), IoErrorKind::Os(e));
    let folder = folder_of(path);
    remove_stale_temp_files(folder);
    let (temp, file) = create_temp_beside(folder, path).map_err(error)?;
    let guard = TempGuard(Some(temp));
    let temp = guard.path();
    write_and_flush(file, write)
        .and_then(|()| keep_permissions(path, temp))
        .and_then(|()| std::fs::rename(temp, path))
        .map_err(error)?;
    guard.disarm();
    Ok(())
}

/// Writes `text` to `path` atomically (see [`write_atomic`]).
pub fn write_text_atomic(path: &Path, text: &str) -> Result<(), IoError> {
    write_atomic(path, |w| w.write_all(text.as_bytes()))
}

/// Removes its temp file when dropped, unless disarmed: on an error return and on a panic.
struct TempGuard(Option<PathBuf>);

impl TempGuard {
    fn path(&self) -> &Path {
        self.0.as_deref().unwrap_or(Path::new(""))
    }

    /// The temp file has been renamed: nothing to remove.
    fn disarm(mut self) {
        self.0 = None;
    }
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if let Some(temp) = self.0.take() {
            // Best effort: the temp file may already be gone; the write error is what matters.
            let _ = std::fs::remove_file(temp);
        }
    }
}

fn write_and_flush(
    file: File,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let mut buffered = BufWriter::with_capacity(1 << 16, file);
    write(&mut buffered)?;
    buffered.flush()
}

/// Gives `temp` the permissions of an existing file at `path` (none there: nothing to do).
fn keep_permissions(path: &Path, temp: &Path) -> std::io::Result<()> {
    match std::fs::metadata(path) {
        Ok(existing) if existing.is_file() => {
            std::fs::set_permissions(temp, existing.permissions())
        }
        _ => Ok(()),
    }
}

/// The folder `path` is in (`.` for a bare file name).
fn folder_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Creates a new, uniquely named hidden file `.<name>.<pid>.<n>.tmp` in `folder`.
fn create_temp_beside(folder: &Path, path: &Path) -> std::io::Result<(PathBuf, File)> {
    create_unique(folder, path, |temp| {
        OpenOptions::new().write(true).create_new(true).open(temp)
    })
}

/// Creates `.<name>.<pid>.<n>.tmp` in `folder` with `create` (which fails with `AlreadyExists`
/// for a name in use), `name` being the file name of `path`, for the first free `n`.
fn create_unique<T>(
    folder: &Path,
    path: &Path,
    create: impl Fn(&Path) -> std::io::Result<T>,
) -> std::io::Result<(PathBuf, T)> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".to_owned());
    loop {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let temp = folder.join(format!(".{name}.{}.{n}.tmp", std::process::id()));
        match create(&temp) {
            Ok(created) => return Ok((temp, created)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
}

/// An output folder that appears whole or not at all. When `target` does not exist, files go
/// into a hidden staging folder beside it (`.<name>.<pid>.<n>.tmp`), which
/// [`OutputFolder::commit`] renames to `target`; dropped uncommitted (an error return or a
/// panic), the staging folder is removed. When `target` exists, files are written into it (each
/// atomically, see [`write_atomic`]) beside what it already holds, which is never removed.
#[derive(Debug)]
pub struct OutputFolder {
    target: PathBuf,
    staging: Option<PathBuf>,
}

impl OutputFolder {
    /// Prepares `target` (creating its parent folders if missing).
    ///
    /// # Errors
    /// An [`IoError`] naming `target` if it exists but is not a folder, or a folder cannot be
    /// created.
    pub fn create(target: &Path) -> Result<Self, IoError> {
        let error = |e: std::io::Error| IoError::new(target.display().to_string(), e);
        if target.is_dir() {
            return Ok(Self {
                target: target.to_path_buf(),
                staging: None,
            });
        }
        if target.exists() {
            return Err(error(std::io::Error::new(
                std::io::ErrorKind::AlreadyExists,
                "exists and is not a folder",
            )));
        }
        let parent = folder_of(target);
        std::fs::create_dir_all(parent).map_err(error)?;
        remove_stale_temp_files(parent);
        let (staging, ()) =
            create_unique(parent, target, |p| std::fs::create_dir(p)).map_err(error)?;
        Ok(Self {
            target: target.to_path_buf(),
            staging: Some(staging),
        })
    }

    /// The folder as the user named it.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Where to write the file `name` of the folder now (inside the staging folder, if any).
    pub fn path(&self, name: &str) -> PathBuf {
        self.staging.as_deref().unwrap_or(&self.target).join(name)
    }

    /// Makes the folder appear at `target` with everything written into it.
    ///
    /// # Errors
    /// An [`IoError`] naming `target` if the rename fails (the staging folder is then removed).
    pub fn commit(mut self) -> Result<(), IoError> {
        match self.staging.take() {
            Some(staging) => std::fs::rename(&staging, &self.target).map_err(|e| {
                let _ = std::fs::remove_dir_all(&staging);
                IoError::new(self.target.display().to_string(), e)
            }),
            None => Ok(()),
        }
    }
}

impl Drop for OutputFolder {
    fn drop(&mut self) {
        if let Some(staging) = self.staging.take() {
            // Best effort, as for a temp file.
            let _ = std::fs::remove_dir_all(staging);
        }
    }
}

/// Whether `name` has the temp file pattern `.<name>.<pid>.<n>.tmp` (pid and n decimal).
fn is_temp_name(name: &str) -> bool {
    let Some(inner) = name.strip_prefix('.').and_then(|n| n.strip_suffix(".tmp")) else {
        return false;
    };
    let mut parts = inner.rsplitn(3, '.');
    let is_number =
        |p: Option<&str>| p.is_some_and(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()));
    is_number(parts.next())
        && is_number(parts.next())
        && parts.next().is_some_and(|p| !p.is_empty())
}

/// Removes the temp files (and staging folders of [`OutputFolder`]) of [`is_temp_name`] older
/// than [`STALE_AFTER`] from `folder`, once per folder and process. Best effort: a folder that
/// cannot be listed is left alone.
fn remove_stale_temp_files(folder: &Path) {
    static CLEANED: Mutex<Option<HashSet<PathBuf>>> = Mutex::new(None);
    let key = folder
        .canonicalize()
        .unwrap_or_else(|_| folder.to_path_buf());
    {
        let Ok(mut cleaned) = CLEANED.lock() else {
            return;
        };
        if !cleaned.get_or_insert_with(HashSet::new).insert(key) {
            return;
        }
    }
    let Ok(entries) = std::fs::read_dir(folder) else {
        return;
    };
    for entry in entries.flatten() {
        if !is_temp_name(&entry.file_name().to_string_lossy()) {
            continue;
        }
        // Not followed: a symlink of the pattern is neither a file nor a folder here.
        let Ok(metadata) = entry.metadata() else {
            continue;
        };
        let is_old = metadata
            .modified()
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age > STALE_AFTER);
        if is_old && metadata.is_file() {
            let _ = std::fs::remove_file(entry.path());
        } else if is_old && metadata.is_dir() {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use cranio_testkit::folder_entries as entries;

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
    fn a_panicking_writer_leaves_no_temp_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.ply");
        let result = std::panic::catch_unwind(|| {
            write_atomic(&path, |w| {
                w.write_all(&[1u8; 100_000])?;
                panic!("writer bug");
            })
        });
        assert!(result.is_err());
        assert!(entries(dir.path()).is_empty());
    }

    #[test]
    fn stale_temp_files_of_the_pattern_are_removed_by_the_next_write() {
        let dir = tempfile::tempdir().unwrap();
        let old = std::time::SystemTime::now() - STALE_AFTER - Duration::from_secs(60);
        for name in [".skull.ply.4242.0.tmp", ".notes.tmp", "keep.4242.0.tmp"] {
            let file = File::create(dir.path().join(name)).unwrap();
            file.set_modified(old).unwrap();
        }
        // A fresh temp file may belong to a run still writing: it stays.
        File::create(dir.path().join(".skin.ply.4243.1.tmp")).unwrap();
        write_text_atomic(&dir.path().join("out.txt"), "x").unwrap();
        assert_eq!(
            entries(dir.path()),
            [
                ".notes.tmp",
                ".skin.ply.4243.1.tmp",
                "keep.4242.0.tmp",
                "out.txt"
            ]
        );
    }

    #[test]
    fn an_output_folder_appears_only_when_committed() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("nested/out");
        let folder = OutputFolder::create(&target).unwrap();
        write_text_atomic(&folder.path("a.txt"), "a").unwrap();
        drop(folder); // an error return or a panic before the commit
        assert!(!target.exists());
        assert!(entries(&dir.path().join("nested")).is_empty());
        let folder = OutputFolder::create(&target).unwrap();
        write_text_atomic(&folder.path("a.txt"), "a").unwrap();
        write_text_atomic(&folder.path("b.txt"), "b").unwrap();
        assert!(!target.exists());
        folder.commit().unwrap();
        assert_eq!(entries(&target), ["a.txt", "b.txt"]);
        assert_eq!(entries(&dir.path().join("nested")), ["out"]);
    }

    #[test]
    fn an_existing_output_folder_keeps_what_it_holds() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("notes.txt"), "mine").unwrap();
        let folder = OutputFolder::create(dir.path()).unwrap();
        write_text_atomic(&folder.path("skin.ply"), "x").unwrap();
        folder.commit().unwrap();
        assert_eq!(entries(dir.path()), ["notes.txt", "skin.ply"]);
        let file = dir.path().join("notes.txt");
        let error = OutputFolder::create(&file).unwrap_err();
        assert_eq!(
            error.to_string(),
            format!("{}: exists and is not a folder", file.display())
        );
    }

    #[test]
    fn a_stale_staging_folder_is_removed() {
        let dir = tempfile::tempdir().unwrap();
        let stale = dir.path().join(".out.4242.0.tmp");
        std::fs::create_dir(&stale).unwrap();
        std::fs::write(stale.join("skin.ply"), "half").unwrap();
        let old = std::time::SystemTime::now() - STALE_AFTER - Duration::from_secs(60);
        File::open(&stale).unwrap().set_modified(old).unwrap();
        OutputFolder::create(&dir.path().join("out"))
            .unwrap()
            .commit()
            .unwrap();
        assert_eq!(entries(dir.path()), ["out"]);
    }

    #[test]
    fn the_temp_name_pattern() {
        assert!(is_temp_name(".a.ply.12.0.tmp"));
        assert!(is_temp_name(".model.cranio.7.123.tmp"));
        for name in [
            ".a.ply.x.0.tmp",
            "a.ply.1.0.tmp",
            "..1.0.tmp",
            ".a.1.0",
            ".a.1..tmp",
        ] {
            assert!(!is_temp_name(name), "{name}");
        }
    }

    #[cfg(unix)]
    #[test]
    fn a_replaced_file_keeps_its_permissions() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("secret.txt");
        write_text_atomic(&path, "one").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        write_text_atomic(&path, "two").unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "two");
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
