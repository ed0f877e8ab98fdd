//! PNG renders of the refined grids (`model.png`), drawn on a thread of their own after the
//! grid is handed over, so rendering never delays publishing. Two dataset-grid buffers cycle
//! between the stage and the thread (no per-frame allocation); the stage waits for a free one
//! only when the renderer falls two frames behind. Dropping the renderer finishes the queued
//! pictures.

use std::path::PathBuf;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use flowssc_scene::image_io::{read_png, write_png};
use flowssc_scene::render::{self, Palette};
use flowssc_scene::{LabelGrid, SceneError};

/// Panel height of the picture, pixels (as `flowssc infer --png`).
const HEIGHT: usize = 360;
/// Width of the isometric view, pixels (as `flowssc infer --png`).
const VIEW_WIDTH: usize = 640;
/// Buffers cycling between the stage and the render thread.
const BUFFERS: usize = 2;

/// One picture to draw.
struct Job {
    grid: LabelGrid,
    /// The camera image to show beside the grid, when the source has one on disk.
    camera: Option<PathBuf>,
    out: PathBuf,
}

/// Draws `camera | refined` pictures (isometric view, official colours, legend) off the
/// publish path.
pub struct Renderer {
    jobs: Option<SyncSender<Job>>,
    free: Receiver<LabelGrid>,
    thread: Option<JoinHandle<()>>,
}

impl Default for Renderer {
    fn default() -> Self {
        Self::new()
    }
}

impl Renderer {
    /// Starts the render thread.
    pub fn new() -> Self {
        let (jobs, queue) = sync_channel::<Job>(BUFFERS);
        let (give_back, free) = sync_channel::<LabelGrid>(BUFFERS);
        for _ in 0..BUFFERS {
            give_back
                .send(LabelGrid::empty_full())
                .expect("the free list has room for every buffer");
        }
        let thread = std::thread::Builder::new()
            .name("decode-render".into())
            .spawn(move || {
                let palette = Palette::semantic_kitti();
                for job in queue {
                    if let Err(e) = draw(&job, &palette) {
                        tracing::warn!(path = %job.out.display(), "render not written: {e}");
                    }
                    if give_back.send(job.grid).is_err() {
                        break;
                    }
                }
            })
            .expect("spawning the render thread");
        Self {
            jobs: Some(jobs),
            free,
            thread: Some(thread),
        }
    }

    /// Queues the picture of `labels` (dataset grid) to `out`, with the camera image at
    /// `camera` when given; copies the labels into a free buffer (waiting for one only when
    /// two pictures are already queued).
    pub fn submit(&self, labels: &LabelGrid, camera: Option<PathBuf>, out: PathBuf) {
        let (Some(jobs), Ok(mut grid)) = (&self.jobs, self.free.recv()) else {
            tracing::warn!("render thread gone: picture skipped");
            return;
        };
        grid.as_mut_slice().copy_from_slice(labels.as_slice());
        if jobs.send(Job { grid, camera, out }).is_err() {
            tracing::warn!("render thread gone: picture skipped");
        }
    }
}

impl Drop for Renderer {
    fn drop(&mut self) {
        // Closing the queue ends the thread once the queued pictures are written.
        self.jobs = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn draw(job: &Job, palette: &Palette) -> Result<(), SceneError> {
    let mut panels = Vec::with_capacity(2);
    if let Some(camera) = &job.camera {
        panels.push(("camera".to_string(), read_png(camera)?));
    }
    panels.push((
        "refined".to_string(),
        render::isometric(&job.grid, palette, VIEW_WIDTH, None),
    ));
    let legend = render::legend_for(&[&job.grid], palette);
    let picture = render::compose(&panels, &legend, HEIGHT);
    if let Some(parent) = job.out.parent() {
        std::fs::create_dir_all(parent)
            .map_err(|e| SceneError::io(parent, "create directory", e))?;
    }
    write_png(&job.out, &picture)
}

#[cfg(test)]
mod tests {
    use super::*;
    use flowssc_scene::image_io::read_png;

    #[test]
    fn every_submitted_picture_is_written_by_drop() {
        let dir = std::env::temp_dir().join(format!("flowssc-render-{}", std::process::id()));
        let mut grid = LabelGrid::empty_full();
        for (i, v) in grid.as_mut_slice().iter_mut().enumerate() {
            *v = if i % 32 < 4 { 9 } else { 0 };
        }
        let renderer = Renderer::new();
        let outs: Vec<PathBuf> = (0..5).map(|i| dir.join(format!("r/{i:06}.png"))).collect();
        for out in &outs {
            renderer.submit(&grid, None, out.clone());
        }
        drop(renderer);
        for out in &outs {
            let png = read_png(out).unwrap();
            assert!(png.width > 0 && png.height > 0);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
