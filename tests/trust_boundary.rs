//! The trust boundary of a stage's input: a rogue publisher in the test process writes hostile
//! headers into the refine stage's input service (wrong version, huge dims, a payload shorter
//! than its shape, a bad checksum, another model's id, sequence 2^62). Each is refused and
//! counted under its reason, a tombstone goes out for every refused frame with a usable
//! sequence number, the stage keeps running and every good frame arrives.

#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::process::{Command, Stdio};
use std::time::Instant;

use flowssc_testkit::TEST_MODEL_ID;
use flowssc_wire::{
    CoarseHop, DropReason, FrameHeader, LatentHop, MAX_RANK, MODEL_ID_LEN, Stage, create_node,
    open_health, open_tensor_service,
};
use pipeline_support::{PATIENCE, send_signal, test_config, write_config};

/// One frame the rogue publisher sends: how its header is spoiled, and what must come out.
struct Rogue {
    spoil: fn(&mut FrameHeader),
    /// `Some(reason)`: a tombstone of that reason; `None`: a computed latent.
    expect: Option<DropReason>,
}

#[test]
fn hostile_headers_are_refused_counted_and_tombstoned_and_the_stage_keeps_running() {
    let mut config = test_config("rogue", 8);
    // Every rogue frame is queued at once: room for all of them.
    config.transport.coarse.buffer_size = 16;
    config.transport.latent.buffer_size = 16;
    let (dir, path) = write_config(&config);

    let node = create_node(&config.transport, "flowssc-test-rogue").unwrap();
    let input = open_tensor_service::<CoarseHop>(&node, &config.transport).unwrap();
    let output = open_tensor_service::<LatentHop>(&node, &config.transport).unwrap();
    let health = open_health(&node, &config.transport).unwrap();
    let publisher = input.publisher().unwrap();
    let subscriber = output.subscriber().unwrap();
    let heartbeats = health.receiver().unwrap();

    let log = dir.join("refine.log");
    let mut child = Command::new(env!("CARGO_BIN_EXE_flowssc"))
        .args(["stage", "refine", "--config"])
        .arg(&path)
        .env("FLOWSSC_LOG", "info")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let log_text = || std::fs::read_to_string(&log).unwrap_or_default();

    // The stage's first heartbeat says it is up (its subscriber exists).
    let give_up = Instant::now() + PATIENCE;
    let mut up = false;
    while !up && Instant::now() < give_up {
        heartbeats
            .drain(|b| up |= b.stage == Stage::Refine as u32)
            .unwrap();
        assert!(child.try_wait().unwrap().is_none(), "{}", log_text());
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    assert!(up, "no heartbeat from refine\n{}", log_text());

    let frames = [
        Rogue {
            spoil: |_| {},
            expect: None,
        },
        Rogue {
            spoil: |h| h.version = 99,
            expect: Some(DropReason::BadHeader),
        },
        Rogue {
            spoil: |h| {
                h.rank = MAX_RANK as u32;
                h.shape = [u32::MAX; MAX_RANK];
            },
            expect: Some(DropReason::BadHeader),
        },
        Rogue {
            spoil: |h| {
                h.set_shape(&[100]);
            },
            expect: Some(DropReason::BadHeader),
        },
        Rogue {
            spoil: |h| h.checksum ^= 1,
            expect: Some(DropReason::BadHeader),
        },
        Rogue {
            spoil: |h| h.model_id = [9; MODEL_ID_LEN],
            expect: Some(DropReason::ForeignModel),
        },
        Rogue {
            spoil: |h| h.sequence = 1 << 62,
            expect: None,
        },
        Rogue {
            spoil: |_| {},
            expect: None,
        },
    ];
    let payload: Vec<u8> = (0..50u8).collect();
    for (i, rogue) in frames.iter().enumerate() {
        let mut sample = publisher.loan(payload.len()).unwrap();
        sample.payload_mut().copy_from_slice(&payload);
        let header = sample.user_header_mut();
        *header = FrameHeader {
            frame_id: i as u64,
            sequence: i as u64,
            ack_floor: i as u64,
            model_id: TEST_MODEL_ID,
            ..FrameHeader::default()
        };
        header.set_shape(&[payload.len()]);
        header.seal_checksum(&payload);
        (rogue.spoil)(header);
        publisher.send(sample).unwrap();
    }

    // Every frame with a usable sequence number comes out once: a latent or a tombstone.
    let wanted = frames.len() - 1;
    let mut received = Vec::new();
    let give_up = Instant::now() + PATIENCE;
    while received.len() < wanted && Instant::now() < give_up {
        subscriber.clear_events().unwrap();
        while let Some(sample) = subscriber.receive().unwrap() {
            received.push((*sample.user_header(), sample.payload().len()));
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "refine died\n{}",
            log_text()
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    assert_eq!(received.len(), wanted, "{received:?}\n{}", log_text());
    for (header, len) in &received {
        let i = header.sequence as usize;
        assert!(
            i < frames.len() && i != 6,
            "unexpected sequence {}",
            header.sequence
        );
        match frames[i].expect {
            Some(reason) => {
                assert!(header.is_dropped(), "frame {i} not refused: {header:?}");
                assert_eq!((header.reason(), *len), (reason, 0), "frame {i}");
            }
            None => {
                assert!(!header.is_dropped(), "good frame {i} dropped: {header:?}");
                assert_eq!(*len, config.transport.latent.max_len, "frame {i}");
            }
        }
    }

    // The counters name each reason, the 2^62 frame included (it gets no tombstone).
    let mut counts = (0, 0);
    let give_up = Instant::now() + PATIENCE;
    while counts != (5, 1) && Instant::now() < give_up {
        heartbeats
            .drain(|b| {
                if b.stage == Stage::Refine as u32 {
                    counts = (
                        b.dropped[DropReason::BadHeader as usize],
                        b.dropped[DropReason::ForeignModel as usize],
                    );
                }
            })
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    assert_eq!(counts, (5, 1), "bad-header, foreign-model\n{}", log_text());
    let text = log_text();
    for part in [
        "header version 99",
        "payload checksum mismatch",
        "model id 0909",
    ] {
        assert!(text.contains(part), "{part:?} not logged\n{text}");
    }
    assert!(child.try_wait().unwrap().is_none(), "refine died\n{text}");

    send_signal(child.id() as i32, libc::SIGTERM);
    let give_up = Instant::now() + PATIENCE;
    while child.try_wait().unwrap().is_none() && Instant::now() < give_up {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let status = child.try_wait().unwrap().expect("refine stops on SIGTERM");
    assert!(status.success(), "refine exit {status:?}\n{}", log_text());
    drop((
        publisher, subscriber, heartbeats, input, output, health, node,
    ));
    // The stage is gone and so are this test's ports: nothing of the prefix may stay behind.
    assert!(
        flowssc_wire::release_namespace(&config.transport).unwrap(),
        "a node of the prefix is still alive"
    );
    let left: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with(&config.transport.prefix))
        .collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
