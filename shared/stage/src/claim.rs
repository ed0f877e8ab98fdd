//! The output claim of a live pipeline with `flow.frame-deadline`: two processes may publish a
//! frame on the output service (decode, and the supervisor's standby while decode is stalled),
//! and no sequence number may go out twice. Each publisher claims a sequence number right
//! before it sends; a claim succeeds only for a number above every number claimed before (one
//! atomic compare-and-swap on a `u64` in a small shared file mapping), so exactly one process
//! wins each frame and the output's sequence numbers keep increasing whoever publishes.
//!
//! The supervisor creates the file (`output.claim` in its private run directory, a 0700
//! [`RunDir`](crate::RunDir) it names to its stages in [`RUN_DIR_ENV`]) before any stage starts
//! and removes it at the end; a stage that finds none (e.g. run without a supervisor) publishes
//! without claiming.

use std::fs::OpenOptions;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Bytes of the claim file (one `u64`: the first sequence number not yet claimed).
const CLAIM_BYTES: usize = core::mem::size_of::<u64>();

/// Failures creating or mapping the claim file.
#[derive(Debug, thiserror::Error)]
#[error("{path}: output claim file: {detail}")]
pub struct ClaimError {
    /// The file.
    pub path: PathBuf,
    /// What failed.
    pub detail: String,
}

/// The environment variable naming the supervisor's private run directory to its stages.
pub const RUN_DIR_ENV: &str = "FLOWSSC_RUN_DIR";

/// The supervisor's run directory as its stages see it (`None` without a supervisor).
pub fn run_dir_from_env() -> Option<PathBuf> {
    std::env::var_os(RUN_DIR_ENV).map(PathBuf::from)
}

/// The claim file in the run directory `run_dir`.
pub fn claim_path(run_dir: &Path) -> PathBuf {
    run_dir.join("output.claim")
}

/// A mapping of the claim file: the next sequence number that may be claimed.
pub struct OutputClaim {
    next: *const AtomicU64,
    path: PathBuf,
    /// The creator removes the file when dropped.
    owner: bool,
}

// SAFETY: the mapping is only accessed through the `AtomicU64`, which is `Sync`; the pointer
// stays valid until `drop` unmaps it.
unsafe impl Send for OutputClaim {}

impl OutputClaim {
    /// Creates (or empties) the claim file: nothing claimed yet. Removed on drop.
    pub fn create(run_dir: &Path) -> Result<Self, ClaimError> {
        let path = claim_path(run_dir);
        std::fs::write(&path, [0u8; CLAIM_BYTES]).map_err(|e| ClaimError {
            path: path.clone(),
            detail: format!("cannot create: {e}"),
        })?;
        Self::map(&path, true)
    }

    /// Opens the claim file the supervisor created; `Ok(None)` when there is none.
    pub fn open(run_dir: &Path) -> Result<Option<Self>, ClaimError> {
        let path = claim_path(run_dir);
        if !path.exists() {
            return Ok(None);
        }
        Self::map(&path, false).map(Some)
    }

