//! The supervisor: spawns the four stage processes, waits for readiness, reaps them, detects
//! death (exit, signal) and stalls (no heartbeat within the stage deadline), restarts with
//! backoff after cleaning the dead node's iceoryx2 resources, and shuts everything down on
//! SIGTERM/SIGINT, leaving no shared-memory files of its prefix behind.

use std::collections::{BTreeMap, BTreeSet};
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::Child;
use std::time::{Duration, Instant};

use flowssc_wire::iceoryx2::prelude::*;
use flowssc_wire::{
    FrameDone, Heartbeat, MessageReceiver, Stage, StageState, cleanup_dead_nodes, control_event,
    create_node, footprints, open_control, open_health, open_progress, release_namespace,
};

use flowssc_stage::{
    Mode, PipelineConfig, RunDir, StageError, StandbySink, SupervisorConfig, waitset_error,
    write_poison,
};

use crate::child_exit::ChildExits;
use crate::launch::{Launcher, signal};
use crate::notify::SystemdNotify;
use crate::report::{Ledger, Outcomes, RunReport, StageReport, frame_totals};
use crate::standby::{Standby, StandbyPorts};

/// How a supervised run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunOutcome {
    /// The source was exhausted and every frame completed.
    Finished,
    /// SIGTERM or SIGINT.
    Stopped,
}

/// Failures of the supervisor itself.
#[derive(Debug, thiserror::Error)]
pub enum SuperviseError {
    /// The run's private directory (or a file in it) could not be created or written.
    #[error("the run's private directory: {0}")]
    RunDir(std::io::Error),
    /// Transport or WaitSet failure.
    #[error(transparent)]
    Stage(#[from] StageError),
    /// A stage process could not be spawned.
    #[error("cannot spawn stage {stage} ({exe}): {source}")]
    Spawn {
        /// The stage.
        stage: Stage,
        /// The executable.
        exe: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Dataset mode: a stage's output file system refuses writes (full, read-only); the run
    /// stops, since every later frame would be dropped the same way.
    #[error(
        "stage {stage} stopped the run: its output file system refuses writes (a full or read-only disk; its error above names the file); the manifest lists every frame written so far"
    )]
    OutputRefused {
        /// The stage.
        stage: Stage,
    },
    /// A stage failed more often in a row than `supervisor.max-restarts`.
    #[error(
        "stage {stage} failed {restarts} times in a row (supervisor.max-restarts; none ready for supervisor.healthy-after between them); giving up"
    )]
    TooManyRestarts {
        /// The stage.
        stage: Stage,
        /// Restarts so far.
        restarts: u32,
    },
}

impl From<flowssc_wire::WireError> for SuperviseError {
    fn from(e: flowssc_wire::WireError) -> Self {
        Self::Stage(e.into())
    }
}

/// The delay before restarting a stage after its `consecutive`-th failure in a row: none for
/// the first, then `restart-backoff` doubling per further failure, at most
/// `restart-backoff-max`.
fn restart_delay(cfg: &SupervisorConfig, consecutive: u32) -> Duration {
    match consecutive {
        0 | 1 => Duration::ZERO,
        n => cfg
            .restart_backoff
            .saturating_mul(1 << (n - 2).min(16))
            .min(cfg.restart_backoff_max),
    }
}

/// The count of failures in a row after one more: `before + 1`, or 1 when the failed process
/// had been ready for at least `healthy_after` (`ready_for`: how long it was ready, `None` if
/// it never was).
fn failures_in_a_row(before: u32, ready_for: Option<Duration>, healthy_after: Duration) -> u32 {
    match ready_for {
        Some(ready) if ready >= healthy_after => 1,
        _ => before.saturating_add(1),
    }
}

