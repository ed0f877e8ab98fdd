//! The soak's in-process consumer: subscribes to the output (`labels`) and the health service,
//! verifies the outputs against the expected result for their frame id, and keeps the stages'
//! latest counters per process.
//!
//! Every output's checksum is checked. The test transform's expected grid is cheap, so every
//! grid is compared; the model's costs a whole frame of compute in this process, so model grids
//! are compared while that stays within [`MODEL_CHECK_SHARE`] of one core, and the others are
//! counted as unverified: a verifier that recomputed every frame fell behind on a 2-core machine,
//! took the cores from the pipeline and starved the fault schedule (docs/faults-and-soak.md).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::time::{Duration, Instant};

use anyhow::Result;

use super::model::ModelChain;
use flowssc_stage::PipelineConfig;
use flowssc_wire::iceoryx2::port::listener::Listener;
use flowssc_wire::iceoryx2::prelude::ipc;
use flowssc_wire::{
    DROP_REASONS, DropReason, Heartbeat, IpcNode, LabelsHop, MessageReceiver, Stage, StageState,
    TensorService, TensorSubscriber, create_node, flags, open_health, open_tensor_service,
};

/// What the consumer saw.
#[derive(Debug, Default)]
pub struct Seen {
    /// Grids received (DEGRADED included).
    pub frames_out: u64,
    /// Of those, DEGRADED.
    pub degraded: u64,
    /// Header-only tombstones received (frames dropped upstream).
    pub tombstones: u64,
    /// Tombstones received per reason name.
    pub tombstones_by_reason: BTreeMap<&'static str, u64>,
    /// Every sequence number received (grid or tombstone).
    pub sequences: BTreeSet<u64>,
    /// Sequence numbers received more than once (must be 0).
    pub duplicates: u64,
    /// Grids that differ from the expected result of their frame id.
    pub corrupted: u64,
    /// Grids compared with the expected result of their frame id.
    pub verified: u64,
    /// Grids only checksummed (model checks over their share of a core).
    pub unverified: u64,
    /// Receive times (and capture times, ns) of every grid, in order.
    pub deliveries: Vec<(Instant, u64)>,
}

/// The expected output of a frame id (refined, and the coarse fallback for DEGRADED).
pub enum Expected {
    /// The TEST ONLY transform's chain.
    TestTransform {
        /// Image elements.
        image_len: usize,
        /// Coarse, latent and labels elements.
        lens: [usize; 3],
    },
    /// The model stages run one after another in this process.
    Model(Box<ModelChain>),
}

/// Share of one core the model's expected-result computations may take.
pub const MODEL_CHECK_SHARE: f64 = 0.25;

impl Expected {
    /// The TEST ONLY transform's chain for `config`.
    pub fn test_transform(config: &PipelineConfig) -> Self {
        let t = &config.transport;
        Self::TestTransform {
            image_len: config.source.image_shape.iter().product(),
            lens: [t.coarse.max_len, t.latent.max_len, t.labels.max_len],
        }
    }

    fn matches(&mut self, frame_id: u64, degraded: bool, payload: &[u8]) -> bool {
        match self {
            Self::TestTransform { image_len, lens } => {
                payload == test_transform_output(frame_id, degraded, *image_len, *lens).as_slice()
            }
            Self::Model(chain) => chain
                .matches(frame_id, degraded, payload)
                .unwrap_or_else(|e| {
                    tracing::error!(frame_id, "soak: cannot compute the expected result: {e:#}");
                    false
                }),
        }
    }
}

/// The test transform's grid of `frame_id` (its coarse labels when `degraded`).
#[cfg(feature = "test-kit")]
fn test_transform_output(
    frame_id: u64,
    degraded: bool,
    image_len: usize,
    lens: [usize; 3],
) -> Vec<u8> {
    if degraded {
        flowssc_testkit::expected_coarse(frame_id, image_len, lens[0])
    } else {
        flowssc_testkit::expected_output(frame_id, image_len, lens)
    }
}

