//! `flowssc eval`: the official SemanticKITTI SSC metrics of predictions against ground truth.
//!
//! `--pred` and `--gt` are KITTI-layout roots: predictions in `sequences/SS/predictions/
//! NNNNNN.label` (original ids, or class indices with `--pred-class-indices`), ground truth in
//! `sequences/SS/voxels/NNNNNN.label` + `.invalid`. Frames are matched by sequence and frame id;
//! a ground-truth frame without prediction, or a prediction without ground truth, is an error
//! unless `--allow-missing` (then only the frames present in both are scored, with a warning).
//! The confusion matrix is summed over all frames (see `flowssc_scene::metrics`).

use std::collections::BTreeSet;
use std::path::PathBuf;

use anyhow::{Context, bail};
use flowssc_scene::coarse::{LabelEncoding, read_prediction};
use flowssc_scene::grid::GridDims;
use flowssc_scene::kitti::{KittiRoot, list_frames};
use flowssc_scene::labels::CLASS_NAMES;
use flowssc_scene::metrics::{Confusion, MetricsError, Scores, range_mask};
use flowssc_scene::voxel_io;
use rayon::prelude::*;

/// Arguments of `flowssc eval`.
#[derive(clap::Args)]
pub struct EvalArgs {
    /// KITTI-layout root with `sequences/SS/predictions/NNNNNN.label`.
    #[arg(long, value_name = "DIR")]
    pub pred: PathBuf,
    /// KITTI-layout root with `sequences/SS/voxels/NNNNNN.label` and `.invalid`.
    #[arg(long, value_name = "DIR")]
    pub gt: PathBuf,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Score only voxels whose centre has x < M and |y| < M metres (VoxFormer's 12.8 / 25.6 /
    /// 51.2 m columns).
    #[arg(long, value_name = "M")]
    pub range: Option<f64>,
    /// Score the frames present in both roots instead of failing on a missing or extra frame.
    #[arg(long)]
    pub allow_missing: bool,
    /// The prediction `.label` files hold class indices 0..=19, not original ids.
    #[arg(long)]
    pub pred_class_indices: bool,
    /// Only these sequences (repeatable, e.g. `--sequence 08`); default: every sequence of the
    /// ground truth root that has a `voxels` directory.
    #[arg(long = "sequence", value_name = "SS")]
    pub sequences: Vec<String>,
}

type FrameKey = (String, String);

/// Runs the subcommand.
pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    if let Some(r) = args.range
        && !(r.is_finite() && r > 0.0)
    {
        bail!("--range: expected a positive number of metres, found {r}");
    }
    let gt_root = KittiRoot::new(&args.gt);
    let pred_root = KittiRoot::new(&args.pred);
    let gt_frames = collect_frames(&gt_root, &args.sequences, "voxels")
        .context("listing ground-truth frames")?;
    let pred_frames = collect_frames(&pred_root, &args.sequences, "predictions")
        .context("listing prediction frames")?;
    let frames = match_frames(&gt_frames, &pred_frames, args.allow_missing)?;

    let encoding = if args.pred_class_indices {
        LabelEncoding::ClassIndices
    } else {
        LabelEncoding::OriginalIds
    };
    let region = args.range.map(|r| range_mask(GridDims::FULL, r));
    let progress = indicatif::ProgressBar::new(frames.len() as u64);
    progress.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let per_frame: Vec<anyhow::Result<Confusion>> = frames
        .par_iter()
        .map(|(seq, frame)| {
            let result = score_frame(&gt_root, &pred_root, seq, frame, encoding, region.as_ref());
            progress.inc(1);
            result
        })
        .collect();
    progress.finish_and_clear();
    let mut confusion = Confusion::new();
    for result in per_frame {
        confusion.merge(&result?);
    }
    let scores = confusion.scores();
    if args.json {
        println!("{}", to_json(&scores, args.range));
    } else {
        print!("{}", table(&scores, args.range));
    }
    Ok(())
}

fn score_frame(
    gt_root: &KittiRoot,
    pred_root: &KittiRoot,
    seq: &str,
    frame: &str,
    encoding: LabelEncoding,
    region: Option<&flowssc_scene::VoxelMask>,
) -> anyhow::Result<Confusion> {
    let gt = voxel_io::read_label(&gt_root.voxel_path(seq, frame, "label"))?;
    let invalid = voxel_io::read_mask(&gt_root.voxel_path(seq, frame, "invalid"))?;
    let pred_path = pred_root.prediction_path(seq, frame);
    let pred = read_prediction(&pred_path, encoding)?;
    let mut confusion = Confusion::new();
    if let Err(err) = confusion.add_frame(&pred, &gt, Some(&invalid), region) {
        if let (MetricsError::Prediction { voxel, .. }, LabelEncoding::OriginalIds) =
            (&err, encoding)
            && let Some(id) = original_id_at(&pred_path, *voxel)
        {
            bail!(
                "{}: voxel {voxel} holds original id {id}, which semantic-kitti.yaml's learning_map sends to 0 and the SSC rule to ignore (255): a prediction must hold one of learning_map_inv's ids (0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81)",
                pred_path.display()
            );
        }
        return Err(anyhow::Error::new(err).context(pred_path.display().to_string()));
    }
    Ok(confusion)
}

