//! TEST ONLY fault hooks (a TOML file named by [`TEST_FAULTS_ENV`], which every stage process
//! of a run inherits from the supervisor): a stage can hold a frame at a chosen
//! point, having touched a marker file first, so a test kills it deterministically while it
//! holds a received sample or a half-written loan (wait for the marker, never sleep-and-hope);
//! and a stage can be made slow per frame (overload tests). No file, no faults; the
//! production config has no field for them.
//!
//! [`Faulty`] wraps any [`StageCompute`] and [`FaultySource`] any [`FrameSource`], so the hooks
//! work with the test transform and with the real models alike.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use flowssc_wire::{FrameHeader, Hop, Stage};
use serde::{Deserialize, Serialize};

use flowssc_stage::{ComputeError, FrameSource, StageCompute};

/// Where in its frame loop a stage holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HoldPoint {
    /// Transforms: holding the received input sample, before loaning the output. Ingest: about
    /// to loan the image (so every later stage is idle).
    Received,
    /// Holding the loaned output sample with its first half overwritten by a garbage pattern
    /// (transforms also still hold the received input): a mid-write loan.
    Loaned,
}

/// One hold: `stage` stops at `point` of the frame with sequence number (ingest: frame index)
/// `sequence`, after writing its pid into `marker`, until `<marker>.release` exists or `hold`
/// passes. One-shot: a stage that finds the marker already there (e.g. the restarted process
/// replaying the frame) does not hold again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Hold {
    /// Stage name (ingest, coarse, refine, decode).
    pub stage: String,
    /// Input sequence number (ingest: frame index) that triggers the hold.
    pub sequence: u64,
    /// Where the stage holds.
    pub point: HoldPoint,
    /// File written (with the holding process's pid) when the hold begins.
    pub marker: PathBuf,
    /// Longest hold.
    #[serde(with = "humantime_serde")]
    pub hold: Duration,
}

/// Extra compute time per frame of one stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Slow {
    /// Stage name.
    pub stage: String,
    /// Added to every frame's compute.
    #[serde(with = "humantime_serde")]
    pub per_frame: Duration,
}

/// The environment variable naming the faults file (TOML, the fields of [`TestFaults`]).
pub const TEST_FAULTS_ENV: &str = "FLOWSSC_TEST_FAULTS";

/// The faults file named by [`TEST_FAULTS_ENV`] is unusable.
#[derive(Debug, thiserror::Error)]
pub enum FaultsError {
    /// The file cannot be read.
    #[error("{TEST_FAULTS_ENV}={path}: cannot read: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML is malformed or has unknown fields.
    #[error("{TEST_FAULTS_ENV}={path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (names the field and line).
        message: String,
    },
    /// A field has a value outside its range.
    #[error("{TEST_FAULTS_ENV}={path}: {field}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field.
        field: &'static str,
        /// Expected versus found.
        message: String,
    },
}

/// TEST ONLY: the faults of a run (the file named by [`TEST_FAULTS_ENV`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct TestFaults {
    /// Holds, in any order.
    #[serde(default)]
    pub holds: Vec<Hold>,
    /// Slowed stages.
    #[serde(default)]
    pub slow: Vec<Slow>,
    /// Stages that crash on one frame, every time it arrives (a poison frame).
    #[serde(default)]
    pub crashes: Vec<Crash>,
}

/// A stage that aborts (as a segfault would end it) whenever the frame with sequence number
/// `sequence` reaches its compute: a frame no restart gets past.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Crash {
    /// Stage name (coarse, refine, decode).
    pub stage: String,
    /// Input sequence number that crashes it.
    pub sequence: u64,
}

impl TestFaults {
    /// No fault configured.
    pub fn is_empty(&self) -> bool {
        self.holds.is_empty() && self.slow.is_empty() && self.crashes.is_empty()
    }

    /// The faults of the file [`TEST_FAULTS_ENV`] names; none when it is unset.
    pub fn from_env() -> Result<Self, FaultsError> {
        match std::env::var_os(TEST_FAULTS_ENV) {
            Some(path) => Self::from_file(Path::new(&path)),
            None => Ok(Self::default()),
        }
    }

    /// Reads and checks a faults file.
    pub fn from_file(path: &Path) -> Result<Self, FaultsError> {
        let text = std::fs::read_to_string(path).map_err(|source| FaultsError::Read {
            path: path.to_owned(),
            source,
        })?;
        let faults: Self = toml::from_str(&text).map_err(|e| FaultsError::Parse {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        faults
            .validate()
            .map_err(|(field, message)| FaultsError::Invalid {
                path: path.to_owned(),
                field,
                message,
            })?;
        Ok(faults)
    }

    /// Writes the faults as the TOML [`TestFaults::from_file`] reads.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let text = toml::to_string(self).map_err(std::io::Error::other)?;
        std::fs::write(path, text)
    }

    /// Checks the stage names: `Err((field, expected versus found))`.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let names = self
            .holds
            .iter()
            .map(|h| ("holds.stage", &h.stage))
            .chain(self.slow.iter().map(|s| ("slow.stage", &s.stage)))
            .chain(self.crashes.iter().map(|c| ("crashes.stage", &c.stage)));
        for (field, name) in names {
            if Stage::from_name(name).is_none() {
                return Err((
                    field,
                    format!("expected ingest, coarse, refine or decode, found {name:?}"),
                ));
            }
        }
        Ok(())
    }

