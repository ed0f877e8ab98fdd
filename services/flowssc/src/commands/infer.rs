//! `flowssc infer`: the whole model in one process over every frame of a KITTI-layout root,
//! writing `OUT/sequences/SS/predictions/NNNNNN.label` (original ids).

use std::path::PathBuf;

use anyhow::{Context, bail};
use flowssc_model::ModelConfig;
use flowssc_scene::Calib;
use flowssc_scene::coarse::{LabelEncoding, read_prediction};
use flowssc_scene::image_io::read_png;
use flowssc_scene::kitti::{KittiRoot, list_frames};
use flowssc_scene::npy::{NpyDtype, write_grid};
use flowssc_scene::voxel_io::write_label;

use crate::engine::{CoarseInput, Engine, StageTimes, resolve_weights};

/// Arguments of `flowssc infer`.
#[derive(clap::Args)]
pub struct InferArgs {
    /// Model config: a preset (tiny, edge, paper) or a TOML file.
    #[arg(long, default_value = "tiny")]
    pub model: String,
    /// Weights (safetensors). Without it, deterministic random weights (seed 0) are used.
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
    /// Also write the coarse labels to `OUT/sequences/SS/coarse/NNNNNN.label`.
    #[arg(long)]
    pub write_coarse: bool,
    /// Also write a picture per frame to `OUT/sequences/SS/render/NNNNNN.png` (camera image,
    /// coarse and refined grids in the isometric view, with a legend).
    #[arg(long)]
    pub png: bool,
}

/// Runs the subcommand.
pub fn run(args: InferArgs) -> anyhow::Result<()> {
    let cfg = ModelConfig::load(&args.model)
        .with_context(|| format!("loading model config `{}`", args.model))?;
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
    let data = KittiRoot::new(&args.data);
    let out = KittiRoot::new(&args.out);
    let sequences = data.list_sequences()?;
    if sequences.is_empty() {
        bail!("{}: no sequences/SS folders found", args.data.display());
    }
    let mut total = StageTimes::default();
    let mut frames_done = 0usize;
    for seq in &sequences {
        let frames = list_frames(&data.sequence_dir(seq).join("image_2"), "png")?;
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
            write_label(&path, &result.refined)?;
            if args.npy {
                write_grid(
                    &path.with_extension("npy"),
                    &result.refined,
                    NpyDtype::U8,
                    LabelEncoding::ClassIndices,
                )?;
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
                crate::picture::write_frame_picture(
                    &png_path,
                    image.as_ref(),
                    &result.coarse,
                    &result.refined,
                )?;
            }
            if args.write_coarse {
                let coarse_path = out
                    .sequence_dir(seq)
                    .join("coarse")
                    .join(format!("{frame}.label"));
                write_label(&coarse_path, &result.coarse)?;
            }
            let t = result.times;
            println!(
                "{seq}/{frame}: coarse {:7.1} ms  refine {:7.1} ms ({} tokens, {steps} step{})  decode {:7.1} ms  -> {}",
                t.coarse_ms,
                t.refine_ms,
                result.tokens,
                if steps == 1 { "" } else { "s" },
                t.decode_ms,
                path.display()
            );
            total.coarse_ms += t.coarse_ms;
            total.refine_ms += t.refine_ms;
            total.decode_ms += t.decode_ms;
            frames_done += 1;
        }
    }
    if frames_done == 0 {
        bail!(
            "{}: no frames (sequences/SS/image_2/*.png) found",
            args.data.display()
        );
    }
    let n = frames_done as f64;
    println!(
        "{frames_done} frames, model {} ({}), mean per frame: coarse {:.1} ms, refine {:.1} ms, decode {:.1} ms, total {:.1} ms",
        cfg.name,
        weights.display(),
        total.coarse_ms / n,
        total.refine_ms / n,
        total.decode_ms / n,
        (total.coarse_ms + total.refine_ms + total.decode_ms) / n
    );
    Ok(())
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
