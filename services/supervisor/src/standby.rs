//! The supervisor's standby output publisher (live mode with `flow.frame-deadline`): decode's own
//! deadline fallback (`degrade.rs`) cannot run while decode itself is stalled (SIGSTOP, a hung
//! kernel) or dead and restarting. The standby subscribes to the coarse service all along and
//! holds the frames nobody claimed yet, borrowed in place, like decode's fallback. While decode
//! has been silent (no heartbeat) for longer than `flow.frame-deadline` +
//! `flow.heartbeat-interval`, it publishes the held frames, then each coarse frame as it
//! arrives, on the output service as that frame's coarse labels flagged DEGRADED (a DROPPED
//! tombstone stays a tombstone).
//!
//! No sequence number goes out twice: the standby and decode each claim a frame's sequence
//! number before publishing it ([`OutputClaim`]); only numbers above every earlier claim can be
//! won, so a decode that resumes (SIGCONT) or restarts continues after what the standby
//! published and drops its own results for those frames as `late`.
//!
//! The standby reports what it publishes like a decode process would: heartbeats of stage
//! decode from the supervisor's pid (DEGRADED grids in `frames_out`, tombstones by reason), so
//! the run report's decode row and totals, and a soak's accounting, include its frames. A
//! number its claim skipped goes out as a tombstone with the reason of the frame after it
//! ([`Gap::split`]): `restart` from that frame's restart hint on (lost inside a restarted
//! stage), `overload` before it (superseded while the standby held other frames).
//!
//! The one copy on this fault path: the coarse payload into the output loan (the coarse chunk
//! belongs to the coarse publisher; the output must be a labels sample).

use std::time::Duration;

use flowssc_wire::iceoryx2::port::listener::Listener;
use flowssc_wire::iceoryx2::prelude::*;
use flowssc_wire::{
    CoarseHop, DropReason, FrameHeader, Heartbeat, Hop, IpcNode, LabelsHop, MessageService, Stage,
    TensorPublisher, TensorSample, TensorService, TensorSubscriber, WireError, flags, now_ns,
    open_health, open_tensor_service,
};

use flowssc_stage::{
    Admission, Fallback, Gap, HeaderFault, HealthReporter, Mode, OutputClaim, PipelineConfig,
    StageError, StandbySink, UNKNOWN_FRAME_ID, bounded_gap,
};

/// The standby's iceoryx2 ports (the WaitSet borrows its listener while the standby runs).
pub(crate) struct StandbyPorts {
    coarse: TensorSubscriber<CoarseHop>,
    _coarse_service: TensorService<CoarseHop>,
    labels: TensorService<LabelsHop>,
    health: MessageService<Heartbeat>,
    claim: OutputClaim,
}

impl StandbyPorts {
    /// The ports of a live pipeline with a frame deadline (`None` otherwise). Creates the
    /// output claim file in `run_dir`, so call it before any stage starts.
    pub(crate) fn open(
        node: &IpcNode,
        config: &PipelineConfig,
        run_dir: &std::path::Path,
    ) -> Result<Option<Self>, StageError> {
        if config.mode != Mode::Live || config.flow.frame_deadline.is_zero() {
            return Ok(None);
        }
        let transport = &config.transport;
        let claim = OutputClaim::create(run_dir)?;
        let coarse_service = open_tensor_service::<CoarseHop>(node, transport)?;
        Ok(Some(Self {
            coarse: coarse_service.subscriber()?,
            _coarse_service: coarse_service,
            labels: open_tensor_service::<LabelsHop>(node, transport)?,
            health: open_health(node, transport)?,
            claim,
        }))
    }

    /// The coarse service's wake-up listener (attach it to the supervisor's WaitSet).
    pub(crate) fn listener(&self) -> &Listener<ipc::Service> {
        self.coarse.listener()
    }
}

/// The standby publisher of one supervisor.
pub(crate) struct Standby<'a> {
    ports: &'a StandbyPorts,
    /// Coarse samples not claimed yet, held in place (at most `transport.coarse.max-borrowed`
    /// minus one), so the frames that arrived while decode's silence was not yet conclusive
    /// go out too.
    held: Fallback<'a>,
    /// Created on first use (a healthy pipeline never needs it).
    publisher: Option<TensorPublisher<LabelsHop>>,
    checksum: bool,
    /// What the standby accepts from the coarse hop (the same checks as a stage's input).
    admission: Admission,
    /// How long decode must be silent before the standby publishes.
    silence: Duration,
    /// Its counters as decode's, and their heartbeat sender: created with the publisher.
    health: Option<HealthReporter>,
    sink: Option<Box<dyn StandbySink>>,
}