    fn for_stage(&self, stage: Stage) -> StageFaults {
        StageFaults {
            holds: self
                .holds
                .iter()
                .filter(|h| h.stage == stage.name())
                .cloned()
                .collect(),
            slow: self
                .slow
                .iter()
                .filter(|s| s.stage == stage.name())
                .map(|s| s.per_frame)
                .sum(),
            crashes: self
                .crashes
                .iter()
                .filter(|c| c.stage == stage.name())
                .map(|c| c.sequence)
                .collect(),
        }
    }
}

/// The path whose existence ends the hold of `marker`.
pub fn release_path(marker: &Path) -> PathBuf {
    let mut name = marker.as_os_str().to_owned();
    name.push(".release");
    PathBuf::from(name)
}

/// The faults of one stage process.
#[derive(Debug, Default)]
struct StageFaults {
    holds: Vec<Hold>,
    slow: Duration,
    /// Sequence numbers that abort the process.
    crashes: Vec<u64>,
}

impl StageFaults {
    /// Holds if a hold is due at (`sequence`, `point`); returns whether it held.
    fn maybe_hold(&self, sequence: u64, point: HoldPoint) -> bool {
        let Some(hold) = self
            .holds
            .iter()
            .find(|h| h.sequence == sequence && h.point == point && !h.marker.exists())
        else {
            return false;
        };
        // Written whole, then renamed: a reader never sees a partial pid.
        let tmp = hold.marker.with_extension("tmp");
        let written = std::fs::write(&tmp, std::process::id().to_string())
            .and_then(|()| std::fs::rename(&tmp, &hold.marker));
        if let Err(e) = written {
            tracing::warn!(marker = %hold.marker.display(), "test fault: cannot write the marker: {e}");
            return false;
        }
        tracing::info!(sequence, ?point, marker = %hold.marker.display(), "test fault: holding");
        let release = release_path(&hold.marker);
        let give_up = Instant::now() + hold.hold;
        // TEST ONLY: a 5 ms poll of the release file keeps the hook free of any IPC.
        while Instant::now() < give_up && !release.exists() {
            std::thread::sleep(Duration::from_millis(5));
        }
        tracing::info!(sequence, ?point, "test fault: hold over");
        true
    }

    fn slow_down(&self) {
        if !self.slow.is_zero() {
            std::thread::sleep(self.slow);
        }
    }
}

/// Overwrites the first half of `output` with a garbage pattern (a mid-write loan).
fn scribble<T: bytemuck::Pod>(output: &mut [T]) {
    let bytes: &mut [u8] = bytemuck::cast_slice_mut(output);
    let half = bytes.len() / 2;
    bytes[..half].fill(0xa5);
}

/// A [`StageCompute`] with the configured faults of its stage.
pub struct Faulty<C> {
    inner: C,
    faults: StageFaults,
}

impl<C> Faulty<C> {
    /// Wraps `inner`, the compute of `stage`, with the faults `config` gives that stage.
    pub fn new(config: &TestFaults, stage: Stage, inner: C) -> Self {
        Self {
            inner,
            faults: config.for_stage(stage),
        }
    }
}

impl<C: StageCompute> StageCompute for Faulty<C> {
    type In = C::In;
    type Out = C::Out;

    fn input_model_id(&self) -> Option<[u8; flowssc_wire::MODEL_ID_LEN]> {
        self.inner.input_model_id()
    }

    fn output_len(&self, input: &FrameHeader) -> Result<usize, ComputeError> {
        self.faults.maybe_hold(input.sequence, HoldPoint::Received);
        self.inner.output_len(input)
    }

    fn compute(
        &mut self,
        in_header: &FrameHeader,
        input: &[<Self::In as Hop>::Elem],
        out_header: &mut FrameHeader,
        output: &mut [<Self::Out as Hop>::Elem],
    ) -> Result<(), ComputeError> {
        if self.faults.crashes.contains(&in_header.sequence) {
            tracing::warn!(
                sequence = in_header.sequence,
                "test fault: crashing on this frame"
            );
            std::process::abort();
        }
        if self
            .faults
            .holds
            .iter()
            .any(|h| h.sequence == in_header.sequence && h.point == HoldPoint::Loaned)
        {
            scribble(output);
            self.faults
                .maybe_hold(in_header.sequence, HoldPoint::Loaned);
        }
        self.faults.slow_down();
        self.inner.compute(in_header, input, out_header, output)
    }

