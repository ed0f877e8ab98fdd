//! Dataset mode's side of a producer: credits from the pipeline's acknowledgements, a copy of
//! every frame in flight, and re-sending them after a restart.
//!
//! The pipeline's last stage acknowledges every finished frame on the progress service
//! ([`FrameDone`]; in dataset mode a producer's frame id `n` is sequence number `n`). A producer
//! keeps at most `flow.window` frames unacknowledged, each as a copy, and sends them all again,
//! oldest first, when the supervisor announces a restarted stage (control event REPLAY) or when
//! nothing was acknowledged for `flow.replay-after`. Ingest drops the copies it already has.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use flowssc_stage::PipelineConfig;
use flowssc_wire::{
    CameraHop, FrameDone, FrameHeader, IpcNode, MessageReceiver, ReplayListener, TensorPublisher,
    WireError, flags, open_progress,
};

use crate::ProducerError;

/// How often a producer waiting for credit looks at the control events and the replay timer.
const POLL: Duration = Duration::from_millis(20);

/// One frame sent and not yet acknowledged.
struct InFlight {
    header: FrameHeader,
    image: Vec<u8>,
}

/// Credits, copies and replays of a dataset-mode producer.
pub(crate) struct Lossless {
    progress: MessageReceiver<FrameDone>,
    control: ReplayListener,
    window: u64,
    replay_after: Duration,
    /// Every frame id below this is finished.
    acked: u64,
    in_flight: VecDeque<InFlight>,
    spare: Vec<Vec<u8>>,
    last_progress: Instant,
    replays: u64,
}

impl Lossless {
    /// Opens the acknowledgements and control events of the pipeline `config` describes.
    pub(crate) fn open(node: &IpcNode, config: &PipelineConfig) -> Result<Self, WireError> {
        let transport = &config.transport;
        let progress = open_progress(node, transport)?.receiver()?;
        let control = ReplayListener::open(node, transport)?;
        Ok(Self {
            progress,
            control,
            window: config.flow.window.max(1) as u64,
            replay_after: config.flow.replay_after,
            acked: 0,
            in_flight: VecDeque::new(),
            spare: Vec::new(),
            last_progress: Instant::now(),
            replays: 0,
        })
    }

    /// Times the frames in flight were sent again.
    pub(crate) fn replays(&self) -> u64 {
        self.replays
    }

    /// Reads acknowledgements and control events; re-sends the frames in flight after a
    /// restart or `flow.replay-after` without progress.
    pub(crate) fn poll(&mut self, publisher: &TensorPublisher<CameraHop>) -> Result<(), WireError> {
        let mut acked = self.acked;
        self.progress
            .drain(|done| acked = acked.max(done.sequence + 1))?;
        if acked > self.acked {
            self.acked = acked;
            self.last_progress = Instant::now();
            while self
                .in_flight
                .front()
                .is_some_and(|f| f.header.frame_id < acked)
            {
                let done = self.in_flight.pop_front().expect("checked above");
                self.spare.push(done.image);
            }
            self.spare.truncate(self.window as usize);
        }
        let restarted = self.control.take_replay()?;
        let stalled = self.last_progress.elapsed() > self.replay_after;
        if !self.in_flight.is_empty() && (restarted || stalled) {
            self.replay(publisher)?;
        }
        Ok(())
    }

    /// Sends every frame in flight again, oldest first.
    fn replay(&mut self, publisher: &TensorPublisher<CameraHop>) -> Result<(), WireError> {
        for frame in &self.in_flight {
            let mut sample = publisher.loan(frame.image.len())?;
            sample.payload_mut().copy_from_slice(&frame.image);
            let mut header = frame.header;
            header.flags |= flags::REPLAYED;
            *sample.user_header_mut() = header;
            publisher.send(sample)?;
        }
        self.replays += 1;
        self.last_progress = Instant::now();
        Ok(())
    }

    /// Waits until frame `next` may be sent (an ingest is `connected`, since a frame sent to
    /// none is lost, and fewer than `flow.window` frames are in flight), at most `timeout`.
    pub(crate) fn wait_for_credit(
        &mut self,
        next: u64,
        publisher: &TensorPublisher<CameraHop>,
        timeout: Duration,
        connected: impl Fn() -> bool,
    ) -> Result<(), ProducerError> {
        let window = self.window;
        if self.wait_until(publisher, timeout, |acked| {
            next < acked + window && connected()
        })? {
            return Ok(());
        }
        Err(ProducerError::NoCredit {
            frame: next,
            acked: self.acked,
            waited: timeout,
        })
    }

    /// The first frame id not yet acknowledged, after waiting up to `wait` for a first
    /// acknowledgement (the pipeline's history arrives soon after connecting; 0 when it has
    /// finished nothing).
    pub(crate) fn first_unfinished(
        &mut self,
        publisher: &TensorPublisher<CameraHop>,
        wait: Duration,
    ) -> Result<u64, WireError> {
        self.wait_until(publisher, wait, |acked| acked > 0)?;
        Ok(self.acked)
    }

    /// Waits until every frame below `next` is acknowledged, at most `timeout`.
    pub(crate) fn wait_for_all(
        &mut self,
        next: u64,
        publisher: &TensorPublisher<CameraHop>,
        timeout: Duration,
    ) -> Result<(), ProducerError> {
        if self.wait_until(publisher, timeout, |acked| acked >= next)? {
            return Ok(());
        }
        Err(ProducerError::Unfinished {
            sent: next,
            acked: self.acked,
            waited: timeout,
        })
    }

    /// Polls until `done(acked)` holds (`true`) or `timeout` passed or termination was
    /// requested (`false`).
    fn wait_until(
        &mut self,
        publisher: &TensorPublisher<CameraHop>,
        timeout: Duration,
        done: impl Fn(u64) -> bool,
    ) -> Result<bool, WireError> {
        let give_up = Instant::now() + timeout;
        loop {
            self.poll(publisher)?;
            if done(self.acked) {
                return Ok(true);
            }
            let left = give_up.saturating_duration_since(Instant::now());
            if left.is_zero() || flowssc_wire::termination_requested() {
                return Ok(false);
            }
            // Wakes on an acknowledgement; the control events are read every POLL.
            self.progress.wait(left.min(POLL))?;
        }
    }

    /// Keeps a copy of a frame just sent.
    pub(crate) fn sent(&mut self, header: FrameHeader, image: &[u8]) {
        let mut copy = self.spare.pop().unwrap_or_default();
        copy.clear();
        copy.extend_from_slice(image);
        self.in_flight.push_back(InFlight {
            header,
            image: copy,
        });
    }
}
