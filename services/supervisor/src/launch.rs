//! How the supervisor starts a stage process, and signals it.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};

use flowssc_wire::Stage;

use flowssc_stage::{RESTARTS_ENV, RESUME_AT_ENV, RUN_DIR_ENV, SUPERVISOR_PID_ENV};

use crate::supervise::SuperviseError;

/// How to start a stage process: `<exe> <args...> <stage-name> --config <path>`.
#[derive(Debug, Clone)]
pub struct Launcher {
    /// The executable (normally `std::env::current_exe()`, the `flowssc` binary).
    pub exe: PathBuf,
    /// Arguments before the stage name (`["stage"]` for `flowssc stage <name>`).
    pub args: Vec<String>,
    /// The config file every stage reads.
    pub config_path: PathBuf,
}

impl Launcher {
    /// Starts `stage` with the supervisor's private `run_dir` and the number of processes
    /// that ran the stage before (`restarts`) named in its environment; a restarted stage gets
    /// the sequence number to resume at.
    pub(crate) fn spawn(
        &self,
        stage: Stage,
        resume_at: Option<u64>,
        restarts: usize,
        run_dir: &Path,
    ) -> Result<Child, SuperviseError> {
        let mut command = Command::new(&self.exe);
        command
            .args(&self.args)
            .arg(stage.name())
            .arg("--config")
            .arg(&self.config_path)
            .env(SUPERVISOR_PID_ENV, std::process::id().to_string())
            .env(RUN_DIR_ENV, run_dir)
            .env(RESTARTS_ENV, restarts.to_string());
        if let Some(seq) = resume_at {
            command.env(RESUME_AT_ENV, seq.to_string());
        }
        command.spawn().map_err(|source| SuperviseError::Spawn {
            stage,
            exe: self.exe.clone(),
            source,
        })
    }
}

/// Sends `sig` to a child process of ours.
pub(crate) fn signal(child: &Child, sig: libc::c_int) {
    // SAFETY: kill() only takes a pid and a signal number; the pid is our own unreaped child, so
    // it cannot have been recycled for another process.
    unsafe { libc::kill(child.id() as libc::pid_t, sig) };
}
