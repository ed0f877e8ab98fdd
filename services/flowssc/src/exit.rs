//! The exit status of `flowssc`: what a script can tell from it without parsing any output.
//!
//! | code | meaning |
//! | ---: | --- |
//! | 0 | done: every frame written (live mode: stopped by SIGINT/SIGTERM) |
//! | 1 | could not start or stopped early: bad config, weights or paths, a failed stage |
//! | 2 | the command line itself is wrong (clap's usage error) |
//! | 3 | finished, but some frames were dropped (each counted with its reason) |

use std::process::ExitCode;

/// Exit status of a run that finished with dropped frames.
pub const EXIT_DROPPED_FRAMES: u8 = 3;

/// A run that finished but did not write every frame: the error that `main` turns into exit
/// status [`EXIT_DROPPED_FRAMES`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("finished with {dropped} of {frames} frames dropped (reasons above)")]
pub struct DroppedFrames {
    /// Frames lost (every reason but `late`).
    pub dropped: u64,
    /// Frames the source sent.
    pub frames: u64,
}

/// The exit status of a subcommand's result, printing its error (the chain once) on stderr.
pub fn exit_status(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) if err.downcast_ref::<DroppedFrames>().is_some() => {
            eprintln!("warning: {err:#}");
            ExitCode::from(EXIT_DROPPED_FRAMES)
        }
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dropped_frames_exit_3_other_errors_1() {
        let dropped = anyhow::Error::new(DroppedFrames {
            dropped: 2,
            frames: 5,
        });
        assert_eq!(exit_status(Err(dropped)), ExitCode::from(3));
        assert_eq!(
            exit_status(Err(anyhow::anyhow!("bad config"))),
            ExitCode::FAILURE
        );
        assert_eq!(exit_status(Ok(())), ExitCode::SUCCESS);
    }
}
