//! Layout "sequential": the same source and stage computes (`KittiSource`, `ModelCoarse`,
//! `ModelRefine`, `ModelDecode`, same weights) one after another in this process, with this
//! process's full thread pool, each frame's headers carried as on the wire.

use std::time::{Duration, Instant};

use anyhow::Result;
use flowssc_coarse::ModelCoarse;
use flowssc_decode::ModelDecode;
use flowssc_refine::ModelRefine;
use flowssc_stage::{FrameSource, StageCompute};
use flowssc_wire::{FrameHeader, Hop, ImageHop, Stage, now_ns};

use super::measurement::{FrameRecord, own_cpu_seconds};
use super::report::LayoutRun;
use super::setup::BenchSetup;

/// Runs the sequential layout.
pub fn run(setup: &BenchSetup) -> Result<LayoutRun> {
    let config = &setup.config;
    let mut source = crate::commands::stage::kitti_source(config, 0)?;
    let mut coarse = ModelCoarse::new(config)?;
    let mut refine = ModelRefine::new(config)?;
    let mut decode = ModelDecode::new(config)?;
    let available = source.frame_count().unwrap_or(setup.frames).max(1);
    let mut image: Vec<<ImageHop as Hop>::Elem> = Vec::new();
    let (mut coarse_out, mut latent, mut labels) = (Vec::new(), Vec::new(), Vec::new());
    let mut records = Vec::new();
    let mut cpu0 = own_cpu_seconds();
    let start = Instant::now();
    for seq in 0..setup.frames {
        if seq == setup.warmup {
            // The stage CPU per frame (the ideal throughput's basis) counts measured frames only.
            cpu0 = own_cpu_seconds();
        }
        if setup.rate_hz > 0.0 {
            let due = start + Duration::from_secs_f64(seq as f64 / setup.rate_hz);
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
        }
        let index = seq % available;
        let mut header = FrameHeader {
            sequence: seq,
            dtype: ImageHop::DTYPE as u32,
            ..FrameHeader::default()
        };
        let begin = now_ns();
        image.resize(source.image_len(index), bytemuck::Zeroable::zeroed());
        if let Err(err) = source.fill(index, &mut header, &mut image) {
            tracing::warn!(seq, "frame dropped: {err}");
            header.mark_dropped(err.reason);
        }
        header.sequence = seq;
        header.stage_start_ns[Stage::Ingest.index()] = begin;
        header.stage_end_ns[Stage::Ingest.index()] = now_ns();
        let header = step(Stage::Coarse, &mut coarse, &header, &image, &mut coarse_out);
        let header = step(
            Stage::Refine,
            &mut refine,
            &header,
            &coarse_out,
            &mut latent,
        );
        let header = step(Stage::Decode, &mut decode, &header, &latent, &mut labels);
        records.push(FrameRecord::now(header, &labels));
    }
    Ok(LayoutRun {
        name: "sequential",
        records,
        wall_s: start.elapsed().as_secs_f64(),
        bench_cpu_s: own_cpu_seconds() - cpu0,
        processes: Vec::new(),
        shm_peak: None,
        shm_left: None,
        run_report: None,
    })
}

/// One stage on one frame, as the stage runtime does it: a tombstone is forwarded, a failed
/// compute becomes one.
fn step<C: StageCompute>(
    stage: Stage,
    compute: &mut C,
    input: &FrameHeader,
    payload: &[<C::In as Hop>::Elem],
    output: &mut Vec<<C::Out as Hop>::Elem>,
) -> FrameHeader {
    let mut header = FrameHeader::derive_from(input);
    header.stage_start_ns[stage.index()] = now_ns();
    header.dtype = <C::Out as Hop>::DTYPE as u32;
    if !input.is_dropped() {
        let computed = compute.output_len(input).and_then(|len| {
            output.resize(len, bytemuck::Zeroable::zeroed());
            compute.compute(input, payload, &mut header, output)
        });
        if let Err(err) = computed {
            tracing::warn!(%stage, seq = input.sequence, "frame dropped: {err}");
            header.mark_dropped(err.reason);
        }
    }
    header.stage_end_ns[stage.index()] = now_ns();
    header
}
