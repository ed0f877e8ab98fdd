//! Log set-up shared by every subcommand: `tracing` to standard error.

/// Installs a `tracing` subscriber writing to standard error with the given filter
/// (falls back to `info` when the filter does not parse).
pub fn init(filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_new(filter)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}
