//! The ingest stage process: fills loaned images from a [`FrameSource`] and paces them.
//!
//! Dataset mode is lossless through credits: at most `flow.window` frames are in flight
//! (sent, not yet acknowledged on the progress service); after a stage restart (control event
//! REPLAY) or `flow.replay-after` without progress, the unacknowledged frames are sent again.
//! Live mode sends at `source.rate-hz` and never waits.

use std::time::{Duration, Instant};

use flowssc_wire::iceoryx2::prelude::*;
use flowssc_wire::{
    DropReason, FrameDone, FrameHeader, ImageHop, MessageReceiver, Stage, StageState,
    TensorPublisher, control_event, create_node, flags, now_ns, open_control, open_health,
    open_progress, open_tensor_service,
};

use crate::compute::{ComputeError, FrameSource};
use crate::config::{Mode, PipelineConfig};
use crate::health::HealthReporter;
use crate::process::{parent_is, supervisor_pid};
use crate::runtime::{StageError, StageExit, node_name, waitset_error};

/// Environment variable the supervisor sets for a restarted ingest: the first sequence number
/// decode has not published (what the progress service would say, were its history at hand).
/// Dataset mode resumes there, so frames decode already published are not sent again (iceoryx2 0.10 hands the progress history to a new subscriber only once decode's
/// publisher next sends or updates its connections, so a restarted ingest whose decode was
/// restarted too, and has acknowledged nothing yet, would otherwise start again at frame 0).
/// Live mode: a restarted ingest gets the first number no ingest published yet (sequence
/// numbers keep increasing and are never reused); a restarted coarse, refine or decode gets the
/// first number its predecessor did not publish: decode publishes only later ones, and the
/// range from there to its first frame vanished with the restart (counted as `restart`).
pub const RESUME_AT_ENV: &str = "FLOWSSC_RESUME_AT";

/// The resume point the supervisor passed, if any.
pub(crate) fn resume_hint() -> Option<u64> {
    std::env::var(RESUME_AT_ENV).ok()?.parse().ok()
}

/// Credit and replay bookkeeping of the ingest stage.
struct Ingest<'a, S: FrameSource> {
    source: S,
    publisher: &'a TensorPublisher<ImageHop>,
    progress: &'a MessageReceiver<FrameDone>,
    health: HealthReporter,
    dataset: bool,
    window: u64,
    frames: Option<u64>,
    checksum: bool,
    /// First sequence number not yet acknowledged.
    acked: u64,
    /// Next sequence number to send.
    next: u64,
    /// Highest sequence number sent so far plus one (frames below it re-sent are replays).
    sent_high: u64,
    /// Dataset mode under a supervisor: its run directory, holding the quarantine list.
    run_dir: Option<std::path::PathBuf>,
    /// The quarantined sequence numbers, as of the start or the last replay. A frame is only
    /// quarantined after crashing a stage, and the restarted stage's replay is the only way it
    /// is sent again, so the list is read then, never per frame.
    quarantined: std::collections::BTreeSet<u64>,
    last_progress: Instant,
}

