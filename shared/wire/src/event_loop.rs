//! The one event loop every process runs: [`WaitSet::wait_and_process`] that ends on a real
//! SIGTERM / SIGINT only.
//!
//! iceoryx2 0.10 reports every `EINTR` of its reactor as [`WaitSetRunResult::Interrupt`]. On
//! Linux a process stopped by SIGSTOP (a debugger, `docker pause`, a stall test) and resumed
//! by SIGCONT gets exactly that from a blocked `epoll_wait`, without any termination request
//! (signal(7), "Interruption of system calls ... by a stop signal"), so a plain
//! `wait_and_process` made a paused stage exit 0 and be restarted. [`run_event_loop`] waits
//! again after such a wake-up.
//!
//! iceoryx2's signal flag is consumed by whichever wait set reads it first, so in a process
//! with several loops (the bench: the supervisor thread and the output consumer) one loop
//! could take another's SIGTERM. The first loop to see it records it here, process-wide and
//! for good ([`termination_requested`]); every loop checks that record before each callback.

use core::sync::atomic::{AtomicBool, Ordering};

use iceoryx2::prelude::*;
use iceoryx2::waitset::{WaitSetAttachmentId, WaitSetRunError, WaitSetRunResult};
use iceoryx2_bb_posix::signal::SignalHandler;

/// Set once a SIGTERM or SIGINT has been seen by any loop of this process.
static TERMINATING: AtomicBool = AtomicBool::new(false);

/// True once this process received SIGTERM or SIGINT (sticky, whichever loop saw it).
pub fn termination_requested() -> bool {
    if TERMINATING.load(Ordering::Relaxed) {
        return true;
    }
    // `SignalHandler` hands each signal out once; keep it for every other loop.
    let requested = SignalHandler::termination_requested();
    if requested {
        TERMINATING.store(true, Ordering::Relaxed);
    }
    requested
}

/// Runs `waitset` with `on_event` until the callback stops it or the process is asked to
/// terminate; wake-ups by a signal that is no termination request (SIGCONT after SIGSTOP, a
/// profiler's signal) only wait again. Returns [`WaitSetRunResult::StopRequest`] when the
/// callback stopped, [`WaitSetRunResult::TerminationRequest`] on SIGTERM / SIGINT.
pub fn run_event_loop<S: Service>(
    waitset: &WaitSet<S>,
    mut on_event: impl FnMut(WaitSetAttachmentId<S>) -> CallbackProgression,
) -> Result<WaitSetRunResult, WaitSetRunError> {
    let mut terminated = false;
    loop {
        if termination_requested() {
            return Ok(WaitSetRunResult::TerminationRequest);
        }
        let result = waitset.wait_and_process(|id| {
            if TERMINATING.load(Ordering::Relaxed) {
                terminated = true;
                return CallbackProgression::Stop;
            }
            on_event(id)
        })?;
        match result {
            WaitSetRunResult::TerminationRequest => {
                TERMINATING.store(true, Ordering::Relaxed);
                return Ok(result);
            }
            WaitSetRunResult::StopRequest if terminated => {
                return Ok(WaitSetRunResult::TerminationRequest);
            }
            // EINTR: a SIGINT / SIGTERM is seen at the top of the loop; anything else waits on.
            WaitSetRunResult::Interrupt => continue,
            other => return Ok(other),
        }
    }
}

#[cfg(test)]
mod tests {
    use core::time::Duration;
    use std::sync::atomic::AtomicUsize;
    use std::sync::mpsc;

    use super::*;

    /// A handler that does nothing: its only effect is the `EINTR` of a blocked `epoll_wait`.
    extern "C" fn ignore(_: libc::c_int) {}

    #[test]
    fn a_signal_that_is_no_termination_request_does_not_end_the_loop() {
        // SAFETY: installs a handler that touches nothing for SIGUSR1, which nothing else in
        // this test binary uses; `sa_flags = 0` (no SA_RESTART) so `epoll_wait` fails EINTR.
        unsafe {
            let mut action: libc::sigaction = core::mem::zeroed();
            action.sa_sigaction = ignore as *const () as usize;
            action.sa_flags = 0;
            libc::sigemptyset(&mut action.sa_mask);
            assert_eq!(
                libc::sigaction(libc::SIGUSR1, &action, core::ptr::null_mut()),
                0
            );
        }
        static TICKS: AtomicUsize = AtomicUsize::new(0);
        let (tid_tx, tid_rx) = mpsc::channel();
        let (poked_tx, poked_rx) = mpsc::channel::<()>();
        let waiter = std::thread::spawn(move || {
            // SAFETY: `pthread_self` has no preconditions.
            tid_tx.send(unsafe { libc::pthread_self() }).unwrap();
            let waitset = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
            // A long interval: without the signals the loop would sleep for it.
            let _tick = waitset.attach_interval(Duration::from_millis(200)).unwrap();
            run_event_loop(&waitset, |_| {
                // Stop on the first tick after the signals were sent.
                if poked_rx.try_recv().is_ok() {
                    return CallbackProgression::Stop;
                }
                TICKS.fetch_add(1, Ordering::Relaxed);
                CallbackProgression::Continue
            })
        });
        let thread = tid_rx.recv().unwrap();
        // Signals only interrupt a loop that is waiting: let it run its first tick.
        let start = std::time::Instant::now();
        while TICKS.load(Ordering::Relaxed) == 0 {
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "the loop never ticked"
            );
            std::thread::yield_now();
        }
        for _ in 0..5 {
            std::thread::sleep(Duration::from_millis(30));
            // SAFETY: `thread` is the live waiter thread (it only ends after `poked_tx`).
            assert_eq!(unsafe { libc::pthread_kill(thread, libc::SIGUSR1) }, 0);
        }
        poked_tx.send(()).unwrap();
        let result = waiter.join().unwrap().unwrap();
        assert_eq!(result, WaitSetRunResult::StopRequest);
        assert!(!termination_requested());
    }
}
