//! Wakes the supervisor the moment a stage process dies, instead of at its next tick: a
//! SIGCHLD handler writes one byte into a pipe whose read end is attached to the supervisor's
//! wait set (the self-pipe trick). The tick stays as the backstop (and for stalls).
//!
//! The pipe and the handler are one per process, installed on first use and kept for the
//! process's life (a process may run several supervisors one after another, e.g. `bench
//! pipeline`); each supervisor drains the pipe on every wake-up.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicI32, Ordering};

use iceoryx2_bb_posix::file_descriptor::{FileDescriptor, FileDescriptorBased};
use iceoryx2_bb_posix::file_descriptor_set::SynchronousMultiplexing;

/// The pipe's write end, for the signal handler (-1 before installation).
static WRITE_END: AtomicI32 = AtomicI32::new(-1);
/// The pipe's read end once installed, or the error of the installation.
static READ_END: OnceLock<Result<i32, String>> = OnceLock::new();

/// The SIGCHLD handler: one byte into the pipe (async-signal-safe: `write` only, `errno` kept).
extern "C" fn on_child_exit(_signal: libc::c_int) {
    let fd = WRITE_END.load(Ordering::Relaxed);
    if fd < 0 {
        return;
    }
    // SAFETY: __errno_location returns this thread's errno slot, valid for the thread's life;
    // write(2) is async-signal-safe, and `byte` outlives the call. A full pipe (EAGAIN) already
    // holds a wake-up, so the result is ignored.
    unsafe {
        let errno = *libc::__errno_location();
        let byte = 1u8;
        libc::write(fd, (&byte as *const u8).cast(), 1);
        *libc::__errno_location() = errno;
    }
}

/// Creates the pipe and installs the handler; the read end.
fn install() -> Result<i32, String> {
    let mut fds = [-1; 2];
    // SAFETY: pipe2 writes two descriptors into the two-element array.
    if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC | libc::O_NONBLOCK) } != 0 {
        return Err(format!("pipe2: {}", std::io::Error::last_os_error()));
    }
    WRITE_END.store(fds[1], Ordering::Relaxed);
    // SAFETY: a zeroed sigaction is a valid value to fill in; the handler only calls
    // async-signal-safe functions; SA_NOCLDSTOP: a stopped child (SIGSTOP) is no exit.
    unsafe {
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = on_child_exit as *const () as libc::sighandler_t;
        action.sa_flags = libc::SA_RESTART | libc::SA_NOCLDSTOP;
        libc::sigemptyset(&mut action.sa_mask);
        if libc::sigaction(libc::SIGCHLD, &action, std::ptr::null_mut()) != 0 {
            return Err(format!(
                "sigaction(SIGCHLD): {}",
                std::io::Error::last_os_error()
            ));
        }
    }
    Ok(fds[0])
}

/// The read end of the child-exit pipe, to attach to a wait set.
#[derive(Debug)]
pub struct ChildExits {
    /// The read end (not owned: the pipe lives as long as the process).
    fd: i32,
    read: FileDescriptor,
}

impl ChildExits {
    /// The process's child-exit pipe, installed on first use.
    pub fn get() -> Result<Self, String> {
        let fd = READ_END.get_or_init(install).clone()?;
        let read = FileDescriptor::non_owning_new(fd)
            .ok_or_else(|| format!("child-exit pipe: descriptor {fd} is not open"))?;
        Ok(Self { fd, read })
    }

    /// Empties the pipe (call on every wake-up, or the wait set wakes at once again).
    pub fn drain(&self) {
        let mut buf = [0u8; 64];
        loop {
            // SAFETY: reads into a live local buffer of its length from our own descriptor.
            let n = unsafe { libc::read(self.fd, buf.as_mut_ptr().cast(), buf.len()) };
            if n <= 0 {
                break;
            }
        }
    }
}

impl FileDescriptorBased for ChildExits {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.read
    }
}

impl SynchronousMultiplexing for ChildExits {}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bytes waiting in the pipe after waiting up to 10 s for the first (the signal may be
    /// handled on another thread just after `wait` returns).
    fn pending_after_waiting(exits: &ChildExits, wait_ms: i32) -> i32 {
        let mut poll = libc::pollfd {
            fd: exits.fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one live pollfd.
        unsafe { libc::poll(&mut poll, 1, wait_ms) };
        let mut pending = 0;
        // SAFETY: FIONREAD writes the readable byte count into `pending`.
        unsafe { libc::ioctl(exits.fd, libc::FIONREAD, &mut pending) };
        pending
    }

    #[test]
    fn a_child_exit_writes_into_the_pipe_and_drain_empties_it() {
        let exits = ChildExits::get().unwrap();
        let mut child = std::process::Command::new("true").spawn().unwrap();
        child.wait().unwrap();
        assert!(
            pending_after_waiting(&exits, 10_000) > 0,
            "no wake-up byte after the child exited"
        );
        exits.drain();
        assert_eq!(pending_after_waiting(&exits, 0), 0);
        // The same pipe for every supervisor of the process.
        assert_eq!(ChildExits::get().unwrap().fd, exits.fd);
    }
}
