//! The one set-up every layout shares: the effective pipeline config (dataset mode, lossless,
//! the output hop with backpressure so the bench's own subscriber loses nothing; paced at
//! `--rate` if given; model, weights resolved once, an own iceoryx2 prefix), a dataset of
//! exactly N frames (the source's frames looped, as symbolic links in a scratch folder), and the
//! payload size of each hop.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use flowssc_ingest::{KittiSource, list_dataset};
use flowssc_model::{ModelConfig, WeightFile};
use flowssc_scene::kitti::{KittiRoot, frame_name};
use flowssc_stage::{ComputeKind, FrameSource, Mode, PipelineConfig, SourceKind};
use flowssc_wire::{CoarseHop, Hop, ImageHop, LabelsHop, LatentHop, Overflow};

use super::PipelineArgs;
use super::pipelined::PATIENCE;
use crate::engine::resolve_weights;

/// Everything the three layouts share.
pub struct BenchSetup {
    /// The effective config (what every stage process reads from [`BenchSetup::config_path`]).
    pub config: PipelineConfig,
    /// The config file of this run.
    pub config_path: PathBuf,
    /// Scratch folder (looped dataset, config, sockets); removed on drop.
    pub work: PathBuf,
    /// Frames each layout runs: `warmup` first, then the measured ones.
    pub frames: u64,
    /// Leading frames left out of the statistics.
    pub warmup: u64,
    /// Model config name.
    pub model: String,
    /// Input rate, frames/s (0 = as fast as each layout accepts).
    pub rate_hz: f64,
    /// Payload bytes of the image, coarse, latent and labels hops.
    pub hop_bytes: [u64; 4],
}

/// The hops in data-flow order: (service, producing stage, consuming stage).
pub const HOPS: [(&str, &str, &str); 4] = [
    (ImageHop::NAME, "ingest", "coarse"),
    (CoarseHop::NAME, "coarse", "refine"),
    (LatentHop::NAME, "refine", "decode"),
    (LabelsHop::NAME, "decode", "consumer"),
];

const DEFAULT_CONFIG: &str = "config/pipeline.toml";

impl BenchSetup {
    /// Builds the set-up from the command line.
    pub fn new(args: &PipelineArgs) -> Result<Self> {
        let (config, origin) = match &args.config {
            Some(path) => (PipelineConfig::from_file(path)?, path.clone()),
            None if Path::new(DEFAULT_CONFIG).exists() => {
                let path = PathBuf::from(DEFAULT_CONFIG);
                (PipelineConfig::from_file(&path)?, path)
            }
            None => (PipelineConfig::default(), PathBuf::from("<defaults>")),
        };
        let pid = std::process::id();
        let work = std::env::temp_dir().join(format!("flowssc-bench-{pid}"));
        let _ = std::fs::remove_dir_all(&work);
        std::fs::create_dir_all(&work)
            .with_context(|| format!("creating the scratch folder {}", work.display()))?;
        let setup = Self::in_folder(args, config, &origin, work.clone());
        if setup.is_err() {
            let _ = std::fs::remove_dir_all(&work);
        }
        setup
    }

