//! The loop of a transform stage process (coarse, refine, decode): block on the input's
//! wake-up, receive in place, compute straight into the loaned output, send, notify; heartbeat
//! on an interval; exit on SIGTERM/SIGINT or when the supervisor is gone.

use flowssc_wire::iceoryx2::prelude::*;
use std::time::Duration;

use flowssc_wire::{
    CoarseHop, DropReason, FrameDone, FrameHeader, Hop, MessageSender, Stage, StageState,
    TensorPublisher, TensorSubscriber, WireError, create_node, flags, now_ns, open_health,
    open_progress, open_tensor_service,
};

use crate::admit::{Admission, HeaderFault};
use crate::claim::OutputClaim;
use crate::compute::{ComputeError, StageCompute};
use crate::config::{Mode, PipelineConfig};
use crate::degrade::DecodeClaim;
use crate::degrade::Fallback;
use crate::health::HealthReporter;
use crate::order::{GapCounter, OrderGate};
use crate::process::{ProcessError, parent_is, supervisor_pid};

/// Why a stage process stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageExit {
    /// SIGTERM or SIGINT.
    Terminated,
    /// The supervisor that started this stage is gone.
    Orphaned,
    /// A finite source delivered every frame and saw each completed.
    Finished,
}

/// Failures that end a stage process (a bad frame does not: it is dropped and counted).
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// Transport failure.
    #[error(transparent)]
    Wire(#[from] WireError),
    /// Process set-up failure.
    #[error(transparent)]
    Process(#[from] ProcessError),
    /// The output claim file (see `claim.rs`).
    #[error(transparent)]
    Claim(#[from] crate::claim::ClaimError),
    /// WaitSet failure.
    #[error("stage {stage}: wait set: {detail}")]
    WaitSet {
        /// The stage.
        stage: Stage,
        /// iceoryx2's error.
        detail: String,
    },
    /// Dataset mode: the output file system refuses writes (full, read-only), so every later
    /// frame would be dropped the same way; the stage exits with [`STAGE_EXIT_OUTPUT_REFUSED`]
    /// and the supervisor stops the run.
    #[error("stage {stage}: the output file system refuses writes: {cause}")]
    OutputRefused {
        /// The stage.
        stage: Stage,
        /// The failed write, naming the file and the cause.
        #[source]
        cause: crate::Cause,
    },
}

/// Exit status of a stage process whose output file system refuses writes
/// ([`StageError::OutputRefused`]): the supervisor does not restart it but stops the run
/// (74 is `EX_IOERR` of sysexits.h).
pub const STAGE_EXIT_OUTPUT_REFUSED: i32 = 74;

/// The iceoryx2 node name of a stage process, e.g. `flowssc-coarse`.
pub fn node_name(stage: Stage) -> String {
    format!("flowssc-{stage}")
}

/// A WaitSet failure of `stage` as a stage error (the detail is iceoryx2's debug text).
pub fn waitset_error(stage: Stage, e: impl core::fmt::Debug) -> StageError {
    StageError::WaitSet {
        stage,
        detail: format!("{e:?}"),
    }
}

/// Per-frame state of a transform stage.
pub(crate) struct Transform<'a, C: StageCompute> {
    pub(crate) stage: Stage,
    pub(crate) compute: C,
    pub(crate) subscriber: &'a TensorSubscriber<C::In>,
    pub(crate) publisher: &'a TensorPublisher<C::Out>,
    pub(crate) progress: Option<MessageSender<FrameDone>>,
    pub(crate) health: HealthReporter,
    pub(crate) ordered: bool,
    /// Live mode before the last stage: a frame with a newer one queued behind it is stale and
    /// skipped unread (the last stage counts the gap as overload), so a stage that fell behind
    /// catches up at once instead of working through its queue of old frames.
    pub(crate) skip_stale: bool,
    /// Live mode at the last stage: publish increasing sequence numbers only, count the gaps.
    pub(crate) live_out: bool,
    pub(crate) checksum: bool,
    /// What the input hop accepts (checked before the payload is touched).
    pub(crate) admission: Admission,
    pub(crate) gate: OrderGate,
    pub(crate) gaps: GapCounter,
    /// Last sequence number published (live mode at the last stage).
    pub(crate) live_last: Option<u64>,
    /// Live mode, a restarted coarse or refine: the first sequence number its predecessor did
    /// not publish, marked on its first frame as the start of the range the restart vanished.
    pub(crate) restart_from: Option<u64>,
    /// The deadline fallback (live mode at the last stage with `flow.frame-deadline`).
    pub(crate) fallback: Option<Fallback<'a>>,
    /// The output claim shared with the supervisor's standby (same condition).
    pub(crate) claim: Option<DecodeClaim>,
}

impl<C: StageCompute> Transform<'_, C> {
    /// Processes every queued input sample.
    fn drain(&mut self) -> Result<(), StageError> {
        self.subscriber.clear_events()?;
        // Each frame's heartbeat (which counts it) goes out before the wake-up of its consumers.
        while self.process_one()? {
            self.publisher.wake()?;
        }
        self.publisher.wake()?;
        Ok(())
    }

    /// Processes one queued sample; `false` when none was queued.
    fn process_one(&mut self) -> Result<bool, StageError> {
        let sample = if self.skip_stale {
            let Some(newest) = self.subscriber.receive_newest()? else {
                return Ok(false);
            };
            if newest.skipped > 0 {
                let seq = newest.sample.user_header().sequence;
                tracing::debug!(stage = %self.stage, seq, skipped = newest.skipped, "stale frames skipped");
            }
            newest.sample
        } else {
            let Some(sample) = self.subscriber.receive()? else {
                return Ok(false);
            };
            sample
        };
        let input = *sample.user_header();
        let refused = self
            .admission
            .check(
                &input,
                bytemuck::cast_slice(sample.payload()),
                sample.payload().len(),
            )
            .err();
        if let Some(HeaderFault::Sequence(_)) = refused {
            // No tombstone: its sequence number would poison every gap count downstream.
            drop(sample);
            tracing::warn!(stage = %self.stage, seq = input.sequence, "frame refused: {}", HeaderFault::Sequence(input.sequence));
            self.health.dropped(DropReason::BadHeader)?;
            return Ok(true);
        }
        // Frames refine lost before this one go out DEGRADED first, keeping the order (this
        // one too, when its own deadline has passed). `degrade_due` also catches up with what
        // the supervisor's standby published.
        self.degrade_due(Some(input.sequence))?;
        if self.live_out && self.live_last.is_some_and(|last| input.sequence <= last) {
            drop(sample);
            let late = match &mut self.fallback {
                Some(fallback) => {
                    fallback.release_through(input.sequence);
                    !input.is_dropped() && fallback.was_degraded(input.sequence)
                }
                None => false,
            };
            if late {
                // Its DEGRADED fallback already went out.
                tracing::debug!(seq = input.sequence, "late result dropped");
                self.health.dropped(DropReason::Late)?;
            } else {
                // A newer frame went out first (this one is counted as a gap) or a duplicate.
                tracing::debug!(seq = input.sequence, "stale frame refused");
                self.health.idle()?;
            }
            return Ok(true);
        }
        if self.ordered && !self.gate.admits(input.sequence, input.ack_floor) {
            tracing::debug!(stage = %self.stage, seq = input.sequence, "out-of-order frame refused (awaiting re-send)");
            // An already published frame means the sender lost track (e.g. a restarted ingest
            // that got no history yet): acknowledge the last published frame again.
            if let (Some(last), Some(progress)) = (self.gate.last(), &self.progress)
                && input.sequence <= last
            {
                progress.send(FrameDone {
                    sequence: last,
                    ..FrameDone::default()
                })?;
            }
            self.health.idle()?;
            return Ok(true);
        }
        if self.live_out && !self.reserve_output(input.sequence) {
            drop(sample);
            self.health.dropped(DropReason::Late)?;
            return Ok(true);
        }
        self.health.begin_frame()?;
        let index = self.stage.index();
        let mut header = FrameHeader::derive_from(&input);
        header.stage_start_ns[index] = now_ns();
        header.dtype = <C::Out as Hop>::DTYPE as u32;
        self.mark_restart(&mut header);
        self.account_gap(&header)?;
        if let Some(fault) = refused {
            drop(sample);
            let reason = fault.reason();
            tracing::warn!(stage = %self.stage, seq = input.sequence, %reason, "frame refused: {fault}");
            header.mark_dropped(reason);
            let sent = self.send_tombstone(&mut header)?;
            self.health.dropped(reason)?;
            if sent {
                self.finish(&header)?;
            }
            return Ok(true);
        }
        if input.is_dropped() {
            // Dropped upstream: forward the tombstone without computing.
            drop(sample);
            let sent = self.send_tombstone(&mut header)?;
            self.health.forwarded(input.sequence)?;
            if sent {
                self.finish(&header)?;
            }
            return Ok(true);
        }
        let computed = self.compute.output_len(&input).and_then(|len| {
            let mut out = self
                .publisher
                .loan(len)
                .map_err(|e| ComputeError::of_frame(&input, DropReason::Transport, e))?;
            self.compute
                .compute(&input, sample.payload(), &mut header, out.payload_mut())?;
            Ok(out)
        });
        drop(sample);
        let mut out = match computed {
            Ok(out) => out,
            Err(err) => {
                tracing::warn!(stage = %self.stage, seq = input.sequence, reason = %err.reason, "frame dropped: {err}");
                header.mark_dropped(err.reason);
                let sent = self.send_tombstone(&mut header)?;
                self.health.dropped(err.reason)?;
                if sent {
                    self.finish(&header)?;
                }
                return Ok(true);
            }
        };
        header.stage_end_ns[index] = now_ns();
        if self.checksum {
            header.seal_checksum(bytemuck::cast_slice(out.payload()));
        }
        if self.live_out && !self.claim_at_send(input.sequence) {
            drop(out);
            self.health.dropped(DropReason::Late)?;
            return Ok(true);
        }
        if let Err(err) = self.pass_on(&header, out.payload()) {
            // Its output file could not be written: the frame is not out.
            drop(out);
            return self.drop_unwritten(header, err);
        }
        *out.user_header_mut() = header;
        self.publisher.send_quiet(out)?;
        // Counters first: the acknowledgement may end the run (the supervisor's report reads
        // the heartbeats).
        self.health.published(
            input.sequence,
            header.has_flag(flags::DEGRADED),
            header.capture_ns,
        )?;
        self.finish(&header)?;
        Ok(true)
    }

    /// A frame whose output could not be written ([`StageCompute::publishing`] failed: a full
    /// or read-only disk): it goes out as a tombstone with the failure's reason
    /// ([`DropReason::Write`]) and is counted dropped, never as a frame out.
    pub(crate) fn drop_unwritten(
        &mut self,
        mut header: FrameHeader,
        err: ComputeError,
    ) -> Result<bool, StageError> {
        let reason = match err.reason {
            DropReason::None => DropReason::Write,
            other => other,
        };
        tracing::warn!(stage = %self.stage, seq = header.sequence, %reason, "frame dropped: {}", err.cause);
        header.mark_dropped(reason);
        let sent = self.send_tombstone(&mut header)?;
        self.health.dropped(reason)?;
        if sent {
            self.finish(&header)?;
        }
        if err.stops_run && self.ordered {
            return Err(StageError::OutputRefused {
                stage: self.stage,
                cause: err.cause,
            });
        }
        Ok(true)
    }

    /// Publishes the header-only tombstone of a dropped frame (payload length 0), so later
    /// stages and the output's consumers still see its sequence number; `false` when no
    /// sample could be loaned (counted as a transport drop).
    pub(crate) fn send_tombstone(&mut self, header: &mut FrameHeader) -> Result<bool, StageError> {
        header.stage_end_ns[self.stage.index()] = now_ns();
        if self.live_out && !self.claim_at_send(header.sequence) {
            // The supervisor's standby published this frame meanwhile.
            return Ok(false);
        }
        if let Err(e) = self.pass_on(header, &[]) {
            // The frame is dropped either way; only its manifest row is missing.
            tracing::warn!(stage = %self.stage, seq = header.sequence, "{e}");
        }
        match self.publisher.loan(0) {
            Ok(mut out) => {
                *out.user_header_mut() = *header;
                self.publisher.send_quiet(out)?;
                self.health.count_tombstone(header.reason());
                Ok(true)
            }
            // Nothing goes downstream; dataset mode recovers through ingest's replay.
            Err(e) => {
                tracing::warn!(stage = %self.stage, seq = header.sequence, "cannot send the tombstone: {e}");
                self.health.count_dropped(DropReason::Transport, 1);
                Ok(false)
            }
        }
    }

    /// Bookkeeping after a frame (grid, DEGRADED grid or tombstone) went out: the order gate
    /// (dataset mode), the gap count and fallback release (live mode) and, at the last stage,
    /// the acknowledgement on the progress service.
    pub(crate) fn finish(&mut self, header: &FrameHeader) -> Result<(), StageError> {
        if self.ordered {
            self.gate.published(header.sequence);
        }
        if self.live_out {
            // Its gap was accounted before it went out (`account_gap`).
            self.live_last = Some(header.sequence);
            if let Some(fallback) = &mut self.fallback {
                fallback.release_through(header.sequence);
            }
        }
        if let Some(progress) = &self.progress {
            progress.send(FrameDone {
                sequence: header.sequence,
                frame_id: header.frame_id,
                flags: header.flags,
                drop_reason: header.drop_reason,
            })?;
        }
        Ok(())
    }
}

