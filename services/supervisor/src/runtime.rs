//! The loop of a transform stage process (coarse, refine, decode): block on the input's
//! wake-up, receive in place, compute straight into the loaned output, send, notify; heartbeat
//! on an interval; exit on SIGTERM/SIGINT or when the supervisor is gone.

use flowssc_wire::iceoryx2::prelude::*;
use flowssc_wire::{
    FrameDone, FrameHeader, Hop, MessageSender, Stage, StageState, TensorPublisher,
    TensorSubscriber, WireError, create_node, now_ns, open_health, open_progress,
    open_tensor_service,
};

use crate::compute::StageCompute;
use crate::config::{Mode, PipelineConfig};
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
    /// WaitSet failure.
    #[error("stage {stage}: wait set: {detail}")]
    WaitSet {
        /// The stage.
        stage: Stage,
        /// iceoryx2's error.
        detail: String,
    },
}

/// The iceoryx2 node name of a stage process, e.g. `flowssc-coarse`.
pub fn node_name(stage: Stage) -> String {
    format!("flowssc-{stage}")
}

pub(crate) fn waitset_error(stage: Stage, e: impl core::fmt::Debug) -> StageError {
    StageError::WaitSet {
        stage,
        detail: format!("{e:?}"),
    }
}

/// Per-frame state of a transform stage.
struct Transform<'a, C: StageCompute> {
    stage: Stage,
    compute: C,
    subscriber: &'a TensorSubscriber<C::In>,
    publisher: &'a TensorPublisher<C::Out>,
    progress: Option<MessageSender<FrameDone>>,
    health: HealthReporter,
    ordered: bool,
    live: bool,
    checksum: bool,
    gate: OrderGate,
    gaps: GapCounter,
}

impl<C: StageCompute> Transform<'_, C> {
    /// Processes every queued input sample.
    fn drain(&mut self) -> Result<(), StageError> {
        self.subscriber.clear_events()?;
        while self.process_one()? {}
        Ok(())
    }

    /// Processes one queued sample; `false` when none was queued.
    fn process_one(&mut self) -> Result<bool, StageError> {
        let Some(sample) = self.subscriber.receive()? else {
            return Ok(false);
        };
        let input = *sample.user_header();
        if self.live {
            let lost = self.gaps.observe(input.sequence);
            self.health.count_dropped(lost);
        }
        if self.ordered && !self.gate.admits(input.sequence, input.ack_floor) {
            tracing::debug!(stage = %self.stage, seq = input.sequence, "out-of-order frame dropped (awaiting re-send)");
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
            self.health.end_frame(None)?;
            return Ok(true);
        }
        self.health.begin_frame()?;
        let index = self.stage.index();
        let mut header = FrameHeader::derive_from(&input);
        header.stage_start_ns[index] = now_ns();
        header.dtype = <C::Out as Hop>::DTYPE as u32;
        let computed = self.compute.output_len(&input).and_then(|len| {
            let mut out = self.publisher.loan(len).map_err(|e| crate::ComputeError {
                frame_id: input.frame_id,
                message: e.to_string(),
            })?;
            self.compute
                .compute(&input, sample.payload(), &mut header, out.payload_mut())?;
            Ok(out)
        });
        drop(sample);
        let mut out = match computed {
            Ok(out) => out,
            Err(err) => {
                tracing::warn!(stage = %self.stage, seq = input.sequence, "frame dropped: {err}");
                self.health.end_frame(None)?;
                return Ok(true);
            }
        };
        header.stage_end_ns[index] = now_ns();
        if self.checksum {
            header.seal_checksum(bytemuck::cast_slice(out.payload()));
        }
        *out.user_header_mut() = header;
        self.publisher.send(out)?;
        if self.ordered {
            self.gate.published(input.sequence);
        }
        if let Some(progress) = &self.progress {
            progress.send(FrameDone {
                sequence: header.sequence,
                frame_id: header.frame_id,
                flags: header.flags,
                reserved: 0,
            })?;
        }
        self.health.end_frame(Some(input.sequence))?;
        Ok(true)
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
    let mut transform = Transform {
        stage,
        compute,
        subscriber: &subscriber,
        publisher: &publisher,
        progress,
        health,
        ordered: last && config.mode == Mode::Dataset,
        live: config.mode == Mode::Live,
        checksum: config.flow.checksum,
        gate: OrderGate::default(),
        gaps: GapCounter::default(),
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
    transform.health.send(StageState::Ready)?;
    tracing::info!(%stage, pid = std::process::id(), "stage ready");
    // Samples sent before the listener existed have no wake-up of their own.
    transform.drain()?;

    let mut failure = None;
    let mut orphaned = false;
    let outcome = waitset.wait_and_process(|id| {
        let step = if id.has_event_from(&input_guard) {
            transform.drain()
        } else if id.has_event_from(&tick_guard) {
            if supervisor.is_some_and(|pid| !parent_is(pid)) {
                orphaned = true;
                return CallbackProgression::Stop;
            }
            transform
                .health
                .send(StageState::Ready)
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
    tracing::info!(%stage, frames_out = beat.frames_out, dropped = beat.frames_dropped, "stage stopped");
    Ok(if orphaned {
        StageExit::Orphaned
    } else {
        StageExit::Terminated
    })
}