/// One supervised stage.
struct Slot {
    stage: Stage,
    child: Option<Child>,
    spawned_at: Instant,
    last_beat: Instant,
    ready: bool,
    /// When the running process first reported ready.
    ready_since: Option<Instant>,
    finished: bool,
    /// Failures over the whole run (the report's restarts).
    failures: u32,
    /// Failures since the stage was last healthy (`supervisor.healthy-after`): they set the
    /// backoff and count against `supervisor.max-restarts`.
    consecutive: u32,
    restart_at: Option<Instant>,
    restarted: bool,
    /// Every process id that ran the stage, in start order.
    pids: Vec<u32>,
}

impl Slot {
    fn new(stage: Stage) -> Self {
        let now = Instant::now();
        Self {
            stage,
            child: None,
            spawned_at: now,
            last_beat: now,
            ready: false,
            ready_since: None,
            finished: false,
            failures: 0,
            consecutive: 0,
            restart_at: None,
            restarted: false,
            pids: Vec::new(),
        }
    }

    fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }
}

/// The supervisor of one pipeline.
pub struct Supervisor {
    config: PipelineConfig,
    launcher: Launcher,
    slots: Vec<Slot>,
    ledger: Ledger,
    /// Each frame's first acknowledged outcome (dataset-mode totals).
    outcomes: Outcomes,
    /// Where the standby's frames are also written (see [`Supervisor::with_standby_sink`]).
    standby_sink: Option<Box<dyn StandbySink>>,
    /// Failures of the standby's publishing (logged, counted in the report).
    standby_failures: u64,
    /// This run's private directory (0700, removed at the end): the output claim file and the
    /// quarantine list; its path goes to every stage in `RUN_DIR_ENV`.
    run_dir: Option<RunDir>,
    /// Dataset mode: crashes per in-flight sequence number, and the quarantined ones.
    crashes: BTreeMap<u64, u32>,
    poisoned: BTreeSet<u64>,
    /// systemd's readiness and watchdog notifications (nothing without `NOTIFY_SOCKET`).
    notify: SystemdNotify,
    /// Live mode: since when ingest has sent its last frame and the run waits for the frames
    /// still in flight (see [`Supervisor::drained`]).
    draining_since: Option<Instant>,
}

/// What the supervisor receives: the stages' heartbeats and decode's acknowledgements.
struct Inbox {
    health: MessageReceiver<Heartbeat>,
    progress: MessageReceiver<FrameDone>,
}

impl Supervisor {
    /// A supervisor for `config`, starting stages with `launcher`.
    pub fn new(config: PipelineConfig, launcher: Launcher) -> Self {
        // Downstream first, so every subscriber exists before ingest sends.
        let slots = [Stage::Decode, Stage::Refine, Stage::Coarse, Stage::Ingest]
            .into_iter()
            .map(Slot::new)
            .collect();
        Self {
            config,
            launcher,
            slots,
            ledger: Ledger::default(),
            outcomes: Outcomes::default(),
            standby_sink: None,
            standby_failures: 0,
            run_dir: None,
            crashes: BTreeMap::new(),
            poisoned: BTreeSet::new(),
            notify: SystemdNotify::from_env(),
            draining_since: None,
        }
    }

    /// The run's private directory, created on first use.
    fn run_dir(&mut self) -> Result<PathBuf, SuperviseError> {
        if let Some(dir) = &self.run_dir {
            return Ok(dir.path().to_path_buf());
        }
        let dir = RunDir::create("supervisor").map_err(SuperviseError::RunDir)?;
        let path = dir.path().to_path_buf();
        self.run_dir = Some(dir);
        Ok(path)
    }

    /// Also hands every frame the standby publishes (live mode with `flow.frame-deadline`,
    /// while decode is silent) to `sink`, e.g. the `.label` files of `model.out`.
    pub fn with_standby_sink(mut self, sink: Box<dyn StandbySink>) -> Self {
        self.standby_sink = Some(sink);
        self
    }

