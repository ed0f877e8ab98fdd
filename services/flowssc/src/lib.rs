//! The `flowssc` command line as a library: one module per subcommand, so integration tests and
//! other tools can call the same code the binary runs.

pub mod args;
pub mod commands;
pub mod engine;
pub mod exit;
pub mod logging;
pub mod picture;
