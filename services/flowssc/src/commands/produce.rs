//! `flowssc produce`: plays a folder of PNG images into a running pipeline's camera service
//! (`source.kind = "service"`), as a camera driver would: each image is decoded straight into
//! the loaned shared-memory frame and sent with its capture time, at a steady rate. A
//! ready-made producer and the reference use of the `flowssc-producer` crate.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use flowssc_ingest::PngFrame;
use flowssc_producer::CameraProducer;
use flowssc_scene::kitti::list_frames;
use flowssc_stage::PipelineConfig;
use flowssc_wire::{now_ns, termination_requested};

/// Arguments of `flowssc produce`.
#[derive(clap::Args)]
pub struct ProduceArgs {
    /// Config of the running pipeline (`source.kind = "service"`: its prefix, QoS and camera).
    #[arg(long, default_value = "config/pipeline.toml")]
    pub config: PathBuf,
    /// Folder of PNG images of the camera's size (`*.png`, played in name order).
    #[arg(long)]
    pub images: PathBuf,
    /// Frames per second.
    #[arg(long, default_value_t = 10.0)]
    pub rate_hz: f64,
    /// Frames to send (0: every image once, or endless with `--loop`).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
    /// Start again after the last image.
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Mark the final frame LAST, so the pipeline finishes after it.
    #[arg(long)]
    pub last: bool,
    /// How long to wait for the pipeline's ingest to connect before the first frame.
    #[arg(long, default_value = "60s", value_parser = humantime::parse_duration)]
    pub wait: Duration,
    /// Name of this producer's iceoryx2 node (`producer-NAME`).
    #[arg(long, default_value = "cli")]
    pub name: String,
}

/// Runs `flowssc produce`.
pub fn run(args: ProduceArgs) -> Result<()> {
    if !(args.rate_hz > 0.0 && args.rate_hz.is_finite()) {
        bail!(
            "--rate-hz: expected a finite rate > 0, found {}",
            args.rate_hz
        );
    }
    let config = PipelineConfig::from_file(&args.config)?;
    let mut camera = CameraProducer::open(&config, &args.name)?;
    let images = list_frames(&args.images, "png")
        .with_context(|| format!("--images `{}`", args.images.display()))?;
    if images.is_empty() {
        bail!("--images `{}`: no *.png", args.images.display());
    }
    let total = match (args.frames, args.repeat) {
        (0, true) => u64::MAX,
        (0, false) => images.len() as u64,
        (n, true) => n,
        (n, false) => n.min(images.len() as u64),
    };
    let start = Instant::now();
    while !camera.pipeline_connected() {
        if start.elapsed() > args.wait || termination_requested() {
            bail!(
                "no pipeline connected to the camera service of prefix `{}` within {:?} (--wait)",
                config.transport.prefix,
                args.wait
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let (width, height) = camera.size();
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let mut staging = Vec::new();
    let (mut sent, mut skipped) = (0u64, 0u64);
    let mut due = Instant::now();
    for n in 0..total {
        if termination_requested() {
            break;
        }
        let path = args.images.join(format!(
            "{}.png",
            images[(n % images.len() as u64) as usize]
        ));
        let png = PngFrame::open(&path)?;
        if (png.width(), png.height()) != (width, height) {
            tracing::warn!(path = %path.display(), "skipped: {}x{}, the camera is {width}x{height}", png.width(), png.height());
            skipped += 1;
            continue;
        }
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        due += period;
        let mut frame = camera.loan()?;
        png.decode_into(&mut frame, &mut staging)?;
        let capture = now_ns();
        if args.last && n + 1 == total {
            camera.send_last(frame, capture)?;
        } else {
            camera.send(frame, capture)?;
        }
        sent += 1;
    }
    println!("produced {sent} frames ({skipped} images of another size skipped)");
    Ok(())
}