    fn start(&mut self, index: usize) -> Result<(), SuperviseError> {
        let stage = self.slots[index].stage;
        let restarted = !self.slots[index].pids.is_empty();
        let resume_at = restarted.then(|| self.resume_point(stage));
        let run_dir = self.run_dir()?;
        let earlier = self.slots[index].pids.len();
        let child = self.launcher.spawn(stage, resume_at, earlier, &run_dir)?;
        let slot = &mut self.slots[index];
        tracing::info!(stage = %slot.stage, pid = child.id(), "stage spawned");
        let now = Instant::now();
        slot.pids.push(child.id());
        slot.child = Some(child);
        slot.spawned_at = now;
        slot.last_beat = now;
        slot.ready = false;
        slot.restart_at = None;
        Ok(())
    }

    /// Where a restarted `stage` resumes (see `RESUME_AT_ENV`): dataset-mode ingest after the
    /// last frame decode published (the progress service's history died with a restarted
    /// decode, or is not handed over yet); live-mode ingest after the last sequence number any
    /// ingest published; any other stage after the last one its predecessors published.
    fn resume_point(&self, stage: Stage) -> u64 {
        let after = |s: Stage| self.ledger.last_sequence(s).map_or(0, |seq| seq + 1);
        match stage {
            Stage::Ingest if self.config.mode == Mode::Dataset => after(Stage::Decode),
            Stage::Ingest => after(Stage::Ingest).max(after(Stage::Decode)),
            _ => after(stage),
        }
    }

    fn on_heartbeat(&mut self, beat: Heartbeat) {
        // Every beat of a process we spawned counts, also one read after the process died,
        // and this process's own (the standby publishing for decode).
        if beat.pid == std::process::id()
            || self
                .slots
                .iter()
                .any(|s| s.stage as u32 == beat.stage && s.pids.contains(&beat.pid))
        {
            self.ledger.record(beat);
        }
        let Some(slot) = self
            .slots
            .iter_mut()
            .find(|s| s.pid() == Some(beat.pid) && s.stage as u32 == beat.stage)
        else {
            return;
        };
        slot.last_beat = Instant::now();
        match StageState::from_code(beat.state) {
            Some(StageState::Ready) if !slot.ready => {
                slot.ready = true;
                slot.ready_since = Some(Instant::now());
                tracing::debug!(stage = %slot.stage, pid = beat.pid, "supervisor: first ready heartbeat");
            }
            Some(StageState::Finished) => slot.finished = true,
            _ => {}
        }
    }

    fn read_heartbeats(&mut self, inbox: &Inbox) -> Result<(), SuperviseError> {
        let mut beats = Vec::new();
        inbox.health.drain(|b| beats.push(b))?;
        beats.into_iter().for_each(|b| self.on_heartbeat(b));
        // Receiving often also connects it early to a restarted decode's publisher.
        // Live mode counts from decode's heartbeats (`frame_totals`): the acknowledgements are
        // drained but not kept, so memory stays flat however long the pipeline runs.
        let (outcomes, keep) = (&mut self.outcomes, self.config.mode == Mode::Dataset);
        inbox.progress.drain(|done| {
            if keep {
                outcomes.record(&done);
            }
        })?;
        Ok(())
    }

    /// Dataset mode: counts a crash of the transform stage at `index` against the frame it
    /// had in flight (the one after its last published) and quarantines that frame once it has
    /// crashed `supervisor.poison-after` times.
    fn count_crash(&mut self, index: usize) -> Result<(), SuperviseError> {
        let stage = self.slots[index].stage;
        let limit = self.config.supervisor.poison_after;
        if self.config.mode != Mode::Dataset || stage == Stage::Ingest || limit == 0 {
            return Ok(());
        }
        let suspect = self.resume_point(stage);
        let crashes = self.crashes.entry(suspect).or_insert(0);
        *crashes += 1;
        if *crashes >= limit && self.poisoned.insert(suspect) {
            tracing::warn!(%stage, sequence = suspect, crashes = *crashes, "frame quarantined: it crashed its stage supervisor.poison-after times; it goes on as a `poison` tombstone");
            let dir = self.run_dir()?;
            write_poison(&dir, &self.poisoned).map_err(SuperviseError::RunDir)?;
        }
        Ok(())
    }

