//! Dataset mode's quarantine list: the sequence numbers of frames that crashed a stage
//! `supervisor.poison-after` times. The supervisor writes the list (`poison`, one number per
//! line) into its private run directory ([`RUN_DIR_ENV`](crate::RUN_DIR_ENV)) before it restarts the
//! crashed stage; ingest reads it at its start and at every replay (the only way a crashed frame
//! is sent again) and sends a listed frame as a `poison` tombstone instead, so the
//! run goes on without it and the frame is still accounted for.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The quarantine list's file in the run directory `run_dir`.
pub fn poison_path(run_dir: &Path) -> PathBuf {
    run_dir.join("poison")
}

/// The quarantined sequence numbers listed in `run_dir` (none when there is no list).
pub fn read_poison(run_dir: &Path) -> BTreeSet<u64> {
    std::fs::read_to_string(poison_path(run_dir))
        .map(|text| parse_poison(&text))
        .unwrap_or_default()
}

/// The sequence numbers of a `poison` list's text; lines that are no number are skipped.
pub fn parse_poison(text: &str) -> BTreeSet<u64> {
    text.lines().filter_map(|l| l.trim().parse().ok()).collect()
}

/// Writes the list `sequences` into `run_dir`, atomically (a reader sees the old list or the
/// new one, never half of it).
pub fn write_poison(run_dir: &Path, sequences: &BTreeSet<u64>) -> std::io::Result<()> {
    let text: String = sequences.iter().map(|s| format!("{s}\n")).collect();
    let tmp = run_dir.join("poison.tmp");
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, poison_path(run_dir))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_list_round_trips_and_a_missing_one_is_empty() {
        let dir = crate::RunDir::create("poison").unwrap();
        assert!(read_poison(dir.path()).is_empty());
        let list: BTreeSet<u64> = [3, 17].into();
        write_poison(dir.path(), &list).unwrap();
        assert_eq!(read_poison(dir.path()), list);
    }
}