impl<S: FrameSource> Ingest<'_, S> {
    fn read_progress(&mut self) -> Result<(), StageError> {
        let mut acked = self.acked;
        self.progress
            .drain(|done| acked = acked.max(done.sequence + 1))?;
        if acked > self.acked {
            self.acked = acked;
            self.next = self.next.max(acked);
            self.last_progress = Instant::now();
            self.source.acknowledged(acked);
        }
        Ok(())
    }

    /// The source's frame index of sequence number `seq` (a finite source plays in a loop).
    fn index_of(&self, seq: u64) -> u64 {
        match self.frames {
            Some(n) if n > 0 => seq % n,
            _ => seq,
        }
    }

    fn replay(&mut self, why: &str) {
        self.read_quarantine();
        if self.dataset && self.next > self.acked {
            tracing::info!(
                from = self.acked,
                to = self.next,
                "re-sending unfinished frames: {why}"
            );
            self.next = self.acked;
            self.last_progress = Instant::now();
        }
    }

    /// Re-reads the supervisor's quarantine list (dataset mode under a supervisor).
    fn read_quarantine(&mut self) {
        if let Some(dir) = self.run_dir.as_deref().filter(|_| self.dataset) {
            self.quarantined = crate::poison::read_poison(dir);
        }
    }

    fn may_send(&self) -> bool {
        let more = self.frames.is_none_or(|n| self.next < n);
        more && (!self.dataset || self.next - self.acked < self.window)
    }

    fn finished(&self) -> bool {
        match self.frames {
            Some(n) if self.dataset => self.acked >= n,
            Some(n) => self.next >= n,
            None => false,
        }
    }

    /// Sends up to `budget` frames the credits allow and the source has ready.
    fn pump(&mut self, budget: usize) -> Result<(), StageError> {
        for _ in 0..budget {
            if !self.may_send() {
                break;
            }
            let ready = self.source.ready(self.index_of(self.next));
            let lost = self.source.take_lost();
            if lost > 0 {
                self.health.count_dropped(DropReason::Overload, lost);
            }
            if !ready? {
                break;
            }
            self.send_next()?;
        }
        Ok(())
    }

    fn send_next(&mut self) -> Result<(), StageError> {
        let seq = self.next;
        let index = self.index_of(seq);
        self.health.begin_frame()?;
        let start = now_ns();
        // Live mode: no restart range in front of this frame (see `GapCounter`).
        let ack_floor = if self.dataset { self.acked } else { seq };
        let mut header = FrameHeader {
            sequence: seq,
            ack_floor,
            dtype: flowssc_wire::DType::F32 as u32,
            ..FrameHeader::default()
        };
        if self.quarantined.contains(&seq) {
            let err = ComputeError::new(
                index,
                DropReason::Poison,
                format!(
                    "sequence {seq}: quarantined, it crashed a stage supervisor.poison-after times"
                ),
            );
            header.frame_id = index;
            if seq < self.sent_high {
                header.flags |= flags::REPLAYED;
            }
            self.send_tombstone(header, &err)?;
            self.next += 1;
            self.sent_high = self.sent_high.max(self.next);
            return Ok(());
        }
        let loaned = self.publisher.loan(self.source.image_len(index));
        let filled = loaned
            .map_err(|e| ComputeError::new(index, DropReason::Transport, e.to_string()))
            .and_then(|mut sample| {
                self.source
                    .fill(index, &mut header, sample.payload_mut())
                    .map(|()| sample)
            });
        header.sequence = seq;
        header.ack_floor = ack_floor;
        header.stage_start_ns[Stage::Ingest.index()] = start;
        if seq < self.sent_high {
            header.flags |= flags::REPLAYED;
        }
        // A source that learns its end from its frames (an external producer's LAST).
        self.frames = self.frames.or(self.source.frame_count());
        if self.frames.is_some_and(|n| index + 1 == n) {
            header.flags |= flags::LAST;
        }
        match filled {
            Ok(mut sample) => {
                header.stage_end_ns[Stage::Ingest.index()] = now_ns();
                if self.checksum {
                    header.seal_checksum(bytemuck::cast_slice(sample.payload()));
                }
                *sample.user_header_mut() = header;
                self.publisher.send(sample)?;
                self.health.published(seq, false, header.capture_ns)?;
            }
            Err(err) => self.send_tombstone(header, &err)?,
        }
        self.next += 1;
        self.sent_high = self.sent_high.max(self.next);
        Ok(())
    }

    /// Sends the header-only tombstone of a frame the source could not fill, so the frame is
    /// accounted for downstream (and acknowledged, so dataset mode does not wait for it).
    fn send_tombstone(
        &mut self,
        mut header: FrameHeader,
        err: &ComputeError,
    ) -> Result<(), StageError> {
        let first_time = !header.has_flag(flags::REPLAYED);
        tracing::warn!(seq = header.sequence, reason = %err.reason, "frame dropped: {err}");
        if header.frame_id == 0 {
            header.frame_id = err.frame_id;
        }
        header.mark_dropped(err.reason);
        header.stage_end_ns[Stage::Ingest.index()] = now_ns();
        let mut sample = self.publisher.loan(0)?;
        *sample.user_header_mut() = header;
        self.publisher.send(sample)?;
        self.health.count_tombstone(err.reason);
        // A replayed frame's drop was counted when it was first sent.
        self.health.mark_sequence(header.sequence);
        if first_time {
            self.health.dropped(err.reason)?;
        } else {
            self.health.forwarded(header.sequence)?;
        }
        Ok(())
    }
}