    fn fail(&mut self, index: usize, why: &str) -> Result<(), SuperviseError> {
        self.count_crash(index)?;
        let cfg = &self.config.supervisor;
        let slot = &mut self.slots[index];
        let now = Instant::now();
        let ready_for = slot.ready_since.map(|since| now.duration_since(since));
        slot.consecutive = failures_in_a_row(slot.consecutive, ready_for, cfg.healthy_after);
        slot.child = None;
        slot.ready = false;
        slot.ready_since = None;
        slot.failures += 1;
        if slot.consecutive > cfg.max_restarts {
            return Err(SuperviseError::TooManyRestarts {
                stage: slot.stage,
                restarts: slot.consecutive - 1,
            });
        }
        let backoff = restart_delay(cfg, slot.consecutive);
        tracing::warn!(stage = %slot.stage, failures = slot.failures, consecutive = slot.consecutive, ?backoff, "stage failed: {why}; restarting");
        slot.restart_at = Some(now + backoff);
        slot.restarted = true;
        Ok(())
    }

    /// Reaps, checks stalls and restarts; `Some(outcome)` when the run is complete.
    fn supervise_tick(
        &mut self,
        node: &flowssc_wire::IpcNode,
        inbox: &Inbox,
    ) -> Result<Option<RunOutcome>, SuperviseError> {
        // Heartbeats first: a stage's last words (e.g. Finished) precede its exit.
        self.read_heartbeats(inbox)?;
        let now = Instant::now();
        for index in 0..self.slots.len() {
            let deadline = self.config.stages.get(self.slots[index].stage).deadline;
            let ready_timeout = self.config.supervisor.ready_timeout;
            let slot = &mut self.slots[index];
            let Some(child) = slot.child.as_mut() else {
                continue;
            };
            match child.try_wait() {
                Ok(Some(status)) => {
                    if slot.stage == Stage::Ingest && status.success() && slot.finished {
                        slot.child = None;
                        if self.config.mode == Mode::Live {
                            // Sent is not out in live mode: the last frames are still in flight.
                            tracing::info!(
                                "ingest sent its last frame; waiting for the frames in flight"
                            );
                            self.draining_since = Some(now);
                            continue;
                        }
                        tracing::info!("ingest delivered every frame");
                        return Ok(Some(RunOutcome::Finished));
                    }
                    if status.code() == Some(flowssc_stage::STAGE_EXIT_OUTPUT_REFUSED) {
                        slot.child = None;
                        return Err(SuperviseError::OutputRefused { stage: slot.stage });
                    }
                    let why = match status.signal() {
                        Some(sig) => format!("killed by signal {sig}"),
                        None => format!("exited with {status}"),
                    };
                    self.fail(index, &why)?;
                    continue;
                }
                Ok(None) => {}
                Err(e) => tracing::warn!(stage = %slot.stage, "waitpid failed: {e}"),
            }
            let silent = now.duration_since(slot.last_beat);
            let stalled = if slot.ready {
                (silent > deadline)
                    .then(|| format!("no heartbeat for {silent:?} (deadline {deadline:?})"))
            } else {
                (now.duration_since(slot.spawned_at) > ready_timeout)
                    .then(|| format!("not ready within {ready_timeout:?}"))
            };
            if let Some(why) = stalled {
                signal(child, libc::SIGKILL);
                let _ = child.wait();
                self.fail(index, &format!("stalled: {why}"))?;
            }
        }
        if self.drained() {
            return Ok(Some(RunOutcome::Finished));
        }
        // A stage that failed just now, with no backoff, restarts in this tick, not the next.
        // The dead node is cleaned before the spawn: spawning first (to overlap the two) made
        // the new process contend for the cleanup and reach ready later (soak: 55-59 ms p50
        // against 44-47 ms).
        let now = Instant::now();
        for index in 0..self.slots.len() {
            if self.slots[index].restart_at.is_some_and(|t| t <= now) {
                let (cleaned, failed) = cleanup_dead_nodes(node);
                tracing::info!(cleaned, failed, "cleaned dead iceoryx2 nodes");
                self.start(index)?;
            }
        }
        if let Some(index) = next_initial(&self.slots) {
            self.start(index)?;
        }
        Ok(None)
    }