    fn map(path: &Path, owner: bool) -> Result<Self, ClaimError> {
        let fail = |detail: String| ClaimError {
            path: path.to_owned(),
            detail,
        };
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(|e| fail(format!("cannot open: {e}")))?;
        let len = file
            .metadata()
            .map_err(|e| fail(format!("cannot stat: {e}")))?
            .len();
        if len != CLAIM_BYTES as u64 {
            return Err(fail(format!("expected {CLAIM_BYTES} bytes, found {len}")));
        }
        use std::os::fd::AsRawFd;
        // SAFETY: maps CLAIM_BYTES of a file we opened read-write, shared, at an address the
        // kernel picks; nothing else of ours is touched. The fd may be closed afterwards.
        let ptr = unsafe {
            libc::mmap(
                core::ptr::null_mut(),
                CLAIM_BYTES,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if ptr == libc::MAP_FAILED {
            return Err(fail(format!(
                "cannot map: {}",
                std::io::Error::last_os_error()
            )));
        }
        Ok(Self {
            next: ptr.cast::<AtomicU64>(),
            path: path.to_owned(),
            owner,
        })
    }

    fn cell(&self) -> &AtomicU64 {
        // SAFETY: `next` points at the start of a live, page-aligned (so 8-byte aligned)
        // mapping of at least 8 bytes, shared with other processes that only ever access it
        // atomically through this type.
        unsafe { &*self.next }
    }

    /// Claims `sequence` for publishing: `Some(first)` when no number at or above it was
    /// claimed before, where `first..sequence` are the numbers nobody claimed and nobody can
    /// claim any more (the winner accounts for them, e.g. with tombstones); `None` when another
    /// publisher (or this one) already went past it.
    pub fn claim(&self, sequence: u64) -> Option<u64> {
        let after = sequence.checked_add(1)?;
        let cell = self.cell();
        let mut current = cell.load(Ordering::Acquire);
        while current <= sequence {
            match cell.compare_exchange_weak(current, after, Ordering::AcqRel, Ordering::Acquire) {
                Ok(_) => return Some(current),
                Err(now) => current = now,
            }
        }
        None
    }

    /// Whether `sequence` can no longer be claimed (it, or a later number, was claimed).
    pub fn is_taken(&self, sequence: u64) -> bool {
        self.next() > sequence
    }

    /// The first sequence number not claimed yet (0 before any claim).
    pub fn next(&self) -> u64 {
        self.cell().load(Ordering::Acquire)
    }
}

impl Drop for OutputClaim {
    fn drop(&mut self) {
        // SAFETY: unmaps exactly the mapping `map` created; `cell()` borrows end with `self`.
        unsafe { libc::munmap(self.next as *mut libc::c_void, CLAIM_BYTES) };
        if self.owner {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_dir(tag: &str) -> crate::RunDir {
        crate::RunDir::create(tag).unwrap()
    }

    #[test]
    fn each_sequence_number_is_won_once_across_mappings_and_only_upwards() {
        let dir = run_dir("claim-once");
        let t = dir.path();
        assert!(OutputClaim::open(t).unwrap().is_none(), "no file yet");
        let supervisor = OutputClaim::create(t).unwrap();
        let decode = OutputClaim::open(t).unwrap().expect("the file exists");
        assert_eq!(decode.next(), 0);
        assert_eq!(decode.claim(0), Some(0));
        assert_eq!(supervisor.claim(0), None, "0 was won by the other mapping");
        assert_eq!(supervisor.claim(3), Some(1), "1 and 2 are skipped");
        assert!(decode.is_taken(1) && decode.is_taken(3) && !decode.is_taken(4));
        assert_eq!(decode.claim(2), None, "below a claimed number");
        assert_eq!(decode.claim(4), Some(4));
        assert_eq!(supervisor.next(), 5);
        assert_eq!(decode.claim(u64::MAX), None);
        drop(decode);
        let path = claim_path(t);
        assert!(path.exists(), "an opener leaves the file");
        drop(supervisor);
        assert!(!path.exists(), "the creator removes it");
    }

    #[test]
    fn racing_threads_never_win_the_same_number() {
        let dir = run_dir("claim-race");
        let t = dir.path();
        let claim = OutputClaim::create(t).unwrap();
        let won: Vec<Vec<u64>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..4)
                .map(|_| {
                    s.spawn(|| {
                        let mine = OutputClaim::open(t).unwrap().unwrap();
                        (0..2000)
                            .filter(|&seq| mine.claim(seq).is_some())
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        let mut all: Vec<u64> = won.concat();
        let n = all.len();
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len(), n, "a number was won twice");
        assert_eq!(claim.next(), 2000);
        for w in &won {
            assert!(w.windows(2).all(|p| p[0] < p[1]));
        }
    }

    #[test]
    fn a_file_of_the_wrong_size_is_refused_naming_it() {
        let dir = run_dir("claim-size");
        let t = dir.path();
        let path = claim_path(t);
        std::fs::write(&path, [0u8; 3]).unwrap();
        let err = OutputClaim::open(t).err().expect("refused");
        assert!(
            err.to_string().contains("expected 8 bytes, found 3"),
            "{err}"
        );
        assert!(err.to_string().contains("output.claim"), "{err}");
        let _ = std::fs::remove_file(&path);
    }
}