impl<'a> Standby<'a> {
    /// The standby over `ports`, publishing once decode is silent for longer than
    /// `flow.frame-deadline` + `flow.heartbeat-interval`.
    /// Each frame is also handed to `sink`, if any.
    pub(crate) fn new(
        ports: &'a StandbyPorts,
        config: &PipelineConfig,
        sink: Option<Box<dyn StandbySink>>,
    ) -> Self {
        Self {
            ports,
            held: Fallback::new(
                &ports.coarse,
                config.transport.coarse.max_borrowed,
                config.flow.frame_deadline,
            ),
            publisher: None,
            checksum: config.flow.checksum,
            admission: Admission {
                dtype: <CoarseHop as Hop>::DTYPE,
                max_len: config
                    .transport
                    .coarse
                    .max_len
                    .min(config.transport.labels.max_len),
                model_id: None,
                checksum_required: config.flow.checksum,
            },
            silence: config.flow.frame_deadline + config.flow.heartbeat_interval,
            health: None,
            sink,
        }
    }

    /// While decode is heard from (silent no longer than the standby's bound), takes the
    /// queued coarse frames in and lets go of those already claimed. While it is not, publishes
    /// DEGRADED what it holds, oldest first, then each coarse frame as it arrives: none waits
    /// for its deadline (decode is already past it, and a waiting frame would be let go for a
    /// newer one once the hold is full).
    pub(crate) fn poll(&mut self, decode_silent_for: Duration) -> Result<(), WireError> {
        let ports = self.ports;
        let claimed = ports.claim.next().checked_sub(1);
        if decode_silent_for <= self.silence {
            self.held.take_in(claimed)?;
            if let Some(last) = claimed {
                self.held.release_through(last);
            }
            return Ok(());
        }
        if let Some(last) = claimed {
            self.held.release_through(last);
        }
        while let Some(sample) = self
            .held
            .next_due(Some(u64::MAX), std::time::Instant::now())
        {
            self.publish_claimed(&sample, decode_silent_for)?;
        }
        ports.coarse.clear_events()?;
        while let Some(sample) = ports.coarse.receive()? {
            self.publish_claimed(&sample, decode_silent_for)?;
        }
        Ok(())
    }

    /// Publishes `sample`'s frame if the standby wins its sequence number, after a tombstone
    /// for each number the claim skipped.
    fn publish_claimed(
        &mut self,
        sample: &TensorSample<CoarseHop>,
        silent: Duration,
    ) -> Result<(), WireError> {
        let input = *sample.user_header();
        let refused = self
            .admission
            .check(&input, sample.payload(), sample.payload().len())
            .err();
        if let Some(fault @ HeaderFault::Sequence(_)) = &refused {
            tracing::warn!(
                seq = input.sequence,
                "standby: coarse frame refused: {fault}"
            );
            return Ok(());
        }
        if let Some(first_skipped) = self.ports.claim.claim(input.sequence) {
            let gap = Gap::split(first_skipped..input.sequence, input.ack_floor);
            for (range, reason) in [
                (gap.overload, DropReason::Overload),
                (gap.restart, DropReason::Restart),
            ] {
                let (counted_only, published) = bounded_gap(range);
                if counted_only > 0 {
                    self.publisher(silent)?;
                    self.health().count_dropped(reason, counted_only);
                    tracing::warn!(%reason, "standby: {counted_only} skipped sequence numbers counted without tombstones");
                }
                for sequence in published {
                    self.publish_vanished(&input, sequence, reason, silent)?;
                }
            }
            if let Some(fault) = refused {
                tracing::warn!(seq = input.sequence, reason = %fault.reason(), "standby: coarse frame refused: {fault}");
                let mut header = FrameHeader::derive_from(&input);
                header.dtype = <LabelsHop as Hop>::DTYPE as u32;
                header.mark_dropped(fault.reason());
                return self.publish_tombstone(header, silent);
            }
            self.publish(sample, silent)?;
        }
        Ok(())
    }

    /// The output publisher (and the heartbeat sender of the standby's counters), created on
    /// first use.
    fn publisher(&mut self, silent: Duration) -> Result<&TensorPublisher<LabelsHop>, WireError> {
        if self.publisher.is_none() {
            tracing::warn!(
                ?silent,
                "decode is silent past the frame deadline: the supervisor's standby publishes DEGRADED coarse frames"
            );
            let sender = self.ports.health.sender()?;
            self.health = Some(HealthReporter::new(sender, Stage::Decode));
            self.publisher = Some(self.ports.labels.publisher()?);
        }
        Ok(self.publisher.as_ref().expect("created above"))
    }

    /// The standby's counters as decode's (`None` before it published anything).
    pub(crate) fn counters(&self) -> Option<Heartbeat> {
        self.health.as_ref().map(|h| *h.current())
    }