    /// Live mode, once ingest has sent its last frame: whether every sequence number it sent is
    /// out of decode (decode publishes each once, as a grid, a DEGRADED grid or a tombstone;
    /// the standby counts as decode), or the longest stage deadline has passed since (a frame
    /// still missing then is counted as in flight at stop).
    fn drained(&self) -> bool {
        let Some(since) = self.draining_since else {
            return false;
        };
        let sent = self.ledger.last_sequence(Stage::Ingest);
        let out = self.ledger.last_sequence(Stage::Decode);
        if sent.is_none_or(|last| out.is_some_and(|o| o >= last)) {
            tracing::info!("every frame ingest sent is out");
            return true;
        }
        let bound = Stage::ALL
            .into_iter()
            .map(|s| self.config.stages.get(s).deadline)
            .max()
            .unwrap_or_default();
        if since.elapsed() > bound {
            tracing::warn!(
                ?bound,
                "frames still in flight after the longest stage deadline; stopping"
            );
            return true;
        }
        false
    }

    /// Runs the pipeline until the source is exhausted or SIGTERM/SIGINT, then stops every
    /// stage and releases the prefix's shared memory.
    pub fn run(self) -> Result<RunOutcome, SuperviseError> {
        self.run_reporting().map(|report| report.outcome)
    }

    /// [`Supervisor::run`], returning what every stage did over the whole run: counters
    /// summed over every process that ran a stage (restarted ones included, up to each
    /// process's last heartbeat), restarts and pids.
    pub fn run_reporting(mut self) -> Result<RunReport, SuperviseError> {
        let transport = self.config.transport.clone();
        for (service, bytes) in footprints(&transport) {
            tracing::info!(
                service,
                mib = bytes as f64 / (1 << 20) as f64,
                "shared memory per publisher"
            );
        }
        let result = {
            let node = create_node(&transport, "flowssc-supervisor")?;
            let (cleaned, _) = cleanup_dead_nodes(&node);
            if cleaned > 0 {
                tracing::info!(cleaned, "removed stale nodes of an earlier run");
            }
            let inbox = Inbox {
                health: open_health(&node, &transport)?.receiver()?,
                progress: open_progress(&node, &transport)?.receiver()?,
            };
            let result = self.supervise(&node, &inbox);
            self.notify.stopping();
            self.stop_all();
            // The stages' last words (final counters) arrive while they stop.
            if let Err(e) = self.read_heartbeats(&inbox) {
                tracing::warn!("cannot read the final heartbeats: {e}");
            }
            let (cleaned, failed) = cleanup_dead_nodes(&node);
            if cleaned + failed > 0 {
                tracing::info!(cleaned, failed, "cleaned dead iceoryx2 nodes at shutdown");
            }
            result
        };
        match release_namespace(&transport) {
            Ok(true) => {}
            Ok(false) => tracing::warn!(
                prefix = transport.prefix,
                "other nodes still use the prefix; left its management segment"
            ),
            Err(e) => tracing::warn!("cannot release the prefix: {e}"),
        }
        let outcome = result?;
        Ok(self.report(outcome))
    }

    fn report(&self, outcome: RunOutcome) -> RunReport {
        let stages = Stage::ALL
            .into_iter()
            .map(|stage| {
                let mut report = StageReport::new(stage);
                if let Some(slot) = self.slots.iter().find(|s| s.stage == stage) {
                    report.restarts = slot.failures;
                    report.pids = slot.pids.clone();
                }
                self.ledger.add_to(&mut report, std::process::id());
                report
            })
            .collect::<Vec<_>>();
        let frames = frame_totals(self.config.mode, &self.ledger, &self.outcomes, &stages);
        RunReport {
            outcome,
            frames,
            stages,
            standby_failures: self.standby_failures,
        }
    }

