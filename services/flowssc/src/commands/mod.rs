//! One module per subcommand; each has an `Args` struct (clap) and a `run` function.

pub mod bench;
pub mod bench_pipeline;
pub mod eval;
pub mod gen_config;
pub mod infer;
pub mod infer_frame;
pub mod infer_timings;
pub mod init_weights;
pub mod model_info;
pub mod produce;
pub mod render;
pub mod run;
pub mod soak;
pub mod stage;
pub mod synth;
pub mod top;