/// Runs a transform stage until SIGTERM/SIGINT or the supervisor's death. The last stage
/// (decode) also acknowledges each output on the progress service and, in dataset mode,
/// publishes strictly in sequence order.
pub fn run_transform<C: StageCompute>(
    config: &PipelineConfig,
    stage: Stage,
    compute: C,
) -> Result<StageExit, StageError> {
    let transport = &config.transport;
    let supervisor = supervisor_pid();
    let node = create_node(transport, &node_name(stage))?;
    let input = open_tensor_service::<C::In>(&node, transport)?;
    let output = open_tensor_service::<C::Out>(&node, transport)?;
    let subscriber = input.subscriber()?;
    let publisher = output.publisher()?;
    let last = stage == Stage::Decode;
    let progress = if last {
        Some(open_progress(&node, transport)?.sender()?)
    } else {
        None
    };
    let health = HealthReporter::new(open_health(&node, transport)?.sender()?, stage);
    let deadline = config.flow.frame_deadline;
    let coarse = if last && config.mode == Mode::Live && !deadline.is_zero() {
        Some(open_tensor_service::<CoarseHop>(&node, transport)?)
    } else {
        None
    };
    let coarse_subscriber = match &coarse {
        Some(service) => Some(service.subscriber()?),
        None => None,
    };
    let fallback = coarse_subscriber
        .as_ref()
        .map(|sub| Fallback::new(sub, transport.coarse.max_borrowed, deadline));
    let live_resume = (config.mode == Mode::Live)
        .then(crate::ingest::resume_hint)
        .flatten();
    let admission = Admission {
        dtype: <C::In as Hop>::DTYPE,
        max_len: <C::In as Hop>::qos(transport).max_len,
        model_id: compute.input_model_id(),
        checksum_required: config.flow.checksum,
    };
    let mut transform = Transform {
        stage,
        compute,
        subscriber: &subscriber,
        publisher: &publisher,
        progress,
        health,
        ordered: last && config.mode == Mode::Dataset,
        skip_stale: !last && config.mode == Mode::Live,
        live_out: last && config.mode == Mode::Live,
        checksum: config.flow.checksum,
        admission,
        gate: OrderGate::default(),
        // A restarted stage in live mode continues after its predecessor's last frame.
        gaps: live_resume
            .filter(|_| last)
            .map_or_else(GapCounter::default, GapCounter::resumed),
        live_last: live_resume
            .filter(|_| last)
            .and_then(|next| next.checked_sub(1)),
        restart_from: live_resume.filter(|_| !last),
        claim: match &fallback {
            Some(_) => match crate::claim::run_dir_from_env() {
                Some(dir) => OutputClaim::open(&dir)?.map(DecodeClaim::new),
                None => None,
            },
            None => None,
        },
        fallback,
    };

    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| waitset_error(stage, e))?;
    let input_guard = waitset
        .attach_notification(subscriber.listener())
        .map_err(|e| waitset_error(stage, e))?;
    let tick_guard = waitset
        .attach_interval(config.flow.heartbeat_interval)
        .map_err(|e| waitset_error(stage, e))?;
    // The fallback wakes on new coarse samples and, a few times per deadline, to check it.
    let (coarse_guard, deadline_guard) = match &coarse_subscriber {
        Some(sub) => (
            Some(
                waitset
                    .attach_notification(sub.listener())
                    .map_err(|e| waitset_error(stage, e))?,
            ),
            Some(
                waitset
                    .attach_interval((deadline / 4).max(Duration::from_millis(1)))
                    .map_err(|e| waitset_error(stage, e))?,
            ),
        ),
        None => (None, None),
    };
    let is = |guard: &Option<WaitSetGuard<'_, '_, ipc::Service>>,
              id: &WaitSetAttachmentId<ipc::Service>| {
        guard.as_ref().is_some_and(|g| id.has_event_from(g))
    };
    transform.health.send(StageState::Ready)?;
    tracing::info!(%stage, pid = std::process::id(), "stage ready");
    // Samples sent before the listener existed have no wake-up of their own.
    transform.drain()?;

    let mut failure = None;
    let mut orphaned = false;
    let outcome = flowssc_wire::run_event_loop(&waitset, |id| {
        let step = if id.has_event_from(&input_guard) {
            transform.drain()
        } else if is(&coarse_guard, &id) || is(&deadline_guard, &id) {
            transform
                .degrade_due(None)
                .and_then(|()| transform.publisher.wake().map_err(StageError::from))
        } else if id.has_event_from(&tick_guard) {
            if supervisor.is_some_and(|pid| !parent_is(pid)) {
                orphaned = true;
                return CallbackProgression::Stop;
            }
            // A late acknowledgement reader gets the last one within a heartbeat.
            let history = match &transform.progress {
                Some(progress) => progress.update_connections(),
                None => Ok(()),
            };
            history
                .and_then(|()| transform.health.send(StageState::Ready))
                .map_err(StageError::from)
        } else {
            Ok(())
        };
        match step {
            Ok(()) => CallbackProgression::Continue,
            Err(e) => {
                failure = Some(e);
                CallbackProgression::Stop
            }
        }
    });
    let _ = transform.health.send(StageState::Stopping);
    if let Some(e) = failure {
        return Err(e);
    }
    outcome.map_err(|e| waitset_error(stage, e))?;
    let beat = transform.health.current();
    tracing::info!(%stage, frames_out = beat.frames_out, dropped = beat.frames_dropped(), "stage stopped");
    Ok(if orphaned {
        StageExit::Orphaned
    } else {
        StageExit::Terminated
    })
}
