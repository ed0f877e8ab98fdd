//! Command-line values checked the same way by every subcommand, before anything starts.

/// `--steps`: a power of two from 1 to 128 (the sampler's largest; a config may allow fewer,
/// which loading the model checks).
pub fn parse_steps(text: &str) -> Result<u32, String> {
    let steps: u32 = text
        .parse()
        .map_err(|_| format!("expected a power of two from 1 to 128, found `{text}`"))?;
    if !(1..=128).contains(&steps) || !steps.is_power_of_two() {
        return Err(format!(
            "expected a power of two from 1 to 128, found {steps}"
        ));
    }
    Ok(steps)
}

/// `--threads`: at least 1; more than the cores this process may use is capped to them with a
/// warning (oversubscribed threads only slow every frame down).
pub fn thread_count(requested: Option<usize>) -> Result<Option<usize>, String> {
    let Some(n) = requested else {
        return Ok(None);
    };
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    match n {
        0 => Err(format!(
            "--threads: expected 1 to {cores} (the cores available), found 0"
        )),
        n if n > cores => {
            eprintln!("warning: --threads {n}: only {cores} cores are available; using {cores}");
            Ok(Some(cores))
        }
        n => Ok(Some(n)),
    }
}

/// `FLOWSSC_ISA`, when set, names a dispatch path this CPU runs: checked once at start-up, so
/// a typo is one clear error instead of a panic in every stage process.
pub fn check_isa_env() -> Result<(), String> {
    match std::env::var(flowssc_kernels::dispatch::ISA_ENV) {
        Ok(name) => flowssc_kernels::Isa::parse(&name)
            .map(|_| ())
            .map_err(|e| e.to_string()),
        Err(_) => Ok(()),
    }
}

/// `--data`: a folder that exists (`what` names the flag or config key in the error).
pub fn check_input_root(path: &std::path::Path, what: &str) -> Result<(), String> {
    if path.is_dir() {
        Ok(())
    } else {
        Err(format!(
            "{what}: {}: expected a KITTI-layout folder (sequences/SS/...), found {}",
            path.display(),
            if path.exists() { "a file" } else { "nothing" }
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_are_powers_of_two_up_to_128() {
        for ok in [1, 2, 4, 64, 128] {
            assert_eq!(parse_steps(&ok.to_string()), Ok(ok));
        }
        for bad in ["0", "3", "256", "1000", "-1", "two"] {
            assert!(
                parse_steps(bad).unwrap_err().contains("power of two"),
                "{bad}"
            );
        }
    }

    #[test]
    fn threads_are_at_least_one_and_capped_to_the_cores() {
        let cores = std::thread::available_parallelism().unwrap().get();
        assert_eq!(thread_count(None), Ok(None));
        assert_eq!(thread_count(Some(1)), Ok(Some(1)));
        assert_eq!(thread_count(Some(999_999)), Ok(Some(cores)));
        assert!(thread_count(Some(0)).is_err());
    }
}
