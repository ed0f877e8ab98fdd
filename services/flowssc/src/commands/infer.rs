//! `flowssc infer`: the whole model in one process over every frame of a KITTI-layout root,
//! writing `OUT/sequences/SS/predictions/NNNNNN.label` (original ids) and the frame manifest
//! `OUT/sequences/SS/frames.csv` (as `flowssc run` does). A bad frame (unreadable image, an
//! image of another size than its sequence's first readable one, unreadable calibration or
//! coarse input, a failed write) is dropped with a warning naming the file and
//! recorded in the manifest with its reason, and the run goes on; it then exits 3
//! (`--fail-fast`: stops at the first, exit 1). A full or read-only output file system stops
//! the run (exit 1) with the manifest consistent so far.

use std::path::PathBuf;

use anyhow::{Context, bail};
use flowssc_decode::{FrameStatus, Manifest};
use flowssc_model::ModelConfig;
use flowssc_model::config::DtypeChoice;
use flowssc_scene::Calib;
use flowssc_scene::image_size::ExpectedSize;
use flowssc_scene::kitti::{KittiRoot, list_frames};
use flowssc_wire::{DROP_REASONS, DropReason, reason_counts_text};

use crate::commands::infer_frame::{FrameFailure, FrameJob};
use crate::commands::infer_timings::{FrameTimings, TimingsReport, mean_of, write_report};
use crate::engine::{Engine, StageMs, StageTimes, resolve_weights};
use crate::exit::DroppedFrames;

/// Arguments of `flowssc infer`.
#[derive(clap::Args)]
pub struct InferArgs {
    /// Model config: a preset (tiny, edge, paper) or a TOML file.
    #[arg(long, default_value = "edge")]
    pub model: String,
    /// Weights (safetensors). Without it: the trained weights shipped for the preset
    /// (`weights/NAME/flowssc-NAME.safetensors`), else deterministic random weights (seed 0).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// KITTI-layout root with `sequences/SS/image_2/*.png` and `calib.txt`.
    #[arg(long, default_value = "data/demo")]
    pub data: PathBuf,
    /// Output root: predictions go to `OUT/sequences/SS/predictions/NNNNNN.label`.
    #[arg(long)]
    pub out: PathBuf,
    /// Take another method's predictions (`DIR/sequences/SS/predictions/NNNNNN.label` or
    /// `.npy`) as the coarse input instead of the built-in coarse predictor.
    #[arg(long)]
    pub coarse_from: Option<PathBuf>,
    /// The `--coarse-from` `.label` files hold class indices 0..19 instead of original ids.
    #[arg(long)]
    pub coarse_class_indices: bool,
    /// Sampler steps (a power of two, 1 to 128); default: the config's.
    #[arg(long, value_parser = crate::args::parse_steps)]
    pub steps: Option<u32>,
    /// Noise seed (with the frame id it keys each frame's noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Also write `NNNNNN.npy` (uint8 class indices) next to each `.label`.
    #[arg(long)]
    pub npy: bool,
    /// Also write the refined labels' class logits (float32 `.npy` of shape `[Gx, Gy, Gz, 20]` at
    /// the model grid, the labels being their argmax) to `OUT/sequences/SS/logits/NNNNNN.npy`.
    /// 168 MB per frame at 256 x 256 x 32; the decoder runs without its fused last layer.
    #[arg(long)]
    pub logits: bool,
    /// Also write the coarse labels to `OUT/sequences/SS/coarse/NNNNNN.label`.
    #[arg(long)]
    pub write_coarse: bool,
    /// Runtime dtype (`auto`: bf16 where the CPU has avx512_bf16, f32 elsewhere; `f32`;
    /// `bf16`); default: the config's (the presets say `auto`).
    #[arg(long, value_parser = DtypeChoice::parse)]
    pub dtype: Option<DtypeChoice>,
    /// Run at most this many frames (in sequence and frame order).
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// Print the peak resident set size (`VmHWM` of `/proc/self/status`) at the end.
    #[arg(long)]
    pub report_rss: bool,
    /// Also write a picture per frame to `OUT/sequences/SS/render/NNNNNN.png` (camera image,
    /// coarse, refined and, where the root has it, ground-truth grids in the isometric view,
    /// with a legend).
    #[arg(long)]
    pub png: bool,
    /// Also write every frame's stage timings (wall and on-CPU ms, with the means) as JSON to
    /// this file, for scripts (`reference/flowssc_ref/bench_peers.py`).
    #[arg(long)]
    pub timings_json: Option<PathBuf>,
    /// Stop at the first bad frame (exit 1) instead of dropping it and going on.
    #[arg(long)]
    pub fail_fast: bool,
    /// Make every output durable before it counts as written: each file and the manifest are
    /// `fsync`ed (and their directory), so they survive a power loss. Slower.
    #[arg(long)]
    pub fsync: bool,
}

