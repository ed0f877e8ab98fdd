//! A COPYING transport baseline for benchmarks: the same [`StageCompute`] and [`FrameSource`]
//! objects as the shared-memory pipeline, connected by Unix domain stream sockets instead of
//! iceoryx2. Every frame crosses each hop as `header bytes + u64 payload length + payload
//! bytes`, written by the producer and read into the consumer's own buffer, i.e. two copies
//! through the kernel per hop, where the zero-copy pipeline has none.
//!
//! A frame that cannot be computed travels on as a header-only tombstone ([`flags::DROPPED`],
//! with its [`DropReason`](flowssc_wire::DropReason)), as on the shared-memory pipeline, so the
//! consumer sees every sequence number once.
//!
//! Flow control is the socket buffer: a producer blocks in `write` until its consumer reads,
//! so the run is lossless. A stage ends when its input reaches end-of-stream, closing its
//! output, so the end of the source ripples down the chain.

use std::io::{self, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::Path;
use std::time::{Duration, Instant};

use flowssc_wire::{FrameHeader, Hop, ImageHop, Stage, flags, now_ns};

use flowssc_stage::{FrameSource, StageCompute};

/// Failures of a socket-connected stage.
#[derive(Debug, thiserror::Error)]
pub enum SocketError {
    /// A socket operation failed.
    #[error("stage {stage}: {what} ({path}): {source}")]
    Io {
        /// The stage.
        stage: Stage,
        /// What it was doing.
        what: &'static str,
        /// The socket path or hop.
        path: String,
        /// The OS error.
        source: io::Error,
    },
    /// A frame announced a payload larger than the hop admits.
    #[error("stage {stage}: frame of {found} payload bytes on {hop}, expected at most {max}")]
    TooLarge {
        /// The stage.
        stage: Stage,
        /// The hop.
        hop: &'static str,
        /// Announced bytes.
        found: u64,
        /// The hop's `max-len` in bytes.
        max: u64,
    },
    /// The peer did not appear in time.
    #[error("stage {stage}: no listener at {path} within {waited:?}")]
    ConnectTimeout {
        /// The stage.
        stage: Stage,
        /// The socket path.
        path: String,
        /// How long it tried.
        waited: Duration,
    },
}

/// The bytes of a header.
fn header_bytes(header: &FrameHeader) -> &[u8] {
    // SAFETY: FrameHeader is `#[repr(C)]` with only integer fields and integer arrays, laid out
    // without padding (checked by the wire crate's layout test), so all its bytes are
    // initialised; the slice borrows the header for its lifetime.
    unsafe {
        core::slice::from_raw_parts(
            (header as *const FrameHeader).cast::<u8>(),
            core::mem::size_of::<FrameHeader>(),
        )
    }
}

/// The bytes of a header, writable.
fn header_bytes_mut(header: &mut FrameHeader) -> &mut [u8] {
    // SAFETY: as in `header_bytes`; in addition every bit pattern is a valid value of each
    // integer field, so any bytes written through the slice leave a valid FrameHeader.
    unsafe {
        core::slice::from_raw_parts_mut(
            (header as *mut FrameHeader).cast::<u8>(),
            core::mem::size_of::<FrameHeader>(),
        )
    }
}

/// Writes one frame: header bytes, payload length (bytes, little endian), payload bytes.
pub fn write_frame<T: bytemuck::Pod>(
    out: &mut impl Write,
    header: &FrameHeader,
    payload: &[T],
) -> io::Result<()> {
    let bytes: &[u8] = bytemuck::cast_slice(payload);
    out.write_all(header_bytes(header))?;
    out.write_all(&(bytes.len() as u64).to_le_bytes())?;
    out.write_all(bytes)
}

/// Reads one frame into `header` and `payload` (resized, reusing its allocation); `Ok(false)`
/// at a clean end of stream before a frame. Payloads over `max_len` elements are refused.
pub fn read_frame<T: bytemuck::Pod>(
    input: &mut impl Read,
    header: &mut FrameHeader,
    payload: &mut Vec<T>,
    max_len: usize,
) -> io::Result<Result<bool, u64>> {
    let head = header_bytes_mut(header);
    // `read_exact` retries EINTR (e.g. after SIGSTOP + SIGCONT) by itself; this first read too.
    let first = loop {
        match input.read(head) {
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            other => break other?,
        }
    };
    if first == 0 {
        return Ok(Ok(false));
    }
    input.read_exact(&mut head[first..])?;
    let mut len = [0u8; 8];
    input.read_exact(&mut len)?;
    let bytes = u64::from_le_bytes(len);
    let elem = core::mem::size_of::<T>() as u64;
    if bytes > max_len as u64 * elem || bytes % elem != 0 {
        return Ok(Err(bytes));
    }
    payload.resize((bytes / elem) as usize, T::zeroed());
    input.read_exact(bytemuck::cast_slice_mut(payload))?;
    Ok(Ok(true))
}

/// Binds the listening socket of a stage's input at `path` (removing a stale file first).
pub fn listen(stage: Stage, path: &Path) -> Result<UnixListener, SocketError> {
    let _ = std::fs::remove_file(path);
    UnixListener::bind(path).map_err(|source| io_error(stage, "bind", path, source))
}

/// Accepts the one producer of a stage's input.
pub fn accept(
    stage: Stage,
    listener: &UnixListener,
    path: &Path,
) -> Result<UnixStream, SocketError> {
    listener
        .accept()
        .map(|(stream, _)| stream)
        .map_err(|source| io_error(stage, "accept", path, source))
}

/// Connects to the consumer listening at `path`, retrying until it exists or `patience` passes.
pub fn connect(stage: Stage, path: &Path, patience: Duration) -> Result<UnixStream, SocketError> {
    let start = Instant::now();
    loop {
        match UnixStream::connect(path) {
            Ok(stream) => return Ok(stream),
            Err(e)
                if start.elapsed() < patience
                    && matches!(
                        e.kind(),
                        io::ErrorKind::NotFound | io::ErrorKind::ConnectionRefused
                    ) =>
            {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) if start.elapsed() < patience => {
                return Err(io_error(stage, "connect", path, e));
            }
            Err(_) => {
                return Err(SocketError::ConnectTimeout {
                    stage,
                    path: path.display().to_string(),
                    waited: patience,
                });
            }
        }
    }
}

/// Tells the producer on `input` that this stage is ready (one byte), so its first frame's
/// timings exclude this stage's set-up.
pub fn signal_ready(stage: Stage, input: &mut UnixStream) -> Result<(), SocketError> {
    input
        .write_all(&[READY])
        .map_err(|e| hop_error(stage, "signal readiness", "input", e))
}

/// Waits until the consumer on `output` is ready ([`signal_ready`]).
pub fn await_ready(stage: Stage, output: &mut UnixStream) -> Result<(), SocketError> {
    let mut byte = [0u8];
    output
        .read_exact(&mut byte)
        .map_err(|e| hop_error(stage, "await the consumer's readiness", "output", e))
}

/// The readiness byte.
const READY: u8 = b'R';

fn io_error(stage: Stage, what: &'static str, path: &Path, source: io::Error) -> SocketError {
    SocketError::Io {
        stage,
        what,
        path: path.display().to_string(),
        source,
    }
}

fn hop_error(stage: Stage, what: &'static str, hop: &str, source: io::Error) -> SocketError {
    SocketError::Io {
        stage,
        what,
        path: hop.to_owned(),
        source,
    }
}

/// Sends `frames` frames of `source` (looping over its frames when it has fewer) into
/// `output`, then closes it; returns the frames sent. With `rate_hz > 0` frame `n` starts no
/// earlier than `n / rate_hz` seconds after the first (paced input); with 0, as fast as the
/// consumer reads. A frame the source cannot read is sent as a tombstone (logged).
pub fn run_socket_ingest<S: FrameSource>(
    mut source: S,
    frames: u64,
    rate_hz: f64,
    mut output: UnixStream,
) -> Result<u64, SocketError> {
    let stage = Stage::Ingest;
    let available = source.frame_count().unwrap_or(frames).max(1);
    let mut image: Vec<<ImageHop as Hop>::Elem> = Vec::new();
    let mut sent = 0;
    let first = Instant::now();
    for seq in 0..frames {
        if rate_hz > 0.0 {
            let due = first + Duration::from_secs_f64(seq as f64 / rate_hz);
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
        }
        let index = seq % available;
        let start = now_ns();
        image.resize(source.image_len(index), bytemuck::Zeroable::zeroed());
        let mut header = FrameHeader {
            sequence: seq,
            dtype: ImageHop::DTYPE as u32,
            ..FrameHeader::default()
        };
        let filled = source.fill(index, &mut header, &mut image);
        if let Err(err) = &filled {
            tracing::warn!(seq, "frame dropped: {err}");
            header.mark_dropped(err.reason);
        }
        header.sequence = seq;
        header.stage_start_ns[stage.index()] = start;
        header.stage_end_ns[stage.index()] = now_ns();
        if seq + 1 == frames {
            header.flags |= flags::LAST;
        }
        let payload = if filled.is_ok() { &image[..] } else { &[] };
        write_frame(&mut output, &header, payload)
            .map_err(|e| hop_error(stage, "write", ImageHop::NAME, e))?;
        sent += 1;
    }
    Ok(sent)
}

/// Runs `compute` on every frame read from `input` and writes each result to `output`, until
/// `input` ends; returns the frames written. The stage's start time is taken once the whole
/// input frame has been read (so the hop's copy counts as transport) and its end time before
/// the output is written. A frame the compute rejects goes on as a tombstone (logged); an
/// incoming tombstone is forwarded without computing.
pub fn run_socket_transform<C: StageCompute>(
    stage: Stage,
    mut compute: C,
    mut input: UnixStream,
    mut output: UnixStream,
    in_max_len: usize,
) -> Result<u64, SocketError> {
    let in_hop = <C::In as Hop>::NAME;
    let out_hop = <C::Out as Hop>::NAME;
    let mut in_header = FrameHeader::default();
    let mut in_payload: Vec<<C::In as Hop>::Elem> = Vec::new();
    let mut out_payload: Vec<<C::Out as Hop>::Elem> = Vec::new();
    let mut written = 0;
    loop {
        let read = read_frame(&mut input, &mut in_header, &mut in_payload, in_max_len)
            .map_err(|e| hop_error(stage, "read", in_hop, e))?;
        match read {
            Ok(true) => {}
            Ok(false) => break,
            Err(found) => {
                return Err(SocketError::TooLarge {
                    stage,
                    hop: in_hop,
                    found,
                    max: (in_max_len * core::mem::size_of::<<C::In as Hop>::Elem>()) as u64,
                });
            }
        }
        let index = stage.index();
        let mut header = FrameHeader::derive_from(&in_header);
        header.stage_start_ns[index] = now_ns();
        header.dtype = <C::Out as Hop>::DTYPE as u32;
        let computed = if in_header.is_dropped() {
            Err(None)
        } else {
            compute
                .output_len(&in_header)
                .and_then(|len| {
                    out_payload.resize(len, bytemuck::Zeroable::zeroed());
                    compute.compute(&in_header, &in_payload, &mut header, &mut out_payload)
                })
                .map_err(Some)
        };
        if let Err(err) = &computed {
            let reason = match err {
                Some(err) => {
                    tracing::warn!(%stage, seq = in_header.sequence, "frame dropped: {err}");
                    err.reason
                }
                None => in_header.reason(),
            };
            header.mark_dropped(reason);
        }
        header.stage_end_ns[index] = now_ns();
        let payload = if computed.is_ok() {
            &out_payload[..]
        } else {
            &[]
        };
        write_frame(&mut output, &header, payload)
            .map_err(|e| hop_error(stage, "write", out_hop, e))?;
        written += 1;
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_and_end_cleanly() {
        let (mut a, mut b) = UnixStream::pair().unwrap();
        let mut header = FrameHeader {
            frame_id: 7,
            sequence: 3,
            ..FrameHeader::default()
        };
        header.set_shape(&[2, 3]);
        let data: Vec<f32> = (0..6).map(|i| i as f32 * 0.5).collect();
        write_frame(&mut a, &header, &data).unwrap();
        write_frame(&mut a, &header, &data[..0]).unwrap();
        drop(a);
        let (mut got, mut payload) = (FrameHeader::default(), vec![9.0f32; 100]);
        assert_eq!(
            read_frame(&mut b, &mut got, &mut payload, 6).unwrap(),
            Ok(true)
        );
        assert_eq!(got, header);
        assert_eq!(payload, data);
        assert_eq!(
            read_frame(&mut b, &mut got, &mut payload, 6).unwrap(),
            Ok(true)
        );
        assert!(payload.is_empty());
        assert_eq!(
            read_frame(&mut b, &mut got, &mut payload, 6).unwrap(),
            Ok(false)
        );
    }

    #[test]
    fn oversized_and_truncated_frames_are_refused() {
        let (mut a, mut b) = UnixStream::pair().unwrap();
        write_frame(&mut a, &FrameHeader::default(), &[1u8; 10]).unwrap();
        let (mut h, mut p) = (FrameHeader::default(), Vec::<u8>::new());
        assert_eq!(read_frame(&mut b, &mut h, &mut p, 9).unwrap(), Err(10));

        let (mut a, mut b) = UnixStream::pair().unwrap();
        a.write_all(&header_bytes(&FrameHeader::default())[..5])
            .unwrap();
        drop(a);
        let err = read_frame(&mut b, &mut h, &mut p, 9).unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::UnexpectedEof);
    }

    #[cfg(feature = "test-kit")]
    #[test]
    fn a_transform_chain_processes_every_frame_in_order() {
        use flowssc_testkit::{HashTransform, TestPatternSource};
        use flowssc_wire::CoarseHop;
        let (tx, rx) = UnixStream::pair().unwrap();
        let (out_tx, mut out_rx) = UnixStream::pair().unwrap();
        let ingest = std::thread::spawn(move || {
            run_socket_ingest(TestPatternSource::new(0, [3, 4, 5]), 5, 0.0, tx).unwrap()
        });
        let coarse = std::thread::spawn(move || {
            let t = HashTransform::<ImageHop, CoarseHop>::new(Stage::Coarse, 64);
            run_socket_transform(Stage::Coarse, t, rx, out_tx, 60).unwrap()
        });
        let (mut h, mut p) = (FrameHeader::default(), Vec::<u8>::new());
        let mut seqs = Vec::new();
        while read_frame(&mut out_rx, &mut h, &mut p, 64).unwrap() == Ok(true) {
            assert!(h.stage_end_ns[1] >= h.stage_start_ns[1] && h.stage_start_ns[1] > 0);
            seqs.push(h.sequence);
        }
        assert_eq!(ingest.join().unwrap(), 5);
        assert_eq!(coarse.join().unwrap(), 5);
        assert_eq!(seqs, [0, 1, 2, 3, 4]);
    }
}
