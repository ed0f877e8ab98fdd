//! Per-process set-up of a stage: die with the supervisor, CPU pinning, thread pool size.

use crate::config::StageConfig;

/// Environment variable through which the supervisor tells a stage its own pid.
pub const SUPERVISOR_PID_ENV: &str = "FLOWSSC_SUPERVISOR_PID";

/// Errors of the process set-up.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// `prctl(PR_SET_PDEATHSIG)` failed.
    #[error("cannot request the parent-death signal: {0}")]
    DeathSignal(std::io::Error),
    /// The supervisor died before this stage armed its parent-death signal.
    #[error("supervisor (pid {0}) is gone")]
    Orphaned(i32),
    /// `sched_setaffinity` failed.
    #[error("cannot pin to cores {cores:?}: {source}")]
    Affinity {
        /// The configured cores.
        cores: Vec<usize>,
        /// The OS error.
        source: std::io::Error,
    },
    /// The thread pool could not be built.
    #[error("cannot build a thread pool of {threads} threads: {message}")]
    ThreadPool {
        /// Configured threads.
        threads: usize,
        /// rayon's message.
        message: String,
    },
}

/// The supervisor's pid from the environment, when this process was started by one.
pub fn supervisor_pid() -> Option<i32> {
    std::env::var(SUPERVISOR_PID_ENV).ok()?.parse().ok()
}

/// Asks the kernel to send SIGTERM when the parent (the supervisor) dies, then checks that the
/// parent is still the supervisor (it may have died before the request). SIGTERM ends the
/// stage's WaitSet loop, so the stage shuts down cleanly instead of lingering as an orphan.
pub fn exit_with_parent(supervisor: i32) -> Result<(), ProcessError> {
    // SAFETY: PR_SET_PDEATHSIG takes a signal number as its only argument and touches no memory.
    let rc = unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong) };
    if rc != 0 {
        return Err(ProcessError::DeathSignal(std::io::Error::last_os_error()));
    }
    if !parent_is(supervisor) {
        return Err(ProcessError::Orphaned(supervisor));
    }
    Ok(())
}

/// Whether this process's parent is still `pid`.
pub fn parent_is(pid: i32) -> bool {
    std::os::unix::process::parent_id() as i32 == pid
}

/// Pins the calling thread (and the threads it starts later) to the configured cores, then sizes
/// the global rayon pool. Call before any other thread starts.
pub fn apply_stage_resources(config: &StageConfig) -> Result<(), ProcessError> {
    if !config.cores.is_empty() {
        pin_to_cores(&config.cores)?;
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(config.threads)
        .build_global()
        .map_err(|e| ProcessError::ThreadPool {
            threads: config.threads,
            message: e.to_string(),
        })
}

fn pin_to_cores(cores: &[usize]) -> Result<(), ProcessError> {
    let error = |source| ProcessError::Affinity {
        cores: cores.to_vec(),
        source,
    };
    // SAFETY: cpu_set_t is a plain bit array; all zeros is the empty set.
    let mut set: libc::cpu_set_t = unsafe { core::mem::zeroed() };
    let capacity = 8 * core::mem::size_of::<libc::cpu_set_t>();
    for &core in cores {
        if core >= capacity {
            return Err(error(std::io::Error::from_raw_os_error(libc::EINVAL)));
        }
        // SAFETY: `core` is below the set's capacity (checked above); CPU_SET writes one bit.
        unsafe { libc::CPU_SET(core, &mut set) };
    }
    // SAFETY: pid 0 = the calling thread; `set` is a valid cpu_set_t of the size passed.
    let rc = unsafe { libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc != 0 {
        return Err(error(std::io::Error::last_os_error()));
    }
    Ok(())
}