/// The original id stored at `voxel` of a `.label` of original ids (for the error message of a
/// prediction voxel that maps to ignore).
fn original_id_at(path: &std::path::Path, voxel: usize) -> Option<u16> {
    if path.extension().and_then(|e| e.to_str()) != Some("label") {
        return None;
    }
    let bytes = std::fs::read(path).ok()?;
    let pair = bytes.get(2 * voxel..2 * voxel + 2)?;
    Some(u16::from_le_bytes([pair[0], pair[1]]))
}

/// Every (sequence, frame) with a `.label` in `ROOT/sequences/SS/<sub>/`.
fn collect_frames(
    root: &KittiRoot,
    only: &[String],
    sub: &str,
) -> anyhow::Result<BTreeSet<FrameKey>> {
    let sequences = if only.is_empty() {
        root.list_sequences()?
    } else {
        only.to_vec()
    };
    let mut out = BTreeSet::new();
    for seq in sequences {
        let dir = root.sequence_dir(&seq).join(sub);
        if !dir.is_dir() {
            if only.is_empty() {
                continue;
            }
            bail!(
                "{}: expected a directory of .label files, found none",
                dir.display()
            );
        }
        for frame in list_frames(&dir, "label")? {
            out.insert((seq.clone(), frame));
        }
    }
    Ok(out)
}

fn match_frames(
    gt: &BTreeSet<FrameKey>,
    pred: &BTreeSet<FrameKey>,
    allow_missing: bool,
) -> anyhow::Result<Vec<FrameKey>> {
    let missing: Vec<_> = gt.difference(pred).collect();
    let extra: Vec<_> = pred.difference(gt).collect();
    let show = |set: &[&FrameKey]| {
        let names: Vec<String> = set
            .iter()
            .take(5)
            .map(|(s, f)| format!("{s}/{f}"))
            .collect();
        let more = if set.len() > 5 { ", ..." } else { "" };
        format!("{}{more}", names.join(", "))
    };
    if !allow_missing && (!missing.is_empty() || !extra.is_empty()) {
        let mut msg = String::new();
        if !missing.is_empty() {
            msg += &format!(
                "{} ground-truth frame(s) without prediction ({}); ",
                missing.len(),
                show(&missing)
            );
        }
        if !extra.is_empty() {
            msg += &format!(
                "{} prediction(s) without ground truth ({}); ",
                extra.len(),
                show(&extra)
            );
        }
        bail!("{msg}pass --allow-missing to score the frames present in both");
    }
    if !missing.is_empty() || !extra.is_empty() {
        tracing::warn!(
            missing = missing.len(),
            extra = extra.len(),
            "scoring only the frames present in both roots"
        );
    }
    let both: Vec<FrameKey> = gt.intersection(pred).cloned().collect();
    if both.is_empty() {
        bail!(
            "no frame to score: no sequences/SS/voxels/NNNNNN.label in the ground truth matches a sequences/SS/predictions/NNNNNN.label"
        );
    }
    Ok(both)
}

fn to_json(s: &Scores, range: Option<f64>) -> serde_json::Value {
    let class_iou: serde_json::Map<String, serde_json::Value> = CLASS_NAMES[1..]
        .iter()
        .zip(&s.class_iou[1..])
        .map(|(name, &v)| (name.to_string(), serde_json::json!(v)))
        .collect();
    serde_json::json!({
        "frames": s.frames,
        "range_m": range,
        "iou": s.iou,
        "precision": s.precision,
        "recall": s.recall,
        "miou": s.miou,
        "class_iou": class_iou,
    })
}

fn table(s: &Scores, range: Option<f64>) -> String {
    let mut out = String::new();
    let range = range.map_or("full grid".to_string(), |r| format!("range {r} m"));
    out += &format!("SemanticKITTI SSC, {} frame(s), {range}\n", s.frames);
    out += &format!("{:<16} {:>7}\n", "class", "IoU %");
    for (name, v) in CLASS_NAMES[1..].iter().zip(&s.class_iou[1..]) {
        out += &format!("{name:<16} {:>7.2}\n", 100.0 * v);
    }
    out += &format!("{}\n", "-".repeat(24));
    out += &format!("{:<16} {:>7.2}\n", "mIoU", 100.0 * s.miou);
    out += &format!("{:<16} {:>7.2}\n", "IoU (completion)", 100.0 * s.iou);
    out += &format!("{:<16} {:>7.2}\n", "precision", 100.0 * s.precision);
    out += &format!("{:<16} {:>7.2}\n", "recall", 100.0 * s.recall);
    out
}