/// Without the test kit the soak refuses `--compute test-transform` before it starts.
#[cfg(not(feature = "test-kit"))]
fn test_transform_output(_: u64, _: bool, _: usize, _: [usize; 3]) -> Vec<u8> {
    unreachable!("the soak refuses --compute test-transform in builds without the test kit")
}

/// The consumer's ports (borrowed by the soak's wait set).
pub struct Ports {
    labels: TensorSubscriber<LabelsHop>,
    health: MessageReceiver<Heartbeat>,
    _service: TensorService<LabelsHop>,
    node: IpcNode,
}

impl Ports {
    /// Subscribes to the pipeline of `config` (before it starts, so nothing is missed).
    pub fn new(config: &PipelineConfig) -> Result<Self> {
        let node = create_node(&config.transport, "flowssc-soak-consumer")?;
        let service = open_tensor_service::<LabelsHop>(&node, &config.transport)?;
        let labels = service.subscriber()?;
        let health = open_health(&node, &config.transport)?.receiver()?;
        Ok(Self {
            labels,
            health,
            _service: service,
            node,
        })
    }

    /// The output's wake-up listener.
    pub fn labels_listener(&self) -> &Listener<ipc::Service> {
        self.labels.listener()
    }

    /// The health service's wake-up listener.
    pub fn health_listener(&self) -> &Listener<ipc::Service> {
        self.health.listener()
    }

    /// The consumer's node (dead-node cleanup at the end).
    pub fn node(&self) -> &IpcNode {
        &self.node
    }
}

/// The consumer's verdicts and the stages' latest counters.
pub struct Verifier {
    expected: Expected,
    /// Latest heartbeat per (stage, pid).
    beats: HashMap<(u32, u32), Heartbeat>,
    /// Per (stage, pid): when its first heartbeat in state ready, and its first one with a
    /// frame out, arrived (a restarted process's recovery).
    first_ready: HashMap<(u32, u32), Instant>,
    first_output: HashMap<(u32, u32), Instant>,
    /// The next model grid may be compared from then on (see [`MODEL_CHECK_SHARE`]).
    check_not_before: Instant,
    /// What was received.
    pub seen: Seen,
}

impl Verifier {
    /// A verifier checking against `expected`.
    pub fn new(expected: Expected) -> Self {
        Self {
            expected,
            beats: HashMap::new(),
            first_ready: HashMap::new(),
            first_output: HashMap::new(),
            check_not_before: Instant::now(),
            seen: Seen::default(),
        }
    }

    /// Verifies every queued output and records every queued heartbeat.
    pub fn drain(&mut self, ports: &Ports) -> Result<()> {
        ports.labels.clear_events()?;
        while let Some(sample) = ports.labels.receive()? {
            let header = *sample.user_header();
            if !self.seen.sequences.insert(header.sequence) {
                tracing::error!(
                    seq = header.sequence,
                    "soak: sequence number received twice"
                );
                self.seen.duplicates += 1;
            }
            if header.has_flag(flags::DROPPED) {
                self.seen.tombstones += 1;
                *self
                    .seen
                    .tombstones_by_reason
                    .entry(header.reason().name())
                    .or_default() += 1;
                continue;
            }
            let degraded = header.has_flag(flags::DEGRADED);
            let payload = sample.payload();
            let checksum_ok = header.verify_checksum(payload) != Some(false);
            let model = matches!(self.expected, Expected::Model(_));
            let intact = if !model || Instant::now() >= self.check_not_before {
                let started = Instant::now();
                let same = self.expected.matches(header.frame_id, degraded, payload);
                if model {
                    let spent = started.elapsed();
                    self.check_not_before =
                        Instant::now() + spent.mul_f64(1.0 / MODEL_CHECK_SHARE - 1.0);
                }
                self.seen.verified += 1;
                checksum_ok && same
            } else {
                self.seen.unverified += 1;
                checksum_ok
            };
            if !intact {
                tracing::error!(
                    frame_id = header.frame_id,
                    seq = header.sequence,
                    degraded,
                    "soak: corrupted output"
                );
                self.seen.corrupted += 1;
            }
            self.seen.frames_out += 1;
            self.seen.degraded += u64::from(degraded);
            self.seen
                .deliveries
                .push((Instant::now(), header.capture_ns));
        }
        let (beats, ready, output) = (
            &mut self.beats,
            &mut self.first_ready,
            &mut self.first_output,
        );
        let now = Instant::now();
        ports.health.drain(|b| {
            let key = (b.stage, b.pid);
            if b.state == StageState::Ready as u32 {
                ready.entry(key).or_insert(now);
            }
            if b.frames_out + b.tombstones_published() > 0 {
                output.entry(key).or_insert(now);
            }
            if beats.get(&key).is_none_or(|old| old.beat < b.beat) {
                beats.insert(key, b);
            }
        })?;
        Ok(())
    }

