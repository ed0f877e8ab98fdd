//! `flowssc produce`: plays a folder of PNG images into a running pipeline's camera service
//! (`source.kind = "service"`), as a camera driver would: each image is decoded straight into
//! the loaned shared-memory frame and sent with its capture time, at a steady rate. A
//! ready-made producer and the reference use of the `flowssc-producer` crate.
//!
//! Against a dataset-mode pipeline it is lossless: it starts at the first frame the pipeline has
//! not finished (a `produce` started again continues), waits for credit, sends frames again
//! after a stage restart, refuses an image of the wrong size, and exits only once the pipeline
//! finished every frame it sent.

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
    /// Frames per second (0: as fast as the pipeline takes them).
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
    if !(args.rate_hz >= 0.0 && args.rate_hz.is_finite()) {
        bail!(
            "--rate-hz: expected a finite rate >= 0, found {}",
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
    // Dataset mode: continue where the pipeline is (its last acknowledgement, within a few
    // heartbeats; 0 when it finished nothing yet).
    let first = camera.resume_point(4 * config.flow.heartbeat_interval)?;
    let lossless = camera.is_lossless();
    if lossless && first > 0 {
        println!("the pipeline finished frames 0..{first}: continuing at frame {first}");
    }
    let mut camera = camera.starting_at(first);
    let (width, height) = camera.size();
    let period = (args.rate_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / args.rate_hz));
    let mut staging = Vec::new();
    let (mut sent, mut skipped) = (0u64, 0u64);
    let mut due = Instant::now();
    for n in first.min(total)..total {
        if termination_requested() {
            break;
        }
        let path = args.images.join(format!(
            "{}.png",
            images[(n % images.len() as u64) as usize]
        ));
        let png = PngFrame::open(&path)?;
        if (png.width(), png.height()) != (width, height) {
            if lossless {
                bail!(
                    "`{}`: {}x{}, expected the camera's {width}x{height} (source.camera; dataset mode sends every frame)",
                    path.display(),
                    png.width(),
                    png.height()
                );
            }
            tracing::warn!(path = %path.display(), "skipped: {}x{}, the camera is {width}x{height}", png.width(), png.height());
            skipped += 1;
            continue;
        }
        if let Some(period) = period {
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            due += period;
        }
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
    if lossless {
        camera.finish(args.wait.max(flowssc_producer::DEFAULT_CREDIT_TIMEOUT))?;
        println!(
            "produced {sent} frames, every one finished by the pipeline ({} replays after restarts)",
            camera.replays()
        );
        return Ok(());
    }
    println!("produced {sent} frames ({skipped} images of another size skipped)");
    Ok(())
}