    fn supervise(
        &mut self,
        node: &flowssc_wire::IpcNode,
        inbox: &Inbox,
    ) -> Result<RunOutcome, SuperviseError> {
        let transport = &self.config.transport;
        let control = open_control(node, transport)?;
        let replay = control
            .notifier_builder()
            .default_event_id(EventId::new(control_event::REPLAY))
            .create()
            .map_err(|e| waitset_error(Stage::Ingest, e))?;
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| waitset_error(Stage::Ingest, e))?;
        let health_guard = waitset
            .attach_notification(inbox.health.listener())
            .map_err(|e| waitset_error(Stage::Ingest, e))?;
        let _tick = waitset
            .attach_interval(self.config.supervisor.tick)
            .map_err(|e| waitset_error(Stage::Ingest, e))?;
        // A stage's death wakes the loop at once (SIGCHLD); without the pipe, the tick finds it.
        let child_exits = ChildExits::get()
            .inspect_err(|e| tracing::warn!("deaths are seen at the next tick only: {e}"))
            .ok();
        let _exit_guard = match &child_exits {
            Some(exits) => Some(
                waitset
                    .attach_notification(exits)
                    .map_err(|e| waitset_error(Stage::Ingest, e))?,
            ),
            None => None,
        };
        // Live mode with a frame deadline: the standby publishes while decode is silent.
        let run_dir = self.run_dir()?;
        let ports = StandbyPorts::open(node, &self.config, &run_dir)?;
        let _standby_guard = match &ports {
            Some(p) => Some(
                waitset
                    .attach_notification(p.listener())
                    .map_err(|e| waitset_error(Stage::Decode, e))?,
            ),
            None => None,
        };
        let sink = self.standby_sink.take();
        let mut standby = ports.as_ref().map(|p| Standby::new(p, &self.config, sink));
        self.supervise_tick(node, inbox)?;

        let mut failure = None;
        let mut outcome = RunOutcome::Stopped;
        let result = flowssc_wire::run_event_loop(&waitset, |id| {
            let step = (|| -> Result<Option<RunOutcome>, SuperviseError> {
                if let Some(standby) = &mut standby
                    && let Err(e) = standby.poll(self.silent_for(Stage::Decode))
                {
                    // A side task: its failure is logged and counted, the run goes on.
                    self.standby_failures += 1;
                    if self.standby_failures.is_power_of_two() {
                        tracing::error!(
                            failures = self.standby_failures,
                            "standby failed, the run goes on: {e}"
                        );
                    }
                }
                if let Some(exits) = &child_exits {
                    exits.drain();
                }
                if id.has_event_from(&health_guard) {
                    self.read_heartbeats(inbox)?;
                } else if let Some(done) = self.supervise_tick(node, inbox)? {
                    return Ok(Some(done));
                }
                // A restarted stage that is ready again: ingest re-sends what was lost.
                for slot in &mut self.slots {
                    if slot.restarted && slot.ready {
                        slot.restarted = false;
                        tracing::info!(stage = %slot.stage, "stage recovered; requesting replay");
                        let _ = replay.notify();
                    }
                }
                let all_ready = self.slots.iter().all(|s| s.ready);
                self.notify.on_turn(all_ready, Instant::now());
                Ok(None)
            })();
            match step {
                Ok(None) => CallbackProgression::Continue,
                Ok(Some(done)) => {
                    outcome = done;
                    CallbackProgression::Stop
                }
                Err(e) => {
                    failure = Some(e);
                    CallbackProgression::Stop
                }
            }
        });
        // The standby's final counters, whether or not its last heartbeat was read back.
        if let Some(beat) = standby.as_ref().and_then(Standby::counters) {
            self.ledger.record(beat);
        }
        if let Some(e) = failure {
            return Err(e);
        }
        let result = result.map_err(|e| waitset_error(Stage::Ingest, e))?;
        tracing::info!(?result, ?outcome, "supervisor stopping");
        Ok(outcome)
    }

    /// How long `stage` has sent no heartbeat (since its spawn, for a new process).
    fn silent_for(&self, stage: Stage) -> Duration {
        let slot = self.slots.iter().find(|s| s.stage == stage);
        slot.map_or(Duration::ZERO, |s| s.last_beat.elapsed())
    }

    /// SIGTERM to every stage, SIGKILL after `shutdown-grace`, reaping each.
    fn stop_all(&mut self) {
        for slot in &self.slots {
            if let Some(child) = &slot.child {
                signal(child, libc::SIGTERM);
            }
        }
        let give_up = Instant::now() + self.config.supervisor.shutdown_grace;
        for slot in &mut self.slots {
            let Some(mut child) = slot.child.take() else {
                continue;
            };
            loop {
                match child.try_wait() {
                    Ok(Some(status)) => {
                        tracing::info!(stage = %slot.stage, %status, "stage stopped");
                        break;
                    }
                    Ok(None) if Instant::now() < give_up => {
                        std::thread::sleep(Duration::from_millis(10));
                    }
                    _ => {
                        tracing::warn!(stage = %slot.stage, "stage ignored SIGTERM; killing it");
                        signal(&child, libc::SIGKILL);
                        let _ = child.wait();
                        break;
                    }
                }
            }
        }
    }
}

