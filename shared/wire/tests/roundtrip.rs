//! In-process round trip through a real iceoryx2 hop: in-place write, wake-up, in-place read,
//! and no shared-memory files left afterwards.

use std::collections::BTreeSet;
use std::time::Duration;

use flowssc_wire::iceoryx2::prelude::*;
use flowssc_wire::{
    DropReason, FrameHeader, LabelsHop, LatentHop, TransportConfig, create_node, flags,
    open_tensor_service,
};

fn shm_files(prefix: &str) -> BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .map(|dir| {
            dir.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

fn test_transport(tag: &str) -> TransportConfig {
    let mut t = TransportConfig {
        prefix: format!("fwt{}{tag}_", std::process::id()),
        ..TransportConfig::default()
    };
    t.latent.max_len = 3 * 8 * 10;
    t.labels.max_len = 1000;
    t
}

#[test]
fn a_written_loan_arrives_intact_and_leaves_no_files() {
    let transport = test_transport("rt");
    assert!(shm_files(&transport.prefix).is_empty());
    {
        let node = create_node(&transport, "wire-test").unwrap();
        let service = open_tensor_service::<LatentHop>(&node, &transport).unwrap();
        let publisher = service.publisher().unwrap();
        let subscriber = service.subscriber().unwrap();

        let mut sample = publisher.loan(3 * 8 * 10).unwrap();
        for (i, v) in sample.payload_mut().iter_mut().enumerate() {
            *v = i as f32 * 0.5;
        }
        let header = sample.user_header_mut();
        header.frame_id = 42;
        // A wrong dtype is overwritten with the hop's on send.
        header.dtype = flowssc_wire::DType::U8 as u32;
        assert!(header.set_shape(&[3, 8, 10]));
        let bytes: Vec<u8> = bytemuck::cast_slice(sample.payload()).to_vec();
        sample.user_header_mut().seal_checksum(&bytes);
        assert_eq!(publisher.send(sample).unwrap(), 1);

        let waitset = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
        let _guard = waitset
            .attach_deadline(subscriber.listener(), Duration::from_secs(60))
            .unwrap();
        waitset
            .wait_and_process_once(|_| CallbackProgression::Stop)
            .unwrap();
        subscriber.clear_events().unwrap();
        let got = subscriber.receive().unwrap().expect("a sample");
        let h: &FrameHeader = got.user_header();
        assert_eq!(h.frame_id, 42);
        assert_eq!(h.dims(), &[3, 8, 10]);
        assert_eq!(h.dtype, flowssc_wire::DType::F32 as u32);
        assert!(h.has_flag(flags::CHECKSUM));
        assert_eq!(
            h.verify_checksum(bytemuck::cast_slice(got.payload())),
            Some(true)
        );
        assert_eq!(got.payload()[7], 3.5);
        assert_eq!(
            got.payload().as_ptr() as usize % 8,
            0,
            "payload is 8-byte aligned (f32 views need 4)"
        );
        assert!(!shm_files(&transport.prefix).is_empty());
    }
    assert!(flowssc_wire::release_namespace(&transport).unwrap());
    assert!(
        shm_files(&transport.prefix).is_empty(),
        "{:?}",
        shm_files(&transport.prefix)
    );
}

#[test]
fn oversized_loans_are_refused_with_the_limit() {
    let transport = test_transport("big");
    {
        let node = create_node(&transport, "wire-test").unwrap();
        let service = open_tensor_service::<LabelsHop>(&node, &transport).unwrap();
        let publisher = service.publisher().unwrap();
        let err = publisher.loan(1001).expect_err("too large");
        assert!(err.to_string().contains("1000"), "{err}");
    }
    assert!(flowssc_wire::release_namespace(&transport).unwrap());
}

#[test]
fn latest_frame_wins_when_the_buffer_is_full() {
    let transport = test_transport("ovf");
    {
        let node = create_node(&transport, "wire-test").unwrap();
        let service = open_tensor_service::<LabelsHop>(&node, &transport).unwrap();
        let publisher = service.publisher().unwrap();
        let subscriber = service.subscriber().unwrap();
        let buffer = transport.labels.buffer_size as u64;
        for seq in 0..buffer + 3 {
            let mut s = publisher.loan(10).unwrap();
            s.payload_mut().fill(seq as u8);
            s.user_header_mut().sequence = seq;
            publisher.send(s).unwrap();
        }
        let mut got = Vec::new();
        while let Some(s) = subscriber.receive().unwrap() {
            assert!(
                s.payload()
                    .iter()
                    .all(|&b| b as u64 == s.user_header().sequence)
            );
            got.push(s.user_header().sequence);
        }
        assert_eq!(got, (3..buffer + 3).collect::<Vec<_>>());
    }
    assert!(flowssc_wire::release_namespace(&transport).unwrap());
    assert!(shm_files(&transport.prefix).is_empty());
}

#[test]
fn receive_newest_skips_stale_frames_but_keeps_tombstones() {
    let transport = test_transport("newest");
    {
        let node = create_node(&transport, "wire-test").unwrap();
        let service = open_tensor_service::<LabelsHop>(&node, &transport).unwrap();
        let publisher = service.publisher().unwrap();
        let subscriber = service.subscriber().unwrap();
        let send = |seq: u64, dropped: bool| {
            let mut s = publisher.loan(if dropped { 0 } else { 10 }).unwrap();
            s.payload_mut().fill(seq as u8);
            s.user_header_mut().sequence = seq;
            if dropped {
                s.user_header_mut().mark_dropped(DropReason::Compute);
            }
            publisher.send(s).unwrap();
        };
        // A tombstone first is returned at once; frames with a newer sample behind them are
        // stale, even when that sample is a tombstone (which is kept).
        // (Four samples: the hop's buffer.)
        assert_eq!(transport.labels.buffer_size, 4);
        for (seq, dropped) in [(0, true), (1, false), (2, false), (3, true)] {
            send(seq, dropped);
        }
        let mut got = Vec::new();
        while let Some(n) = subscriber.receive_newest().unwrap() {
            let h = *n.sample.user_header();
            got.push((h.sequence, h.is_dropped(), n.skipped));
            if h.sequence == 3 {
                send(4, false);
                send(5, false);
            }
        }
        assert_eq!(got, vec![(0, true, 0), (3, true, 2), (5, false, 1)]);
        // One queued frame alone is taken as it is.
        send(6, false);
        let n = subscriber.receive_newest().unwrap().expect("frame 6");
        assert_eq!((n.sample.user_header().sequence, n.skipped), (6, 0));
        assert!(n.sample.payload().iter().all(|&b| b == 6));
    }
    assert!(flowssc_wire::release_namespace(&transport).unwrap());
    assert!(shm_files(&transport.prefix).is_empty());
}

#[test]
fn a_bad_prefix_is_a_clear_error() {
    let transport = TransportConfig {
        prefix: "a/b".into(),
        ..TransportConfig::default()
    };
    let err = create_node(&transport, "x").expect_err("invalid prefix");
    assert!(err.to_string().contains("transport.prefix"), "{err}");
}

/// Loans, fills and sends one labels sample with sequence `seq`; returns what `send` said.
fn send_labels(
    publisher: &flowssc_wire::TensorPublisher<LabelsHop>,
    seq: u64,
) -> Result<usize, flowssc_wire::WireError> {
    let mut sample = publisher.loan(10).unwrap();
    sample.payload_mut().fill(seq as u8);
    sample.user_header_mut().sequence = seq;
    publisher.send(sample)
}

#[test]
fn a_backpressure_hop_never_overwrites_a_full_subscriber() {
    let mut transport = test_transport("bp");
    transport.labels.overflow = flowssc_wire::Overflow::Backpressure;
    transport.labels.backpressure_timeout = Duration::from_millis(50);
    let buffer = transport.labels.buffer_size as u64;
    {
        let node = create_node(&transport, "wire-test").unwrap();
        let service = open_tensor_service::<LabelsHop>(&node, &transport).unwrap();
        let publisher = service.publisher().unwrap();
        let subscriber = service.subscriber().unwrap();
        for seq in 0..buffer {
            assert_eq!(send_labels(&publisher, seq).unwrap(), 1, "sample {seq}");
        }
        // The buffer is full and nobody reads: the send waits its bound, then fails.
        let refused = send_labels(&publisher, buffer);
        assert!(refused.is_err(), "a full buffer took one more: {refused:?}");
        let mut got = Vec::new();
        while let Some(sample) = subscriber.receive().unwrap() {
            assert!(
                sample
                    .payload()
                    .iter()
                    .all(|&v| v == sample.user_header().sequence as u8)
            );
            got.push(sample.user_header().sequence);
        }
        assert_eq!(got, (0..buffer).collect::<Vec<_>>());
        // Room again: the next send goes through.
        assert_eq!(send_labels(&publisher, buffer + 1).unwrap(), 1);
    }
    assert!(flowssc_wire::release_namespace(&transport).unwrap());
    assert!(shm_files(&transport.prefix).is_empty());
}
