//! `flowssc soak --compute model`: the live pipeline over a looped KITTI root (so the soak never
//! runs out of frames), and the expected result of a frame id: the same source and stage
//! computes (same weights) run one after another in this process.

use std::path::Path;

use anyhow::{Context, Result};
use flowssc_coarse::ModelCoarse;
use flowssc_decode::ModelDecode;
use flowssc_ingest::{KittiSource, list_dataset};
use flowssc_refine::ModelRefine;
use flowssc_scene::kitti::{KittiRoot, frame_name};
use flowssc_stage::{FrameSource, PipelineConfig, StageCompute};
use flowssc_wire::{FrameHeader, Hop, ImageHop, LatentHop};

/// Writes a KITTI-layout root at `dest` with `frames` frames: frame `i` links to the source's
/// frame `i mod n` (with its sequence's `calib.txt`), so frame ids run 0..frames.
pub fn loop_root(src: &Path, dest: &Path, frames: u64) -> Result<()> {
    let listed = list_dataset(src, 0).map_err(anyhow::Error::msg)?;
    let (from, to) = (KittiRoot::new(src), KittiRoot::new(dest));
    let link = |target: &Path, link: &Path| -> Result<()> {
        let target = std::path::absolute(target)?;
        std::os::unix::fs::symlink(&target, link)
            .with_context(|| format!("linking {} -> {}", link.display(), target.display()))
    };
    for i in 0..frames {
        let f = &listed[(i % listed.len() as u64) as usize];
        let image = to.image_path(&f.sequence, &frame_name(i as u32));
        let dir = image.parent().context("an image path has a folder")?;
        if !dir.exists() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            link(&from.calib_path(&f.sequence), &to.calib_path(&f.sequence))?;
        }
        link(&from.image_path(&f.sequence, &f.frame), &image)?;
    }
    Ok(())
}

/// The single-process chain of the model stages.
pub struct ModelChain {
    source: KittiSource,
    coarse: ModelCoarse,
    refine: ModelRefine,
    decode: ModelDecode,
    image: Vec<<ImageHop as Hop>::Elem>,
    coarse_out: Vec<u8>,
    latent: Vec<<LatentHop as Hop>::Elem>,
    labels: Vec<u8>,
}

fn run<C: StageCompute>(
    compute: &mut C,
    input: &FrameHeader,
    payload: &[<C::In as Hop>::Elem],
    output: &mut Vec<<C::Out as Hop>::Elem>,
) -> Result<FrameHeader>
where
    <C::Out as Hop>::Elem: Default,
{
    let mut header = FrameHeader::derive_from(input);
    let len = compute.output_len(input)?;
    output.resize(len, Default::default());
    compute.compute(input, payload, &mut header, output)?;
    Ok(header)
}

impl ModelChain {
    /// The chain for the pipeline config (its source root, model and weights).
    pub fn new(config: &PipelineConfig) -> Result<Self> {
        Ok(Self {
            source: crate::commands::stage::kitti_source(config, config.source.frames)?,
            coarse: ModelCoarse::new(config)?,
            refine: ModelRefine::new(config)?,
            decode: ModelDecode::new(config)?,
            image: Vec::new(),
            coarse_out: Vec::new(),
            latent: Vec::new(),
            labels: Vec::new(),
        })
    }

    /// Whether `payload` is what the pipeline must publish for `frame_id`: the refined labels,
    /// or (`degraded`) the coarse labels.
    pub fn matches(&mut self, frame_id: u64, degraded: bool, payload: &[u8]) -> Result<bool> {
        let mut header = FrameHeader {
            dtype: ImageHop::DTYPE as u32,
            ..FrameHeader::default()
        };
        self.image
            .resize(self.source.image_len(frame_id), Default::default());
        self.source.fill(frame_id, &mut header, &mut self.image)?;
        let header = run(&mut self.coarse, &header, &self.image, &mut self.coarse_out)?;
        if degraded {
            return Ok(payload == self.coarse_out.as_slice());
        }
        let header = run(
            &mut self.refine,
            &header,
            &self.coarse_out,
            &mut self.latent,
        )?;
        run(&mut self.decode, &header, &self.latent, &mut self.labels)?;
        Ok(payload == self.labels.as_slice())
    }
}

/// Sends this process's stdout to /dev/null while alive: `ModelDecode` prints one line per frame,
/// which would bury the soak's report (and break `--json`).
pub struct MutedStdout {
    saved: libc::c_int,
}

impl MutedStdout {
    /// Mutes stdout; `None` when the descriptors cannot be duplicated (stdout stays as it was).
    pub fn new() -> Option<Self> {
        use std::io::Write;
        let _ = std::io::stdout().flush();
        let null = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/null")
            .ok()?;
        // SAFETY: dup/dup2 only take descriptor numbers; 1 is stdout, `null` is open for writing
        // and stays open for the call (dup2 duplicates it onto 1).
        unsafe {
            let saved = libc::dup(1);
            if saved < 0 {
                return None;
            }
            if libc::dup2(std::os::fd::AsRawFd::as_raw_fd(&null), 1) < 0 {
                libc::close(saved);
                return None;
            }
            Some(Self { saved })
        }
    }
}

impl Drop for MutedStdout {
    fn drop(&mut self) {
        use std::io::Write;
        let _ = std::io::stdout().flush();
        // SAFETY: `saved` is the descriptor dup() returned in `new`, owned by this value only.
        unsafe {
            libc::dup2(self.saved, 1);
            libc::close(self.saved);
        }
    }
}
