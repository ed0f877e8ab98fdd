//! `flowssc synth`: writes a synthetic KITTI-layout driving-scene dataset.
//!
//! ```text
//! flowssc synth --out DIR --frames N --seed S [--sequence SS (default 08)] [--start F] [--step-m M]
//! ```
//!
//! Writes `DIR/sequences/SS/calib.txt`, `image_2/NNNNNN.png` and
//! `voxels/NNNNNN.{label,invalid,bin}` (`.label` in original ids). Frames are generated in
//! parallel; each is a pure function of (seed, sequence, frame), so the bytes do not depend on
//! the thread count.

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::Context;
use flowssc_scene::synth::{self, SynthConfig, World, dataset};
use rayon::prelude::*;

/// Arguments of `flowssc synth`.
#[derive(clap::Args)]
pub struct SynthArgs {
    /// Output root; files go to `OUT/sequences/SS/`.
    #[arg(long)]
    pub out: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = 10)]
    pub frames: u32,
    /// Dataset seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Sequence number (each is a different street). The default, 08, matches the calibration
    /// and image size written (KITTI sequence 08: 1226x370).
    #[arg(long, default_value_t = 8)]
    pub sequence: u32,
    /// First frame number.
    #[arg(long, default_value_t = 0)]
    pub start: u32,
    /// Metres the ego advances per frame.
    #[arg(long = "step-m", default_value_t = 4.0)]
    pub step_m: f64,
}

/// Runs the subcommand.
pub fn run(args: SynthArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.step_m.is_finite() && args.step_m >= 0.0,
        "--step-m: expected a finite number >= 0, found {}",
        args.step_m
    );
    let last = args
        .start
        .checked_add(args.frames)
        .filter(|&end| end <= 1_000_000)
        .with_context(|| {
            format!(
                "--start {} + --frames {}: frame numbers must stay below 1000000",
                args.start, args.frames
            )
        })?;
    let config = SynthConfig {
        seed: args.seed,
        sequence: args.sequence,
        step_m: args.step_m,
    };
    dataset::write_calib(&args.out, args.sequence)?;
    let started = Instant::now();
    let done = AtomicUsize::new(0);
    let total = args.frames as usize;
    (args.start..last).into_par_iter().try_for_each_init(
        World::new,
        |world, frame| -> anyhow::Result<()> {
            let data = synth::generate_in(&config, u64::from(frame), world);
            dataset::write_frame(&args.out, args.sequence, frame, &data)?;
            let n = done.fetch_add(1, Ordering::Relaxed) + 1;
            if n.is_multiple_of(50) || n == total {
                tracing::info!(frames = n, of = total, "synthetic frames written");
            }
            Ok(())
        },
    )?;
    let secs = started.elapsed().as_secs_f64();
    tracing::info!(
        frames = total,
        seconds = format!("{secs:.1}"),
        threads = rayon::current_num_threads(),
        out = %args.out.display(),
        "synthetic dataset written"
    );
    Ok(())
}