    fn publishing(
        &mut self,
        header: &FrameHeader,
        output: &[<Self::Out as Hop>::Elem],
    ) -> Result<(), ComputeError> {
        self.inner.publishing(header, output)
    }
}

/// A [`FrameSource`] with the configured faults of the ingest stage (keyed by frame index).
pub struct FaultySource<S> {
    inner: S,
    faults: StageFaults,
}

impl<S> FaultySource<S> {
    /// Wraps `inner` with the ingest faults of `config`.
    pub fn new(config: &TestFaults, inner: S) -> Self {
        Self {
            inner,
            faults: config.for_stage(Stage::Ingest),
        }
    }
}

impl<S: FrameSource> FrameSource for FaultySource<S> {
    fn frame_count(&self) -> Option<u64> {
        self.inner.frame_count()
    }

    fn connect(
        &mut self,
        node: &flowssc_wire::IpcNode,
        transport: &flowssc_wire::TransportConfig,
    ) -> Result<Option<flowssc_stage::SourceListener>, flowssc_wire::WireError> {
        self.inner.connect(node, transport)
    }

    fn ready(&mut self, index: u64) -> Result<bool, flowssc_wire::WireError> {
        self.inner.ready(index)
    }

    fn acknowledged(&mut self, first_unfinished: u64) {
        self.inner.acknowledged(first_unfinished);
    }

    fn take_lost(&mut self) -> u64 {
        self.inner.take_lost()
    }

    fn image_len(&self, index: u64) -> usize {
        self.faults.maybe_hold(index, HoldPoint::Received);
        self.inner.image_len(index)
    }

    fn fill(
        &mut self,
        index: u64,
        header: &mut FrameHeader,
        image: &mut [<flowssc_wire::ImageHop as Hop>::Elem],
    ) -> Result<(), ComputeError> {
        if self
            .faults
            .holds
            .iter()
            .any(|h| h.sequence == index && h.point == HoldPoint::Loaned)
        {
            scribble(image);
            self.faults.maybe_hold(index, HoldPoint::Loaned);
        }
        self.faults.slow_down();
        self.inner.fill(index, header, image)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("flowssc-faults-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_hold_writes_the_pid_once_and_ends_on_release() {
        let dir = scratch("once");
        let marker = dir.join("m");
        let faults = TestFaults {
            holds: vec![Hold {
                stage: "refine".into(),
                sequence: 3,
                point: HoldPoint::Received,
                marker: marker.clone(),
                hold: Duration::from_secs(600),
            }],
            slow: vec![],
            crashes: vec![],
        };
        let f = faults.for_stage(Stage::Refine);
        assert!(faults.for_stage(Stage::Coarse).holds.is_empty());
        assert!(!f.maybe_hold(2, HoldPoint::Received));
        assert!(!f.maybe_hold(3, HoldPoint::Loaned));
        std::fs::write(release_path(&marker), b"").unwrap();
        assert!(f.maybe_hold(3, HoldPoint::Received));
        let pid = std::fs::read_to_string(&marker).unwrap();
        assert_eq!(pid, std::process::id().to_string());
        // The marker exists now: a replay of the same frame passes straight through.
        assert!(!f.maybe_hold(3, HoldPoint::Received));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn unknown_stage_names_are_refused_and_scribble_covers_half() {
        let faults = TestFaults {
            holds: vec![],
            slow: vec![Slow {
                stage: "refiner".into(),
                per_frame: Duration::ZERO,
            }],
            crashes: vec![],
        };
        let (field, msg) = faults.validate().unwrap_err();
        assert_eq!(field, "slow.stage");
        assert!(msg.contains("\"refiner\""), "{msg}");
        // Through a file: the error names the variable, the file and the field.
        let dir = scratch("file");
        let path = dir.join("faults.toml");
        faults.write(&path).unwrap();
        let err = TestFaults::from_file(&path).unwrap_err().to_string();
        assert!(
            err.contains(TEST_FAULTS_ENV) && err.contains("faults.toml"),
            "{err}"
        );
        assert!(err.contains("slow.stage"), "{err}");
        let good = TestFaults {
            holds: vec![],
            slow: vec![Slow {
                stage: "refine".into(),
                per_frame: Duration::from_millis(7),
            }],
            crashes: vec![Crash {
                stage: "decode".into(),
                sequence: 9,
            }],
        };
        good.write(&path).unwrap();
        assert_eq!(TestFaults::from_file(&path).unwrap(), good);
        let _ = std::fs::remove_dir_all(&dir);
        let mut v = [0f32; 4];
        scribble(&mut v);
        assert!(v[..2].iter().all(|x| x.to_bits() == 0xa5a5_a5a5));
        assert!(v[2..].iter().all(|&x| x == 0.0));
    }
}
