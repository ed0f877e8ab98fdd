//! Frames as a stage receives them: socket frames (header, length, payload) read by the
//! socket runtime, each checked by the hop's admission, and the admitted ones through the
//! last stage's ordering and gap accounting.

use std::io::Cursor;
use std::sync::OnceLock;

use flowssc_cli::commands::bench_pipeline::socket_runtime::read_frame;
use flowssc_stage::{
    Admission, GapCounter, MAX_GAP_TOMBSTONES, OrderGate, PipelineConfig, bounded_gap,
};
use flowssc_wire::{CoarseHop, FrameHeader, Hop, ImageHop, LabelsHop, LatentHop, MODEL_ID_LEN};

/// The model id frames of a model hop must carry in this target.
const OWN_MODEL: [u8; MODEL_ID_LEN] = [0x5a; MODEL_ID_LEN];

/// Frames read from one input at most (each needs at least a header).
const MAX_FRAMES: usize = 64;

fn defaults() -> &'static PipelineConfig {
    static CONFIG: OnceLock<PipelineConfig> = OnceLock::new();
    CONFIG.get_or_init(PipelineConfig::default)
}

/// The first byte picks the hop (2 bits), whether checksums are required and whether the hop
/// carries a model id; the rest is a stream of socket frames.
pub fn frame(data: &[u8]) -> bool {
    let Some((&pick, stream)) = data.split_first() else {
        return false;
    };
    let checksum_required = pick & 4 != 0;
    let model_id = (pick & 8 != 0).then_some(OWN_MODEL);
    match pick & 3 {
        0 => frames::<ImageHop>(stream, checksum_required, None),
        1 => frames::<CoarseHop>(stream, checksum_required, model_id),
        2 => frames::<LatentHop>(stream, checksum_required, model_id),
        _ => frames::<LabelsHop>(stream, checksum_required, model_id),
    }
}

/// Reads and admits the frames of `stream`; true when at least one was admitted.
fn frames<H: Hop>(
    stream: &[u8],
    checksum_required: bool,
    model_id: Option<[u8; MODEL_ID_LEN]>,
) -> bool {
    let max_len = H::qos(&defaults().transport).max_len;
    let admission = Admission {
        dtype: H::DTYPE,
        max_len,
        model_id,
        checksum_required,
    };
    let mut input = Cursor::new(stream);
    let mut header = FrameHeader::default();
    let mut payload: Vec<H::Elem> = Vec::new();
    let mut gaps = GapCounter::default();
    let mut order = OrderGate::default();
    let mut admitted = 0;
    for _ in 0..MAX_FRAMES {
        match read_frame(&mut input, &mut header, &mut payload, max_len) {
            Ok(Ok(true)) => {}
            // End of stream, a refused length, a truncated frame: the reader stops.
            Ok(Ok(false)) | Ok(Err(_)) | Err(_) => break,
        }
        assert!(
            payload.len() <= max_len,
            "the reader kept a payload over max-len"
        );
        let _ = header.reason();
        let bytes: &[u8] = bytemuck::cast_slice(&payload);
        if admission.check(&header, bytes, payload.len()).is_err() {
            continue;
        }
        if !header.is_dropped() {
            assert_eq!(
                header.checked_element_count(),
                Some(payload.len() as u64),
                "an admitted frame's shape is its payload"
            );
        }
        account(&mut gaps, &mut order, &header);
        admitted += 1;
    }
    admitted > 0
}

/// The last stage's bookkeeping for one admitted frame: the live-mode gap before it (counted,
/// with at most [`MAX_GAP_TOMBSTONES`] tombstones) and the dataset-mode order gate.
fn account(gaps: &mut GapCounter, order: &mut OrderGate, header: &FrameHeader) {
    let expected = gaps.next();
    let restart_from = header.ack_floor.min(header.sequence);
    let gap = gaps.observe(header.sequence, restart_from);
    if header.sequence >= expected {
        assert_eq!(
            gap.len(),
            header.sequence - expected,
            "every skipped number counted"
        );
        for range in [gap.overload, gap.restart] {
            let (counted, tombstoned) = bounded_gap(range.clone());
            assert!(tombstoned.end - tombstoned.start <= MAX_GAP_TOMBSTONES);
            assert_eq!(
                counted + (tombstoned.end - tombstoned.start),
                range.end - range.start
            );
        }
    } else {
        assert!(gap.is_empty(), "an old frame opens no gap");
    }
    if order.admits(header.sequence, header.ack_floor) {
        order.published(header.sequence);
    }
}
