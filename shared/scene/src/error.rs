//! The crate's error type: every message names the file, the field, what was expected and what
//! was found. An operating-system or archive error is part of the message and not also a
//! `source()`, so a printed error chain (`{:#}` of anyhow) names the cause once.

use std::path::{Path, PathBuf};

/// Any failure of reading, writing or validating scene data.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The operating system refused a read, write or directory listing.
    #[error("{path}: cannot {action}: {cause}", path = .path.display())]
    Io {
        /// The file or directory concerned.
        path: PathBuf,
        /// What we tried to do (`read`, `write`, `list`, `create directory`).
        action: &'static str,
        /// The underlying error (in the message).
        cause: std::io::Error,
    },
    /// The content does not match the format.
    #[error("{path}: {field}: expected {expected}, found {found}", path = .path.display())]
    Format {
        /// The file (or a descriptive name for in-memory data).
        path: PathBuf,
        /// The field, line or element that is wrong (e.g. `line 3 (P2) value 5`, `voxel 1234`).
        field: String,
        /// What the format requires.
        expected: String,
        /// What the input holds.
        found: String,
    },
    /// Writing a zip archive failed.
    #[error("{path}: zip archive: {cause}", path = .path.display())]
    Zip {
        /// The archive.
        path: PathBuf,
        /// The underlying error (in the message).
        cause: zip::result::ZipError,
    },
}

/// Short alias for results of this crate.
pub type Result<T, E = SceneError> = std::result::Result<T, E>;

impl SceneError {
    /// Builds a [`SceneError::Format`].
    pub fn format(
        path: &Path,
        field: impl Into<String>,
        expected: impl Into<String>,
        found: impl Into<String>,
    ) -> Self {
        SceneError::Format {
            path: path.to_path_buf(),
            field: field.into(),
            expected: expected.into(),
            found: found.into(),
        }
    }

    /// Builds a [`SceneError::Io`].
    pub fn io(path: &Path, action: &'static str, source: std::io::Error) -> Self {
        SceneError::Io {
            path: path.to_path_buf(),
            action,
            cause: source,
        }
    }

    /// Whether the file system itself refused the write ([`io_refuses_writes`]): every later
    /// write there fails the same way, so a run should stop rather than drop every frame.
    pub fn refuses_writes(&self) -> bool {
        matches!(self, SceneError::Io { cause, .. } if io_refuses_writes(cause))
    }
}

/// Whether `e` says the file system takes no more writes: full, over quota or read-only.
pub fn io_refuses_writes(e: &std::io::Error) -> bool {
    use std::io::ErrorKind;
    matches!(
        e.kind(),
        ErrorKind::StorageFull | ErrorKind::QuotaExceeded | ErrorKind::ReadOnlyFilesystem
    )
}

/// Process-wide: whether [`write_file`] makes its files durable (`fsync`, as `--fsync` asks).
static DURABLE_WRITES: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Makes every later [`write_file`] of this process durable (`fsync` of the file before its
/// rename and of the directory after it) or not (the default): the `--fsync` switch.
pub fn set_durable_writes(durable: bool) {
    DURABLE_WRITES.store(durable, std::sync::atomic::Ordering::Relaxed);
}

/// Whether [`write_file`] currently makes its files durable.
pub fn durable_writes() -> bool {
    DURABLE_WRITES.load(std::sync::atomic::Ordering::Relaxed)
}

/// Reads a whole file, mapping the failure to [`SceneError::Io`].
pub fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| SceneError::io(path, "read", e))
}

/// Writes a whole file atomically ([`write_atomic`]; durable after [`set_durable_writes`]),
/// creating its parent directories, mapping failures to [`SceneError::Io`].
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, bytes, durable_writes())
}

/// Writes `bytes` to `path` so that `path` is either its old content or the whole new content,
/// never a part: into a temporary file in the same directory (`.NAME.tmp-PID-N`, unique per
/// call), then renamed over `path`; on any failure (a full disk, a read-only folder) the
/// temporary file is removed.
/// With `durable`, the file is `fsync`ed before the rename and the directory after it, so the
/// new content also survives a power loss. Parent directories are created.
pub fn write_atomic(path: &Path, bytes: &[u8], durable: bool) -> Result<()> {
    use std::io::Write;

    let parent = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(parent) = parent {
        std::fs::create_dir_all(parent)
            .map_err(|e| SceneError::io(parent, "create directory", e))?;
    }
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
    // Unique per call (process id + counter): two threads writing one path never share it.
    static WRITES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let tmp = path.with_file_name(format!(
        ".{}.tmp-{}-{}",
        name.unwrap_or_default(),
        std::process::id(),
        WRITES.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    let written = (|| {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        if durable {
            file.sync_all()?;
        }
        drop(file);
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(SceneError::io(path, "write", e));
    }
    if durable && let Some(parent) = parent {
        std::fs::File::open(parent)
            .and_then(|d| d.sync_all())
            .map_err(|e| SceneError::io(parent, "sync directory", e))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn threads_writing_one_path_at_once_all_succeed_and_leave_one_whole_file() {
        let dir = std::env::temp_dir().join(format!("flowssc-atomic-mt-{}", std::process::id()));
        let path = dir.join("shared.bin");
        std::thread::scope(|scope| {
            for t in 0..8u8 {
                let path = &path;
                scope.spawn(move || {
                    for _ in 0..20 {
                        write_atomic(path, &[t; 4096], false).unwrap();
                    }
                });
            }
        });
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.len() == 4096 && bytes.iter().all(|&b| b == bytes[0]));
        assert_eq!(
            std::fs::read_dir(&dir).unwrap().count(),
            1,
            "temporary files left"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_atomic_write_replaces_the_file_whole_and_a_failed_one_leaves_nothing_behind() {
        let dir = std::env::temp_dir().join(format!("flowssc-atomic-{}", std::process::id()));
        let path = dir.join("a/b/out.label");
        write_atomic(&path, b"first", false).unwrap();
        write_atomic(&path, b"second, longer", true).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second, longer");
        let left: Vec<_> = std::fs::read_dir(path.parent().unwrap()).unwrap().collect();
        assert_eq!(left.len(), 1, "temporary files left: {left:?}");
        // A directory in the way: the write fails, names the file, and leaves no temporary.
        let blocked = dir.join("a/b/blocked");
        std::fs::create_dir_all(blocked.join("x")).unwrap();
        let err = write_atomic(&blocked, b"data", false)
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with(&format!("{}: cannot write", blocked.display())),
            "{err}"
        );
        assert_eq!(
            std::fs::read_dir(path.parent().unwrap()).unwrap().count(),
            2
        );
        // The OS error is in the message once, and is not repeated as a source.
        assert!(
            std::error::Error::source(&write_atomic(&blocked, b"", false).unwrap_err()).is_none()
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
