//! The frame manifest of `run --out`: `OUT/sequences/SS/frames.csv`, one row per frame the
//! output published, appended as it goes out, so someone who only looks at the output folder
//! can tell refined predictions from DEGRADED coarse fallbacks and see which frames were
//! dropped and why:
//!
//! ```text
//! frame,status,reason
//! 000000,ok,
//! 000001,degraded,frame-deadline
//! 000002,dropped,image-shape
//! ```
//!
//! `ok` and `degraded` frames have a `.label` file; `dropped` ones have none. The first decode
//! process of a run starts the manifests of the source's sequences afresh
//! ([`Manifest::start_afresh`]); a restarted one appends.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use flowssc_scene::SceneError;
use flowssc_scene::kitti::KittiRoot;
use flowssc_wire::DropReason;

/// The manifest's file name inside `OUT/sequences/SS/`.
pub const MANIFEST_NAME: &str = "frames.csv";

/// The manifest's first line.
pub const MANIFEST_HEADER: &str = "frame,status,reason";

/// What became of one output frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameStatus {
    /// The refined prediction (`.label` written).
    Ok,
    /// The coarse labels, published DEGRADED because the frame missed `flow.frame-deadline`
    /// (`.label` written).
    Degraded,
    /// Dropped for a reason (no `.label`).
    Dropped(DropReason),
}

impl FrameStatus {
    /// The `status` and `reason` columns.
    pub fn columns(self) -> (&'static str, &'static str) {
        match self {
            Self::Ok => ("ok", ""),
            Self::Degraded => ("degraded", "frame-deadline"),
            Self::Dropped(reason) => ("dropped", reason.name()),
        }
    }
}

/// Appends rows to the manifests under one output root (one open file per sequence).
pub struct Manifest {
    root: KittiRoot,
    open: BTreeMap<String, File>,
    durable: bool,
}

impl Manifest {
    /// Manifests under `root` (appended to; a new file gets the header line first).
    pub fn new(root: KittiRoot) -> Self {
        Self {
            root,
            open: BTreeMap::new(),
            durable: false,
        }
    }

    /// With `durable`, every row is `fsync`ed before [`Manifest::record`] returns.
    pub fn durable(mut self, durable: bool) -> Self {
        self.durable = durable;
        self
    }

    /// Empties the manifests of sequences `seqs` (header line only): a new run's start.
    pub fn start_afresh<'s>(
        &self,
        seqs: impl IntoIterator<Item = &'s str>,
    ) -> Result<(), SceneError> {
        for seq in seqs {
            let path = self.path(seq);
            if let Some(parent) = path.parent() {
                std::fs::create_dir_all(parent)
                    .map_err(|e| SceneError::io(parent, "create directory", e))?;
            }
            std::fs::write(&path, format!("{MANIFEST_HEADER}\n"))
                .map_err(|e| SceneError::io(&path, "write", e))?;
        }
        Ok(())
    }

    /// The manifest path of sequence `seq` (e.g. "08").
    pub fn path(&self, seq: &str) -> PathBuf {
        self.root.sequence_dir(seq).join(MANIFEST_NAME)
    }

    /// Appends the row of frame `frame` (e.g. "000042") of sequence `seq`, in one write. A
    /// failed append (a full disk) is cut off again, so the file never holds half a row.
    pub fn record(
        &mut self,
        seq: &str,
        frame: &str,
        status: FrameStatus,
    ) -> Result<(), SceneError> {
        if !self.open.contains_key(seq) {
            let path = self.path(seq);
            let file = open_manifest(&path)?;
            self.open.insert(seq.to_owned(), file);
        }
        let (status, reason) = status.columns();
        let row = format!("{frame},{status},{reason}\n");
        let durable = self.durable;
        let path = self.path(seq);
        let file = self.open.get_mut(seq).expect("opened above");
        let before = file.metadata().map(|m| m.len());
        let appended = file
            .write_all(row.as_bytes())
            .and_then(|()| if durable { file.sync_data() } else { Ok(()) });
        appended.map_err(|e| {
            if let Ok(len) = before {
                let _ = file.set_len(len);
            }
            SceneError::io(&path, "append to", e)
        })
    }
}

