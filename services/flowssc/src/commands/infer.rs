//! `flowssc infer`: the whole model in one process over every frame of a KITTI-layout root,
//! writing `OUT/sequences/SS/predictions/NNNNNN.label` (original ids).

use std::path::PathBuf;

use anyhow::{Context, bail};
use flowssc_model::ModelConfig;
use flowssc_model::config::RuntimeDtype;
use flowssc_scene::Calib;
use flowssc_scene::coarse::{LabelEncoding, read_prediction};
use flowssc_scene::image_io::read_png;
use flowssc_scene::kitti::{KittiRoot, list_frames};
use flowssc_scene::npy::{NpyDtype, write_f32_array, write_grid};
use flowssc_scene::voxel_io::write_label;

use crate::commands::infer_timings::{FrameTimings, TimingsReport, mean_of, write_report};
use crate::engine::{CoarseInput, Engine, StageMs, StageTimes, resolve_weights};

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
    #[arg(long)]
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
    /// Runtime dtype override (`f32` or `bf16`); default: the config's.
    #[arg(long, value_parser = ["f32", "bf16"])]
    pub dtype: Option<String>,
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
}

/// Runs the subcommand.
pub fn run(args: InferArgs) -> anyhow::Result<()> {
    let mut cfg = ModelConfig::load(&args.model)
        .with_context(|| format!("loading model config `{}`", args.model))?;
    match args.dtype.as_deref() {
        Some("f32") => cfg.runtime.dtype = RuntimeDtype::F32,
        Some("bf16") => cfg.runtime.dtype = RuntimeDtype::Bf16,
        Some(other) => bail!("--dtype: expected f32 or bf16, found `{other}`"),
        None => {}
    }
    let weights = resolve_weights(&cfg, args.weights.as_deref())?;
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(t) = args.threads {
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
    let mut total = StageTimes::default();
    let mut warm = StageTimes::default();
    let mut frames_done = 0usize;
    let mut timings = Vec::new();
    let max_frames = args.max_frames.unwrap_or(usize::MAX);
    for seq in &sequences {
        let mut frames = list_frames(&data.sequence_dir(seq).join("image_2"), "png")?;
        frames.truncate(max_frames - frames_done);
        let calib = match &args.coarse_from {
            None => Some(Calib::read(&data.calib_path(seq))?),
            Some(_) => None,
        };
        for frame in &frames {
            let frame_id: u64 = frame
                .parse()
                .with_context(|| format!("frame name {frame} of sequence {seq} is not a number"))?;
            let result = match &args.coarse_from {
                Some(dir) => {
                    let coarse = read_coarse(dir, seq, frame, args.coarse_class_indices)?;
                    engine.run(CoarseInput::External(&coarse), steps, args.seed, frame_id)?
                }
                None => {
                    let image = read_png(&data.image_path(seq, frame))?;
                    let calib = calib.as_ref().expect("calib read for image input");
                    engine.run(
                        CoarseInput::Image {
                            image: &image,
                            calib,
                        },
                        steps,
                        args.seed,
                        frame_id,
                    )?
                }
            };
            let path = out.prediction_path(seq, frame);
            write_label(&path, result.refined)?;
            if args.npy {
                write_grid(
                    &path.with_extension("npy"),
                    result.refined,
                    NpyDtype::U8,
                    LabelEncoding::ClassIndices,
                )?;
            }
            if let Some(logits) = result.logits {
                let [gx, gy, gz] = cfg.grid.size;
                let path = out
                    .sequence_dir(seq)
                    .join("logits")
                    .join(format!("{frame}.npy"));
                write_f32_array(&path, &[gx, gy, gz, logits.len() / (gx * gy * gz)], logits)?;
            }
            if args.png {
                let png_path = out
                    .sequence_dir(seq)
                    .join("render")
                    .join(format!("{frame}.png"));
                let image = match &args.coarse_from {
                    None => Some(read_png(&data.image_path(seq, frame))?),
                    Some(_) => None,
                };
                let truth =
                    crate::picture::read_truth(&data.voxels_dir(seq), frame, result.refined.dims());
                crate::picture::write_frame_picture(
                    &png_path,
                    image.as_ref(),
                    result.coarse,
                    result.refined,
                    truth.as_ref(),
                )?;
            }
            if args.write_coarse {
                let coarse_path = out
                    .sequence_dir(seq)
                    .join("coarse")
                    .join(format!("{frame}.label"));
                write_label(&coarse_path, result.coarse)?;
            }
            let t = result.times;
            let w = t.wall;
            println!(
                "{seq}/{frame}: coarse {:7.1} ms  encode {:7.1} ms ({} tokens)  dit {:7.1} ms ({steps} step{}, {:.1} ms/step)  decode {:7.1} ms  total {:7.1} ms (cpu {:.0} ms)  -> {}",
                w.coarse,
                w.encode,
                result.tokens,
                w.sample,
                if steps == 1 { "" } else { "s" },
                w.sample / f64::from(steps),
                w.decode,
                w.total(),
                t.cpu.total(),
                path.display()
            );
            if args.timings_json.is_some() {
                timings.push(FrameTimings::new(seq, frame, result.tokens, &t, steps));
            }
            total.add(&t);
            if frames_done > 0 {
                warm.add(&t);
            }
            frames_done += 1;
            if frames_done >= max_frames {
                break;
            }
        }
        if frames_done >= max_frames {
            break;
        }
    }
    if frames_done == 0 {
        bail!(
            "{}: no frames (sequences/SS/image_2/*.png) found",
            args.data.display()
        );
    }
    println!(
        "{frames_done} frames, model {} ({:?}, {} threads, {}), mean per frame: {}",
        cfg.name,
        cfg.runtime.dtype,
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
            dtype: cfg.runtime.dtype,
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

/// Reads another method's prediction for `seq/frame` (`.label`, else `.npy`).
fn read_coarse(
    dir: &std::path::Path,
    seq: &str,
    frame: &str,
    class_indices: bool,
) -> anyhow::Result<flowssc_scene::LabelGrid> {
    let root = KittiRoot::new(dir);
    let label = root.prediction_path(seq, frame);
    let npy = label.with_extension("npy");
    let (path, encoding) = if label.exists() {
        let encoding = if class_indices {
            LabelEncoding::ClassIndices
        } else {
            LabelEncoding::OriginalIds
        };
        (label, encoding)
    } else if npy.exists() {
        (npy, LabelEncoding::ClassIndices)
    } else {
        bail!(
            "no coarse prediction for {seq}/{frame}: expected {} or {}",
            label.display(),
            npy.display()
        );
    };
    Ok(read_prediction(&path, encoding)?)
}
