//! The crate's error type: every message names the file, the field, what was expected and what
//! was found.

use std::path::{Path, PathBuf};

/// Any failure of reading, writing or validating scene data.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The operating system refused a read, write or directory listing.
    #[error("{path}: cannot {action}: {source}", path = .path.display())]
    Io {
        /// The file or directory concerned.
        path: PathBuf,
        /// What we tried to do (`read`, `write`, `list`, `create directory`).
        action: &'static str,
        /// The underlying error.
        #[source]
        source: std::io::Error,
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
    #[error("{path}: zip archive: {source}", path = .path.display())]
    Zip {
        /// The archive.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: zip::result::ZipError,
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
            source,
        }
    }
}

/// Reads a whole file, mapping the failure to [`SceneError::Io`].
pub fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| SceneError::io(path, "read", e))
}

/// Writes a whole file, creating its parent directories, mapping failures to [`SceneError::Io`].
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .map_err(|e| SceneError::io(parent, "create directory", e))?;
    }
    std::fs::write(path, bytes).map_err(|e| SceneError::io(path, "write", e))
}
