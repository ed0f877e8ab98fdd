//! The FlowSSC supervisor: spawns the stage processes ([`Launcher`]), watches their health,
//! restarts them with backoff, stops them cleanly, reports the run ([`RunReport`]) and, in live
//! mode with a frame deadline, publishes DEGRADED frames while decode is silent (the standby,
//! `standby.rs`). Built on the stage framework (`flowssc-stage`).
//!
//! Process layout: the single `flowssc` binary is every process; the supervisor starts
//! `flowssc stage <name> --config <file>` for each stage.

mod child_exit;
mod launch;
mod notify;
mod report;
mod standby;
mod supervise;

pub use launch::Launcher;
pub use notify::{NOTIFY_SOCKET_ENV, SystemdNotify, WATCHDOG_PID_ENV, WATCHDOG_USEC_ENV};
pub use report::{FrameTotals, ProcessFigures, RunReport, StageReport};
pub use supervise::{RunOutcome, SuperviseError, Supervisor};
