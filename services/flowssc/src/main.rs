//! `flowssc`: the single command-line entry point (`flowssc --help` lists the subcommands).

use clap::{Parser, Subcommand};
use flowssc_cli::commands;

/// FlowSSC monocular semantic scene completion on CPUs.
#[derive(Parser)]
#[command(name = "flowssc", version, about, propagate_version = true)]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), e.g. `info` or `flowssc_model=debug`.
    #[arg(long, global = true, default_value = "info", env = "FLOWSSC_LOG")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Measure kernels against this machine's own peaks.
    Bench(commands::bench::BenchArgs),
    /// Score predictions against ground truth with the official SemanticKITTI SSC metrics.
    Eval(commands::eval::EvalArgs),
    /// Render voxel grids (and camera images) to a PNG, or export PLY.
    Render(commands::render::RenderArgs),
    /// Generate a synthetic KITTI-layout driving-scene dataset.
    Synth(commands::synth::SynthArgs),
    /// Print parameters, FLOPs per stage and activation memory of a model config.
    ModelInfo(commands::model_info::ModelInfoArgs),
    /// Write deterministic random weights for a model config.
    InitWeights(commands::init_weights::InitWeightsArgs),
    /// Run the whole model in one process over a KITTI-layout dataset.
    Infer(commands::infer::InferArgs),
    /// Run the multi-process pipeline (supervisor + four stage processes) over a dataset.
    Run(commands::run::RunArgs),
    /// Run the live pipeline under random kills and stalls and report its invariants.
    Soak(commands::soak::SoakArgs),
    /// Play a folder of PNG images into a running pipeline's camera service (`source.kind = "service"`).
    Produce(commands::produce::ProduceArgs),
    /// Watch a running pipeline: rate, latency, drops, restarts, CPU, RSS, shared memory.
    Top(commands::top::TopArgs),
    /// Print the default pipeline config (`config/pipeline.toml`).
    GenConfig(commands::gen_config::GenConfigArgs),
    /// One process of the multi-process pipeline (started by the supervisor role).
    #[command(hide = true)]
    Stage(commands::stage::StageArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    flowssc_cli::logging::init(&cli.log);
    if let Err(e) = flowssc_cli::args::check_isa_env() {
        return flowssc_cli::exit::exit_status(Err(anyhow::Error::msg(e)));
    }
    let result = match cli.command {
        Command::Bench(args) => commands::bench::run(args),
        Command::Eval(args) => commands::eval::run(args),
        Command::Render(args) => commands::render::run(args),
        Command::Synth(args) => commands::synth::run(args),
        Command::ModelInfo(args) => commands::model_info::run(args),
        Command::InitWeights(args) => commands::init_weights::run(args),
        Command::Infer(args) => commands::infer::run(args),
        Command::Run(args) => commands::run::run(args),
        Command::Soak(args) => commands::soak::run(args),
        Command::Produce(args) => commands::produce::run(args),
        Command::Top(args) => commands::top::run(args),
        Command::GenConfig(args) => commands::gen_config::run(args),
        Command::Stage(args) => commands::stage::run(args),
    };
    flowssc_cli::exit::exit_status(result)
}
