//! Private places on disk: a run's own directory and the user's cache. Nothing a run reads back
//! (the effective config its restarted stages re-read, the random-weights cache) lies at a
//! predictable path another user could plant a file at. The threat model is in
//! `docs/pipeline.md` ("The trust boundary").

use std::fs::DirBuilder;
use std::io;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// A directory created fresh (mode 0700, never one that existed) for one run, under
/// `$XDG_RUNTIME_DIR` when set, else the temp dir; removed with everything in it when dropped.
#[derive(Debug)]
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    /// Creates `flowssc-TAG-PID-NONCE` under the runtime (or temp) dir.
    pub fn create(tag: &str) -> io::Result<Self> {
        let base = std::env::var_os("XDG_RUNTIME_DIR")
            .map(PathBuf::from)
            .filter(|p| p.is_dir())
            .unwrap_or_else(std::env::temp_dir);
        let mut last = None;
        for attempt in 0..16u32 {
            let nonce = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.subsec_nanos())
                ^ attempt.wrapping_mul(0x9E37_79B9);
            let path = base.join(format!("flowssc-{tag}-{}-{nonce:08x}", std::process::id()));
            // `create` fails on an existing path (a planted directory or link is never used).
            match DirBuilder::new().mode(0o700).create(&path) {
                Ok(()) => return Ok(Self { path }),
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => last = Some(e),
                Err(e) => return Err(e),
            }
        }
        Err(last.unwrap_or_else(|| io::Error::other("no free run directory name")))
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for RunDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// This user's cache directory for flowssc: `$XDG_CACHE_HOME/flowssc`, else
/// `$HOME/.cache/flowssc`, else `TMP/flowssc-cache-UID`; created 0700 if missing. An error,
/// naming it, when the directory is not this user's own or others may write to it (nothing
/// is cached where someone else could plant a file).
pub fn user_cache_dir() -> io::Result<PathBuf> {
    let dir = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .filter(|p| p.is_absolute())
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .map(|base| base.join("flowssc"))
        .unwrap_or_else(|| {
            // SAFETY: geteuid has no preconditions and cannot fail.
            let uid = unsafe { libc::geteuid() };
            std::env::temp_dir().join(format!("flowssc-cache-{uid}"))
        });
    if !dir.exists() {
        DirBuilder::new().recursive(true).mode(0o700).create(&dir)?;
    }
    if !is_private(&dir) {
        return Err(io::Error::other(format!(
            "{}: expected a directory of this user's, closed to others; found one that is not (remove it, or set XDG_CACHE_HOME)",
            dir.display()
        )));
    }
    Ok(dir)
}

/// Whether `path` (not followed if a link) belongs to this user and no one else may write it.
pub fn is_private(path: &Path) -> bool {
    // SAFETY: geteuid has no preconditions and cannot fail.
    let me = unsafe { libc::geteuid() };
    std::fs::symlink_metadata(path)
        .is_ok_and(|m| m.uid() == me && m.permissions().mode() & 0o022 == 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_dir_is_fresh_owner_only_and_removed_when_dropped() {
        let a = RunDir::create("test").unwrap();
        let b = RunDir::create("test").unwrap();
        assert_ne!(a.path(), b.path());
        let mode = std::fs::metadata(a.path()).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o700);
        assert!(is_private(a.path()));
        std::fs::write(a.path().join("pipeline.toml"), "x").unwrap();
        let path = a.path().to_path_buf();
        drop(a);
        assert!(!path.exists());
    }

    #[test]
    fn a_directory_others_may_write_is_not_private() {
        let dir = RunDir::create("open").unwrap();
        let shared = dir.path().join("shared");
        std::fs::create_dir(&shared).unwrap();
        std::fs::set_permissions(&shared, std::fs::Permissions::from_mode(0o777)).unwrap();
        assert!(!is_private(&shared));
        let link = dir.path().join("link");
        std::os::unix::fs::symlink(dir.path(), &link).unwrap();
        assert!(!is_private(&link), "a link is never taken for its target");
    }
}