/// Opens (creating folders) a manifest for appending; a new one gets the header line.
fn open_manifest(path: &Path) -> Result<File, SceneError> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .map_err(|e| SceneError::io(parent, "create directory", e))?;
    }
    let fail = |e: std::io::Error| SceneError::io(path, "open", e);
    let mut file = OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(fail)?;
    if file.metadata().map_err(fail)?.len() == 0 {
        file.write_all(format!("{MANIFEST_HEADER}\n").as_bytes())
            .map_err(fail)?;
    }
    Ok(file)
}

/// One parsed manifest row.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ManifestRow {
    /// Frame name (six digits).
    pub frame: String,
    /// `ok`, `degraded` or `dropped`.
    pub status: String,
    /// Empty, `frame-deadline` or a drop reason.
    pub reason: String,
}

/// Reads a manifest back (for tests and tools); names the file and line on a malformed row.
pub fn read_manifest(path: &Path) -> Result<Vec<ManifestRow>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
    parse_manifest(&text, path)
}

/// Parses manifest text; `path` names the file in errors, with the line of a malformed row.
pub fn parse_manifest(text: &str, path: &Path) -> Result<Vec<ManifestRow>, String> {
    let mut lines = text.lines();
    match lines.next() {
        Some(MANIFEST_HEADER) => {}
        found => {
            return Err(format!(
                "{}: line 1: expected {MANIFEST_HEADER:?}, found {found:?}",
                path.display()
            ));
        }
    }
    lines
        .enumerate()
        .map(|(i, line)| {
            let fields: Vec<&str> = line.split(',').collect();
            match fields.as_slice() {
                [frame, status, reason] => Ok(ManifestRow {
                    frame: (*frame).to_owned(),
                    status: (*status).to_owned(),
                    reason: (*reason).to_owned(),
                }),
                _ => Err(format!(
                    "{}: line {}: expected 3 comma-separated fields, found {line:?}",
                    path.display(),
                    i + 2
                )),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("flowssc-manifest-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    fn row(frame: &str, status: &str, reason: &str) -> ManifestRow {
        ManifestRow {
            frame: frame.into(),
            status: status.into(),
            reason: reason.into(),
        }
    }

    #[test]
    fn rows_are_appended_per_sequence_and_a_restart_appends_while_a_new_run_starts_afresh() {
        let dir = scratch("rows");
        let mut first = Manifest::new(KittiRoot::new(&dir));
        first.start_afresh(["08"]).unwrap();
        first.record("08", "000000", FrameStatus::Ok).unwrap();
        first.record("08", "000001", FrameStatus::Degraded).unwrap();
        first.record("00", "000007", FrameStatus::Ok).unwrap();
        drop(first);
        // A restarted decode of the same run appends.
        let mut restarted = Manifest::new(KittiRoot::new(&dir));
        restarted
            .record("08", "000002", FrameStatus::Dropped(DropReason::ImageShape))
            .unwrap();
        let eight = dir.join("sequences/08").join(MANIFEST_NAME);
        assert_eq!(
            read_manifest(&eight).unwrap(),
            [
                row("000000", "ok", ""),
                row("000001", "degraded", "frame-deadline"),
                row("000002", "dropped", "image-shape"),
            ]
        );
        let zero = dir.join("sequences/00").join(MANIFEST_NAME);
        assert_eq!(read_manifest(&zero).unwrap(), [row("000007", "ok", "")]);
        // The next run's first decode starts afresh.
        let mut next = Manifest::new(KittiRoot::new(&dir));
        next.start_afresh(["08", "00"]).unwrap();
        assert_eq!(read_manifest(&zero).unwrap(), []);
        next.record("08", "000005", FrameStatus::Ok).unwrap();
        assert_eq!(read_manifest(&eight).unwrap(), [row("000005", "ok", "")]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn malformed_manifests_are_refused_naming_file_and_line() {
        let dir = scratch("bad");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(MANIFEST_NAME);
        std::fs::write(&path, "frame,status\n").unwrap();
        let err = read_manifest(&path).unwrap_err();
        assert!(
            err.contains("line 1") && err.contains(MANIFEST_NAME),
            "{err}"
        );
        std::fs::write(&path, format!("{MANIFEST_HEADER}\n000001,ok\n")).unwrap();
        let err = read_manifest(&path).unwrap_err();
        assert!(err.contains("line 2") && err.contains("3 comma"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