/// Runs the subcommand.
pub fn run(args: InferArgs) -> anyhow::Result<()> {
    let mut cfg = ModelConfig::load(&args.model)
        .with_context(|| format!("loading model config `{}`", args.model))?;
    if let Some(choice) = args.dtype {
        cfg.runtime.dtype = choice;
    }
    crate::args::check_input_root(&args.data, "--data").map_err(anyhow::Error::msg)?;
    let weights = resolve_weights(&cfg, args.weights.as_deref())?;
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(t) = crate::args::thread_count(args.threads).map_err(anyhow::Error::msg)? {
        builder = builder.num_threads(t);
    }
    let pool = builder.build().context("building the thread pool")?;
    pool.install(|| infer(&args, &cfg, &weights))
}

fn infer(args: &InferArgs, cfg: &ModelConfig, weights: &std::path::Path) -> anyhow::Result<()> {
    let steps = args.steps.unwrap_or(cfg.sampler.default_steps);
    let mut engine = Engine::new(cfg, weights)?;
    engine.keep_logits(args.logits);
    let data = KittiRoot::new(&args.data);
    let out = KittiRoot::new(&args.out);
    let sequences = data.list_sequences()?;
    if sequences.is_empty() {
        bail!("{}: no sequences/SS folders found", args.data.display());
    }
    if args.max_frames == Some(0) {
        bail!("--max-frames: expected at least 1, found 0");
    }
    flowssc_scene::set_durable_writes(args.fsync);
    let mut manifest = Manifest::new(KittiRoot::new(&args.out)).durable(args.fsync);
    manifest
        .start_afresh(sequences.iter().map(String::as_str))
        .map_err(anyhow::Error::msg)?;
    let job = FrameJob {
        args,
        cfg,
        data: &data,
        out: &out,
        steps,
    };
    let mut total = StageTimes::default();
    let mut warm = StageTimes::default();
    let mut frames_done = 0usize;
    let mut frames_seen = 0usize;
    let mut dropped = [0u64; DROP_REASONS];
    let mut timings = Vec::new();
    let max_frames = args.max_frames.unwrap_or(usize::MAX);
    'sequences: for seq in &sequences {
        let mut frames = list_frames(&data.sequence_dir(seq).join("image_2"), "png")?;
        frames.truncate(max_frames - frames_seen);
        // A sequence whose calibration cannot be read drops each of its frames.
        let calib = match &args.coarse_from {
            None => Calib::read(&data.calib_path(seq))
                .map(Some)
                .map_err(|e| (DropReason::Calibration, anyhow::Error::new(e))),
            Some(_) => Ok(None),
        };
        // Every image of a sequence must have the size of its first readable, plausible one.
        let size = match &args.coarse_from {
            None => ExpectedSize::of_sequence(
                seq,
                frames.iter().map(|f| (f.as_str(), data.image_path(seq, f))),
            ),
            Some(_) => None,
        };
        for frame in &frames {
            frames_seen += 1;
            let outcome = match &calib {
                Ok(calib) => job.run(&mut engine, seq, frame, calib.as_ref(), size.as_ref()),
                Err((reason, e)) => Err(FrameFailure {
                    reason: *reason,
                    error: anyhow::anyhow!("{e:#}"),
                    stops_run: false,
                }),
            };
            let done = match outcome {
                Ok(done) => done,
                Err(failure) => {
                    let stop = failure.stops_run || args.fail_fast;
                    let reason = failure.reason;
                    let error = failure
                        .error
                        .context(format!("frame {seq}/{frame} dropped ({reason})"));
                    if stop {
                        let _ = manifest.record(seq, frame, FrameStatus::Dropped(reason));
                        return Err(error.context(if args.fail_fast {
                            "stopped at the first bad frame (--fail-fast)"
                        } else {
                            "stopped: the output file system refuses writes"
                        }));
                    }
                    eprintln!("warning: {error:#}");
                    dropped[reason.code() as usize] += 1;
                    manifest
                        .record(seq, frame, FrameStatus::Dropped(reason))
                        .map_err(anyhow::Error::msg)?;
                    if frames_seen >= max_frames {
                        break 'sequences;
                    }
                    continue;
                }
            };
            manifest
                .record(seq, frame, FrameStatus::Ok)
                .map_err(anyhow::Error::msg)?;
            let t = done.times;
            let w = t.wall;
            println!(
                "{seq}/{frame}: coarse {:7.1} ms  encode {:7.1} ms ({} tokens)  dit {:7.1} ms ({steps} step{}, {:.1} ms/step)  decode {:7.1} ms  total {:7.1} ms (cpu {:.0} ms)  -> {}",
                w.coarse,
                w.encode,
                done.tokens,
                w.sample,
                if steps == 1 { "" } else { "s" },
                w.sample / f64::from(steps),
                w.decode,
                w.total(),
                t.cpu.total(),
                done.path.display()
            );
            if args.timings_json.is_some() {
                timings.push(FrameTimings::new(seq, frame, done.tokens, &t, steps));
            }
            total.add(&t);
            if frames_done > 0 {
                warm.add(&t);
            }
            frames_done += 1;
            if frames_seen >= max_frames {
                break 'sequences;
            }
        }
    }
    if frames_seen == 0 {
        bail!(
            "{}: no frames (sequences/SS/image_2/*.png) found",
            args.data.display()
        );
    }
    let lost: u64 = dropped.iter().sum();
    if frames_done == 0 {
        bail!(
            "{}: none of its {frames_seen} frames could be run ({}; the warnings above name each file)",
            args.data.display(),
            reason_counts_text(&dropped)
        );
    }
    println!(
        "{frames_done} frames, model {} ({}, {} threads, {}), mean per frame: {}",
        cfg.name,
        cfg.runtime_dtype_text(),
        rayon::current_num_threads(),
        weights.display(),
        summary(&total.scaled(frames_done as f64), steps)
    );
    if frames_done > 1 {
        println!(
            "mean without the first frame (warm scratch, {} frames): {}",
            frames_done - 1,
            summary(&warm.scaled((frames_done - 1) as f64), steps)
        );
    }
    if let Some(path) = &args.timings_json {
        let report = TimingsReport {
            model: cfg.name.clone(),
            dtype: cfg.runtime_dtype(),
            threads: rayon::current_num_threads(),
            steps,
            seed: args.seed,
            isa: format!("{:?}", flowssc_kernels::Isa::active()),
            weights: weights.display().to_string(),
            coarse_source: if args.coarse_from.is_some() {
                "external"
            } else {
                "image"
            },
            mean: mean_of(&timings).expect("at least one frame ran"),
            warm_mean: timings.get(1..).and_then(mean_of),
            frames: timings,
        };
        write_report(path, &report)?;
    }
    if args.report_rss {
        match peak_rss_kib() {
            Some(kib) => println!(
                "peak RSS {kib} KiB ({:.2} GiB)",
                kib as f64 / (1024.0 * 1024.0)
            ),
            None => println!("peak RSS unavailable (no VmHWM in /proc/self/status)"),
        }
    }
    println!(
        "{frames_seen} frames in, {frames_done} written, {lost} dropped{}",
        if lost > 0 {
            format!(" ({})", reason_counts_text(&dropped))
        } else {
            String::new()
        }
    );
    if lost > 0 {
        return Err(DroppedFrames {
            dropped: lost,
            frames: frames_seen as u64,
        }
        .into());
    }
    Ok(())
}

/// Mean stage times: wall clock, then on-CPU time of all threads.
fn summary(t: &StageTimes, steps: u32) -> String {
    let line = |m: &StageMs| {
        format!(
            "coarse {:.1} ms, encode {:.1} ms, dit {:.1} ms ({:.1} ms/step), decode {:.1} ms, total {:.1} ms",
            m.coarse,
            m.encode,
            m.sample,
            m.sample / f64::from(steps),
            m.decode,
            m.total()
        )
    };
    format!(
        "wall: {}\n  on-CPU (all threads): {}",
        line(&t.wall),
        line(&t.cpu)
    )
}

/// Peak resident set size of this process in KiB (`VmHWM`), where the kernel reports it.
fn peak_rss_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}