    /// The standby's counters, created with the publisher.
    fn health(&mut self) -> &mut HealthReporter {
        self.health.as_mut().expect("created with the publisher")
    }

    /// Publishes the tombstone of `sequence`, a number the standby's claim skipped (it never
    /// reached the standby: lost inside a restarted stage, `restart`; or superseded by
    /// latest-frame-wins overflow or a frame its hold let go, `overload`), so every sequence
    /// number still goes out once.
    fn publish_vanished(
        &mut self,
        next: &FrameHeader,
        sequence: u64,
        reason: DropReason,
        silent: Duration,
    ) -> Result<(), WireError> {
        let mut header = FrameHeader {
            frame_id: UNKNOWN_FRAME_ID,
            sequence,
            ack_floor: sequence,
            scene: next.scene,
            dtype: <LabelsHop as Hop>::DTYPE as u32,
            model_id: next.model_id,
            ..FrameHeader::default()
        };
        header.mark_dropped(reason);
        header.stage_end_ns[Stage::Decode.index()] = now_ns();
        self.send_tombstone(header, silent)
    }

    /// Publishes a claimed coarse frame as the output: its labels flagged DEGRADED, or its
    /// tombstone.
    fn publish(
        &mut self,
        coarse: &TensorSample<CoarseHop>,
        silent: Duration,
    ) -> Result<(), WireError> {
        self.publisher(silent)?;
        let publisher = self.publisher.as_ref().expect("created above");
        let input = *coarse.user_header();
        let index = Stage::Decode.index();
        let mut header = FrameHeader::derive_from(&input);
        header.stage_start_ns[index] = now_ns();
        header.dtype = <LabelsHop as Hop>::DTYPE as u32;
        let bytes = coarse.payload();
        let len = if input.is_dropped() { 0 } else { bytes.len() };
        let mut out = publisher.loan(len)?;
        if !input.is_dropped() {
            out.payload_mut().copy_from_slice(bytes);
            (header.shape, header.rank) = (input.shape, input.rank);
            header.flags |= flags::DEGRADED;
            if self.checksum {
                header.seal_checksum(bytes);
            }
        }
        header.stage_end_ns[index] = now_ns();
        if let Some(sink) = &mut self.sink
            && let Err(e) = sink.publishing(&header, out.payload())
        {
            tracing::warn!(seq = input.sequence, "standby output files: {e}");
            if !input.is_dropped() {
                // Not written, so not out: the frame goes out as a `write` tombstone.
                drop(out);
                return self.publish_unwritten(header, silent);
            }
        }
        *out.user_header_mut() = header;
        publisher.send(out)?;
        let health = self.health();
        if input.is_dropped() {
            health.count_tombstone(input.reason());
            health.forwarded(input.sequence)?;
        } else {
            health.published(input.sequence, true, header.capture_ns)?;
        }
        tracing::info!(
            seq = input.sequence,
            dropped = input.is_dropped(),
            "decode silent: standby published the coarse frame DEGRADED"
        );
        Ok(())
    }
}

impl Standby<'_> {
    /// Publishes and counts `header`, already marked dropped with its reason, as the
    /// tombstone of a claimed frame (its manifest row goes to the sink first).
    fn publish_tombstone(
        &mut self,
        header: FrameHeader,
        silent: Duration,
    ) -> Result<(), WireError> {
        if let Some(sink) = &mut self.sink
            && let Err(e) = sink.publishing(&header, &[])
        {
            tracing::warn!(seq = header.sequence, "standby manifest row: {e}");
        }
        self.send_tombstone(header, silent)
    }

    /// Sends `header` (marked dropped) as a tombstone and counts it; the heartbeat that ends
    /// the next frame carries the counts.
    fn send_tombstone(&mut self, header: FrameHeader, silent: Duration) -> Result<(), WireError> {
        let (sequence, reason) = (header.sequence, header.reason());
        let publisher = self.publisher(silent)?;
        let mut out = publisher.loan(0)?;
        *out.user_header_mut() = header;
        publisher.send(out)?;
        let health = self.health();
        health.count_dropped(reason, 1);
        health.count_tombstone(reason);
        health.mark_sequence(sequence);
        Ok(())
    }

    /// The tombstone (reason `write`) of a frame whose DEGRADED output files failed.
    fn publish_unwritten(
        &mut self,
        mut header: FrameHeader,
        silent: Duration,
    ) -> Result<(), WireError> {
        header.mark_dropped(DropReason::Write);
        self.publish_tombstone(header, silent)
    }
}

impl Drop for Standby<'_> {
    fn drop(&mut self) {
        if let Some(c) = self.counters() {
            tracing::info!(
                frames = c.frames_out,
                tombstones = c.tombstones_published(),
                "the standby published frames while decode was silent"
            );
        }
    }
}