    fn in_folder(
        args: &PipelineArgs,
        mut config: PipelineConfig,
        origin: &Path,
        work: PathBuf,
    ) -> Result<Self> {
        let pid = std::process::id();
        let data = args
            .data
            .clone()
            .unwrap_or_else(|| config.source.root.clone());
        let root = work.join("data");
        loop_dataset(&data, &root, args.warmup + args.frames)?;

        config.compute = ComputeKind::Model;
        config.mode = Mode::Dataset;
        config.source.kind = SourceKind::Kitti;
        config.source.root = root.clone();
        config.source.frames = 0;
        config.source.rate_hz = args.rate.unwrap_or(0.0);
        let m = &mut config.model;
        m.config = args.model.clone();
        m.out = None;
        if let Some(steps) = args.steps {
            m.steps = steps;
        }
        let cfg = ModelConfig::load(&m.config)
            .with_context(|| format!("loading model config `{}`", m.config))?;
        let weights = resolve_weights(&cfg, args.weights.as_deref())?;
        // A bad weights file is reported here, before any stage process starts.
        WeightFile::open_validated(&weights, &cfg)
            .with_context(|| format!("checking the weights {}", weights.display()))?;
        m.weights = Some(weights);
        config.transport.prefix = args
            .prefix
            .clone()
            .unwrap_or_else(|| format!("flowssc_bench{pid}_"));
        // The bench reads the output like any external consumer, outside the credit loop
        // (decode acknowledges each frame on the progress service): on a starved machine it
        // could fall `buffer-size` samples behind and lose the oldest to latest-wins. So decode
        // waits for it instead: every frame reaches the bench, as in the other two layouts.
        config.transport.labels.overflow = Overflow::Backpressure;
        config.transport.labels.backpressure_timeout = PATIENCE;
        config.validate(origin)?;

        let source = KittiSource::new(&root, 0, config.transport.image.max_len)?;
        let image = source.image_len(0) * size_of::<<ImageHop as Hop>::Elem>();
        let voxels = cfg.num_voxels();
        let latent = cfg.num_queries() * cfg.triplane.channels * size_of::<f32>();
        let config_path = work.join("pipeline.toml");
        std::fs::write(&config_path, config.to_toml())
            .with_context(|| format!("writing {}", config_path.display()))?;
        Ok(Self {
            config,
            config_path,
            work,
            frames: args.warmup + args.frames,
            warmup: args.warmup,
            model: cfg.name.clone(),
            rate_hz: args.rate.unwrap_or(0.0),
            hop_bytes: [image as u64, voxels as u64, latent as u64, voxels as u64],
        })
    }
}

impl Drop for BenchSetup {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.work);
    }
}

/// Writes a KITTI-layout root at `dest` with exactly `frames` frames: frame `i` links to the
/// source's frame `i mod n` (in sequence then frame order), named `i` in that frame's sequence,
/// next to a link to the sequence's `calib.txt`.
pub fn loop_dataset(src: &Path, dest: &Path, frames: u64) -> Result<()> {
    let listed = list_dataset(src, 0).map_err(anyhow::Error::msg)?;
    let (from, to) = (KittiRoot::new(src), KittiRoot::new(dest));
    for i in 0..frames {
        let f = &listed[(i % listed.len() as u64) as usize];
        let image = to.image_path(&f.sequence, &frame_name(i as u32));
        let dir = image.parent().expect("an image path has a folder");
        if !dir.exists() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            symlink(&from.calib_path(&f.sequence), &to.calib_path(&f.sequence))?;
        }
        symlink(&from.image_path(&f.sequence, &f.frame), &image)?;
    }
    Ok(())
}

fn symlink(target: &Path, link: &Path) -> Result<()> {
    let target =
        std::path::absolute(target).with_context(|| format!("resolving {}", target.display()))?;
    std::os::unix::fs::symlink(&target, link)
        .with_context(|| format!("linking {} -> {}", link.display(), target.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_demo_loops_to_the_requested_frames() {
        let dest = std::env::temp_dir().join(format!("flowssc-loop-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dest);
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/demo");
        loop_dataset(&src, &dest, 7).unwrap();
        let frames = list_dataset(&dest, 0).unwrap();
        let ids: Vec<u64> = frames.iter().map(|f| f.frame_id).collect();
        assert_eq!(ids, [0, 1, 2, 3, 4, 5, 6]);
        let (from, to) = (KittiRoot::new(&src), KittiRoot::new(&dest));
        let read = |root: &KittiRoot, frame: u32| {
            std::fs::read(root.image_path("08", &frame_name(frame))).unwrap()
        };
        // Frame 4 of the loop is frame 1 of the 3-frame demo.
        assert_eq!(read(&to, 4), read(&from, 1));
        assert!(to.calib_path("08").exists());
        assert!(loop_dataset(&dest.join("nothing"), &dest.join("x"), 2).is_err());
        let _ = std::fs::remove_dir_all(&dest);
    }
}