    /// After a fault at `at` on `stage`: how long until a process of the stage started after
    /// it (not `old_pid`) was ready, and until it had sent a frame out; `None` if never seen.
    pub fn restart_times(
        &self,
        stage: Stage,
        old_pid: u32,
        at: Instant,
    ) -> (Option<Duration>, Option<Duration>) {
        let after = |map: &HashMap<(u32, u32), Instant>| {
            map.iter()
                .filter(|((s, pid), t)| *s == stage as u32 && *pid != old_pid && **t > at)
                .map(|(_, t)| t.saturating_duration_since(at))
                .min()
        };
        (after(&self.first_ready), after(&self.first_output))
    }

    /// The stages' counters summed over every process seen.
    pub fn counters(&self) -> Counters {
        let mut c = Counters::default();
        for b in self.beats.values() {
            let last = (b.last_sequence != u64::MAX).then_some(b.last_sequence);
            if b.stage == Stage::Ingest as u32 {
                c.frames_in += b.frames_out + frame_losses(&b.dropped);
                c.ingest_last = c.ingest_last.max(last);
            }
            if b.stage == Stage::Decode as u32 {
                c.published += b.frames_out;
                c.decode_last = c.decode_last.max(last);
                for (sum, n) in c.dropped.iter_mut().zip(b.tombstones) {
                    *sum += n;
                }
            }
            c.dropped[DropReason::Late as usize] += b.dropped_for(DropReason::Late);
        }
        c
    }

    /// How many (stage, pid) heartbeat senders are the process `pid` (the supervisor's standby
    /// reports for decode from the supervisor process: not a stage restart).
    pub fn beats_from(&self, pid: u32) -> u64 {
        self.beats.keys().filter(|(_, p)| *p == pid).count() as u64
    }

    /// Outputs (grids and tombstones) the supervisor process `pid` published for decode: its
    /// standby's, counted in decode's counters.
    pub fn standby_published(&self, pid: u32) -> u64 {
        self.beats
            .iter()
            .filter(|((stage, p), _)| *p == pid && *stage == Stage::Decode as u32)
            .map(|(_, b)| b.frames_out + b.tombstones_published())
            .sum()
    }

    /// Every stage process that sent a heartbeat.
    pub fn processes(&self) -> impl Iterator<Item = (Stage, i32)> + '_ {
        self.beats
            .keys()
            .filter_map(|&(stage, pid)| Some((Stage::from_code(stage)?, pid as i32)))
    }
}

/// The stages' counters over every process (from their latest heartbeats).
#[derive(Debug, Default, Clone, Copy)]
pub struct Counters {
    /// Frames ingest published or dropped (each sequence number once).
    pub frames_in: u64,
    /// Grids decode published (DEGRADED included).
    pub published: u64,
    /// Frames dropped per reason code: the tombstones decode published (each sequence number
    /// once), plus `late` results discarded by any stage.
    pub dropped: [u64; DROP_REASONS],
    /// Highest sequence number an ingest published.
    pub ingest_last: Option<u64>,
    /// Highest sequence number a decode published (grid or tombstone).
    pub decode_last: Option<u64>,
}

/// Drops that are lost frames (every reason but `late`).
pub fn frame_losses(dropped: &[u64; DROP_REASONS]) -> u64 {
    DropReason::ALL
        .iter()
        .zip(dropped)
        .filter(|(r, _)| r.is_frame_loss())
        .map(|(_, n)| n)
        .sum()
}