/// Index of the next stage to start initially: the first slot never started, once every slot
/// before it (downstream) is ready; a finished ingest (live mode, draining) is not waiting to
/// start.
fn next_initial(slots: &[Slot]) -> Option<usize> {
    let first_unstarted = slots.iter().position(|s| {
        s.child.is_none() && s.restart_at.is_none() && s.failures == 0 && !s.finished
    })?;
    slots[..first_unstarted]
        .iter()
        .all(|s| s.ready)
        .then_some(first_unstarted)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_restart_is_immediate_and_later_ones_double_up_to_the_cap() {
        let cfg = SupervisorConfig {
            restart_backoff: Duration::from_millis(200),
            restart_backoff_max: Duration::from_secs(1),
            ..PipelineConfig::default().supervisor
        };
        let delays: Vec<u128> = (1..=6)
            .map(|n| restart_delay(&cfg, n).as_millis())
            .collect();
        assert_eq!(delays, [0, 200, 400, 800, 1000, 1000]);
        assert_eq!(restart_delay(&cfg, u32::MAX), cfg.restart_backoff_max);
    }

    #[test]
    fn a_healthy_period_resets_the_count_and_crash_loops_accumulate() {
        let healthy = Duration::from_secs(10);
        let mut n = 0;
        for _ in 0..5 {
            n = failures_in_a_row(n, None, healthy);
        }
        assert_eq!(n, 5, "never ready: every failure counts");
        n = failures_in_a_row(n, Some(Duration::from_secs(3)), healthy);
        assert_eq!(n, 6, "ready, but not for long enough");
        assert_eq!(failures_in_a_row(n, Some(healthy), healthy), 1);
        assert_eq!(failures_in_a_row(u32::MAX, None, healthy), u32::MAX);
    }

    #[test]
    fn stages_start_downstream_first_and_a_finished_ingest_is_not_started_again() {
        let running = || {
            Some(
                std::process::Command::new("true")
                    .spawn()
                    .expect("spawn true"),
            )
        };
        let mut slots: Vec<Slot> = [Stage::Decode, Stage::Refine, Stage::Coarse, Stage::Ingest]
            .into_iter()
            .map(Slot::new)
            .collect();
        assert_eq!(next_initial(&slots), Some(0));
        slots[0].child = running();
        assert_eq!(next_initial(&slots), None, "decode is not ready yet");
        for slot in &mut slots[..3] {
            if slot.child.is_none() {
                slot.child = running();
            }
            slot.ready = true;
        }
        assert_eq!(next_initial(&slots), Some(3));
        // Ingest sent its last frame and exited: the run drains, nothing is started.
        slots[3].finished = true;
        assert_eq!(next_initial(&slots), None);
        for slot in &mut slots {
            if let Some(mut child) = slot.child.take() {
                child.wait().expect("reap true");
            }
        }
    }
}