/// Runs the ingest stage until the source is exhausted (and, in dataset mode, every frame is
/// acknowledged), SIGTERM/SIGINT, or the supervisor's death. A restarted ingest resumes after
/// the last acknowledged frame: the later of the progress service's history and the
/// supervisor's [`RESUME_AT_ENV`] hint.
pub fn run_ingest<S: FrameSource>(
    config: &PipelineConfig,
    source: S,
) -> Result<StageExit, StageError> {
    let stage = Stage::Ingest;
    let transport = &config.transport;
    let supervisor = supervisor_pid();
    let node = create_node(transport, &node_name(stage))?;
    let image = open_tensor_service::<ImageHop>(&node, transport)?;
    let publisher = image.publisher()?;
    let progress = open_progress(&node, transport)?.receiver()?;
    let control = open_control(&node, transport)?;
    let control_listener = control
        .listener_builder()
        .create()
        .map_err(|e| waitset_error(stage, e))?;
    let health = HealthReporter::new(open_health(&node, transport)?.sender()?, stage);
    let mut source = source;
    let source_listener = source.connect(&node, transport)?;
    let frames = source.frame_count().or(match config.source.frames {
        0 => None,
        n => Some(n),
    });
    let mut ingest = Ingest {
        source,
        publisher: &publisher,
        progress: &progress,
        health,
        dataset: config.mode == Mode::Dataset,
        window: config.flow.window as u64,
        frames,
        checksum: config.flow.checksum,
        run_dir: crate::claim::run_dir_from_env(),
        quarantined: Default::default(),
        acked: 0,
        next: 0,
        sent_high: 0,
        last_progress: Instant::now(),
    };
    ingest.read_progress()?;
    // The progress history may not be handed over yet (see RESUME_AT_ENV).
    if let Some(seq) = resume_hint().filter(|&s| s > ingest.acked) {
        ingest.acked = seq;
        ingest.next = ingest.next.max(seq);
    }
    ingest.source.acknowledged(ingest.acked);
    ingest.sent_high = ingest.next;
    // A restarted ingest honours the frames quarantined before it started.
    ingest.read_quarantine();

    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| waitset_error(stage, e))?;
    let progress_guard = waitset
        .attach_notification(progress.listener())
        .map_err(|e| waitset_error(stage, e))?;
    let control_guard = waitset
        .attach_notification(&control_listener)
        .map_err(|e| waitset_error(stage, e))?;
    let source_guard = source_listener
        .as_ref()
        .map(|l| waitset.attach_notification(l))
        .transpose()
        .map_err(|e| waitset_error(stage, e))?;
    let tick_guard = waitset
        .attach_interval(config.flow.heartbeat_interval)
        .map_err(|e| waitset_error(stage, e))?;
    let rate = config.source.rate_hz;
    let pace_guard = if rate > 0.0 {
        let period = Duration::from_secs_f64(1.0 / rate);
        Some(
            waitset
                .attach_interval(period)
                .map_err(|e| waitset_error(stage, e))?,
        )
    } else {
        None
    };
    // Without a rate, send whatever the credits allow after every event.
    let budget = if pace_guard.is_some() { 0 } else { usize::MAX };
    ingest.health.send(StageState::Ready)?;
    tracing::info!(%stage, pid = std::process::id(), resume_at = ingest.next, "stage ready");
    ingest.pump(budget)?;

    let replay_after = config.flow.replay_after;
    let mut failure = None;
    let mut exit = StageExit::Terminated;
    let outcome = flowssc_wire::run_event_loop(&waitset, |id| {
        let step = (|| -> Result<(), StageError> {
            if id.has_event_from(&progress_guard) {
                ingest.read_progress()?;
            } else if id.has_event_from(&control_guard) {
                let mut replay = false;
                control_listener
                    .try_wait(|ev| replay |= ev.id.as_value() == control_event::REPLAY)
                    .map_err(|e| waitset_error(stage, e))?;
                if replay {
                    ingest.replay("a stage was restarted");
                }
            } else if id.has_event_from(&tick_guard) {
                ingest.read_progress()?;
                if ingest.last_progress.elapsed() > replay_after {
                    ingest.replay("no progress within flow.replay-after");
                }
                ingest.health.send(StageState::Ready)?;
            } else if pace_guard.as_ref().is_some_and(|g| id.has_event_from(g)) {
                ingest.pump(1)?;
            } else if let Some(listener) = source_listener
                .as_ref()
                .filter(|_| source_guard.as_ref().is_some_and(|g| id.has_event_from(g)))
            {
                // A frame arrived (or its producer died): the pump below takes what is there.
                listener
                    .try_wait(|_| {})
                    .map_err(|e| waitset_error(stage, e))?;
            }
            ingest.pump(budget)
        })();
        if let Err(e) = step {
            failure = Some(e);
            return CallbackProgression::Stop;
        }
        if supervisor.is_some_and(|pid| !parent_is(pid)) {
            exit = StageExit::Orphaned;
            return CallbackProgression::Stop;
        }
        if ingest.finished() {
            exit = StageExit::Finished;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    if let Some(e) = failure {
        return Err(e);
    }
    outcome.map_err(|e| waitset_error(stage, e))?;
    let state = if exit == StageExit::Finished {
        StageState::Finished
    } else {
        StageState::Stopping
    };
    let _ = ingest.health.send(state);
    let beat = ingest.health.current();
    tracing::info!(%stage, frames_out = beat.frames_out, dropped = beat.frames_dropped(), ?exit, "stage stopped");
    Ok(exit)
}
