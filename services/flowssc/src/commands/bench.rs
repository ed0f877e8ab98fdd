//! `flowssc bench`: measurements against this machine's own peaks.
//!
//! `flowssc bench kernels [--json] [--filter NAME] [--threads 1,2] [--quick]` measures the f32
//! FMA peak, the `vdpbf16ps` peak and stream-copy bandwidth, then every kernel case at model
//! shapes, for each thread count, and reports value, peak and ratio (see
//! `flowssc_kernels::bench`).
//!
//! `flowssc bench pipeline [--frames N] [--json]` compares the pipeline's layouts (see
//! [`super::bench_pipeline`]).

use std::io::Write;

use anyhow::Context;
use flowssc_kernels::bench::{all_cases, harness, report};
use flowssc_kernels::dispatch::{ISA_ENV, Isa};

/// Arguments of `flowssc bench`.
#[derive(clap::Args)]
pub struct BenchArgs {
    /// What to measure.
    #[command(subcommand)]
    pub command: BenchCommand,
}

/// The `flowssc bench` subcommands.
#[derive(clap::Subcommand)]
pub enum BenchCommand {
    /// Kernels at model shapes against the f32 FMA, dpbf16 and bandwidth peaks of this CPU.
    Kernels(KernelsArgs),
    /// Latency and throughput of the pipeline: multi-process over shared memory, over copying
    /// sockets, and sequential in one process, on the same frames and weights.
    Pipeline(super::bench_pipeline::PipelineArgs),
    /// One stage of the copying-socket layout (started by `bench pipeline`).
    #[command(hide = true)]
    SocketStage(super::bench_pipeline::SocketStageArgs),
}

/// Arguments of `flowssc bench kernels`.
#[derive(clap::Args)]
pub struct KernelsArgs {
    /// Print one JSON object per line (peaks first, then cases) instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Only cases whose `kernel/dtype` contains this text (e.g. `gemm`, `attention/bf16`).
    #[arg(long)]
    pub filter: Option<String>,
    /// Thread counts to measure, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    pub threads: Vec<usize>,
    /// Short budgets (about 0.3 s per case) for a smoke run.
    #[arg(long)]
    pub quick: bool,
}

/// Runs the subcommand.
pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    match args.command {
        BenchCommand::Kernels(args) => kernels(args),
        BenchCommand::Pipeline(args) => super::bench_pipeline::run(args),
        BenchCommand::SocketStage(args) => super::bench_pipeline::run_socket_stage(args),
    }
}

fn kernels(args: KernelsArgs) -> anyhow::Result<()> {
    // A bad FLOWSSC_ISA is reported here rather than as a panic inside the first kernel.
    if let Ok(name) = std::env::var(ISA_ENV) {
        Isa::parse(&name).with_context(|| format!("checking {ISA_ENV}"))?;
    }
    let mut config = if args.quick {
        harness::HarnessConfig::quick(args.threads)
    } else {
        harness::HarnessConfig::full(args.threads)
    };
    config.filter = args.filter;
    let mut cases = all_cases();
    if let Some(filter) = &config.filter
        && !cases.iter().any(|c| c.matches(filter))
    {
        let known: Vec<String> = cases
            .iter()
            .map(|c| format!("{}/{}", c.kernel, c.dtype))
            .collect();
        anyhow::bail!(
            "--filter {filter:?} matches no kernel case; cases: {}",
            known.join(", ")
        );
    }
    let stdout = std::io::stdout();
    let mut write_error = None;
    let records = harness::run(&config, &mut cases, |record| {
        if args.json && write_error.is_none() {
            let mut out = stdout.lock();
            if let Err(err) = writeln!(out, "{}", record.to_json()).and_then(|()| out.flush()) {
                write_error = Some(err);
            }
        } else if !args.json {
            tracing::info!(
                kernel = record.kernel,
                shape = record.shape,
                threads = record.threads,
                value = record.value,
                unit = record.unit,
                "measured"
            );
        }
    })?;
    if let Some(err) = write_error {
        return Err(err).context("writing JSON lines to stdout");
    }
    if !args.json {
        println!(
            "cpu: {}, kernel path: {}",
            flowssc_kernels::cpu_model(),
            Isa::active().name()
        );
        print!("{}", report::table(&records));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    /// `flowssc bench ...` as a stand-alone parser.
    #[derive(Parser)]
    struct Cli {
        #[command(subcommand)]
        command: Top,
    }

    #[derive(clap::Subcommand)]
    enum Top {
        Bench(BenchArgs),
    }

    fn parse(args: &[&str]) -> KernelsArgs {
        let cli = Cli::try_parse_from(args).expect("parses");
        let Top::Bench(BenchArgs {
            command: BenchCommand::Kernels(k),
        }) = cli.command
        else {
            panic!("not `bench kernels`");
        };
        k
    }

    #[test]
    fn kernels_defaults_and_flags_parse() {
        let k = parse(&["flowssc", "bench", "kernels"]);
        assert_eq!(k.threads, [1, 2]);
        assert!(!k.json && !k.quick && k.filter.is_none());
        let k = parse(&[
            "flowssc",
            "bench",
            "kernels",
            "--json",
            "--quick",
            "--threads",
            "2,1,4",
            "--filter",
            "gemm",
        ]);
        assert_eq!(k.threads, [2, 1, 4]);
        assert!(k.json && k.quick);
        assert_eq!(k.filter.as_deref(), Some("gemm"));
    }

    #[test]
    fn pipeline_defaults_and_flags_parse() {
        let pipeline = |args: &[&str]| match Cli::try_parse_from(args).expect("parses").command {
            Top::Bench(BenchArgs {
                command: BenchCommand::Pipeline(p),
            }) => p,
            Top::Bench(_) => panic!("not `bench pipeline`"),
        };
        let p = pipeline(&["flowssc", "bench", "pipeline"]);
        assert_eq!((p.frames, p.model.as_str(), p.json), (30, "tiny", false));
        assert!(p.rate.is_none() && p.weights.is_none() && p.config.is_none());
        let p = pipeline(&[
            "flowssc", "bench", "pipeline", "--frames", "6", "--json", "--rate", "10", "--model",
            "edge",
        ]);
        assert_eq!((p.frames, p.model.as_str(), p.json), (6, "edge", true));
        assert_eq!(p.rate, Some(10.0));
        assert!(Cli::try_parse_from(["flowssc", "bench", "pipeline", "--frames", "x"]).is_err());
    }

    #[test]
    fn bad_thread_lists_and_missing_subcommands_are_rejected() {
        assert!(Cli::try_parse_from(["flowssc", "bench", "kernels", "--threads", "1,x"]).is_err());
        assert!(Cli::try_parse_from(["flowssc", "bench"]).is_err());
    }
}
