//! The soak's seeded fault schedule: every `kill-every`, one random live stage process gets
//! SIGKILL, or SIGSTOP followed (after a random pause, possibly past its deadline) by SIGCONT.

use std::time::{Duration, Instant};

use flowssc_wire::{Stage, TransportConfig, list_nodes};

/// A small deterministic generator (splitmix64): the same seed gives the same schedule.
pub struct SplitMix(u64);

impl SplitMix {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut x = self.0;
        x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        x ^ (x >> 31)
    }

    /// A value in `0..n` (`n > 0`).
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n
    }
}

/// What was done to a stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// SIGKILL.
    Kill,
    /// SIGSTOP, SIGCONT later.
    Stall,
}

/// One fault injected.
#[derive(Debug, Clone, Copy)]
pub struct Injected {
    /// When.
    pub at: Instant,
    /// Wall clock of `at`, ns since the Unix epoch (compared with capture times).
    pub at_ns: u64,
    /// The stage.
    pub stage: Stage,
    /// The process the fault hit.
    pub pid: i32,
    /// The fault.
    pub fault: Fault,
}

/// A stopped process waiting for its SIGCONT.
struct Stopped {
    pid: i32,
    stage: Stage,
    resume_at: Instant,
}

/// The schedule and its bookkeeping.
pub struct Chaos {
    rng: SplitMix,
    every: Duration,
    next_at: Instant,
    /// Longest SIGSTOP pause.
    max_stall: Duration,
    stopped: Vec<Stopped>,
    /// Every fault injected so far.
    pub injected: Vec<Injected>,
    /// Distinct stage processes seen alive (for the restart count).
    pub seen_pids: Vec<(Stage, i32)>,
}

fn signal(pid: i32, sig: libc::c_int) -> bool {
    // SAFETY: kill() takes a pid and a signal number and touches no memory of ours; the pid was
    // read from the pipeline's live node list a moment ago.
    unsafe { libc::kill(pid, sig) == 0 }
}

impl Chaos {
    /// A schedule seeded with `seed`, one fault every `every`, pauses up to `max_stall`.
    pub fn new(seed: u64, every: Duration, max_stall: Duration) -> Self {
        Self {
            rng: SplitMix::new(seed),
            every,
            next_at: Instant::now() + every,
            max_stall,
            stopped: Vec::new(),
            injected: Vec::new(),
            seen_pids: Vec::new(),
        }
    }

    /// The pipeline's live stage processes.
    fn live_stages(&mut self, transport: &TransportConfig) -> Vec<(Stage, i32)> {
        let live: Vec<(Stage, i32)> = list_nodes(transport)
            .unwrap_or_default()
            .into_iter()
            .filter(|n| n.alive)
            .filter_map(|n| Some((Stage::from_name(n.name.strip_prefix("flowssc-")?)?, n.pid)))
            .collect();
        for entry in &live {
            if !self.seen_pids.contains(entry) {
                self.seen_pids.push(*entry);
            }
        }
        live
    }

    /// Resumes due stalls and injects the next fault when it is due.
    pub fn step(&mut self, transport: &TransportConfig) {
        let now = Instant::now();
        if self.stopped.iter().any(|s| s.resume_at <= now) {
            let live = self.live_stages(transport);
            self.stopped.retain(|s| {
                if s.resume_at > now {
                    return true;
                }
                // Only a process that still serves the stage (the supervisor may have replaced
                // it after the stall) gets its SIGCONT.
                if live.contains(&(s.stage, s.pid)) {
                    signal(s.pid, libc::SIGCONT);
                }
                false
            });
        }
        if now < self.next_at {
            return;
        }
        self.next_at = now + self.every;
        let live = self.live_stages(transport);
        let candidates: Vec<_> = live
            .into_iter()
            .filter(|(_, pid)| !self.stopped.iter().any(|s| s.pid == *pid))
            .collect();
        if candidates.is_empty() {
            return;
        }
        let (stage, pid) = candidates[self.rng.below(candidates.len() as u64) as usize];
        let fault = if self.rng.below(10) < 7 {
            Fault::Kill
        } else {
            Fault::Stall
        };
        let ok = match fault {
            Fault::Kill => signal(pid, libc::SIGKILL),
            Fault::Stall => {
                let max = self.max_stall.as_millis().max(1) as u64;
                let pause = Duration::from_millis(self.rng.below(max) + 1);
                self.stopped.push(Stopped {
                    pid,
                    stage,
                    resume_at: now + pause,
                });
                signal(pid, libc::SIGSTOP)
            }
        };
        if ok {
            tracing::info!(%stage, pid, ?fault, "soak: fault injected");
            self.injected.push(Injected {
                at: now,
                at_ns: flowssc_wire::now_ns(),
                stage,
                pid,
                fault,
            });
        }
    }

    /// Resumes every stopped process (the end of the soak).
    pub fn resume_all(&mut self) {
        for s in self.stopped.drain(..) {
            signal(s.pid, libc::SIGCONT);
        }
    }

    /// Time until the next scheduled action.
    pub fn next_wake(&self) -> Duration {
        let next = self
            .stopped
            .iter()
            .map(|s| s.resume_at)
            .chain([self.next_at])
            .min()
            .unwrap_or(self.next_at);
        next.saturating_duration_since(Instant::now())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_draws() {
        let (mut a, mut b, mut c) = (SplitMix::new(7), SplitMix::new(7), SplitMix::new(8));
        let xs: Vec<u64> = (0..8).map(|_| a.below(4)).collect();
        let ys: Vec<u64> = (0..8).map(|_| b.below(4)).collect();
        let zs: Vec<u64> = (0..8).map(|_| c.next_u64()).collect();
        assert_eq!(xs, ys);
        assert!(xs.iter().all(|&x| x < 4));
        assert_ne!(zs, (0..8).map(|_| a.next_u64()).collect::<Vec<_>>());
    }
}
