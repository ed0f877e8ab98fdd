//! Criterion benches of the transport alone, for tensors of 1, 2.6 and 8 MB:
//!
//! * `iceoryx2/loan`: loan a sample from the publisher's shared-memory pool and return it;
//! * `iceoryx2/loan_write`: loan and write every byte (what a producing kernel does anyway);
//! * `iceoryx2/send_receive`: loan, send (with the wake-up notify), receive, release;
//! * `iceoryx2/loan_write_send_receive`: the whole hop;
//! * `iceoryx2/cross_thread_round_trip`: loan + send to another thread (its own node and ports,
//!   as another process would have) that blocks on the event wake-up, receives, and answers
//!   with a one-element sample the sender blocks on: two event wake-ups per iteration, the cost
//!   a pipeline hop pays on top of the in-process numbers;
//! * `heartbeat/send/N_monitors`: one stage heartbeat sent (publish + wake-up notify) with the
//!   supervisor's receiver and N `flowssc top` pollers attached: what a monitor costs a stage
//!   (only the send is timed; the readers drain between sends, outside the timing);
//! * `unix_socket/write_read`: the copying baseline, header + payload written into a Unix
//!   socket pair and read into the consumer's buffer by another thread (which acknowledges with
//!   one byte, so an iteration is one complete one-way transfer).
//!
//! The iceoryx2 services use a prefix of their own (`flowssc_tbench<pid>_`) and every file of it
//! is released at the end. Filter as usual: `cargo bench --bench transport -- unix_socket`.

use std::hint::black_box;
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::time::{Duration, Instant};

use criterion::{BenchmarkGroup, Criterion, Throughput, measurement::WallTime};
use flowssc_cli::commands::bench_pipeline::socket_runtime::{read_frame, write_frame};
use flowssc_wire::{
    CoarseHop, FrameHeader, Heartbeat, LabelsHop, LatentHop, TransportConfig, create_node,
    open_health, open_tensor_service, release_namespace,
};

/// Tensor sizes in bytes: 1 MB, 2.6 MB (about a KITTI f32 image crop or a 2 MB label grid plus
/// headroom) and 8 MB.
const SIZES: [(&str, usize); 3] = [("1MB", 1 << 20), ("2.6MB", 2_600_000), ("8MB", 8 << 20)];

fn main() {
    let mut criterion = Criterion::default()
        .sample_size(20)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2))
        .configure_from_args();
    iceoryx2_hops(&mut criterion);
    iceoryx2_round_trip(&mut criterion);
    heartbeat_send(&mut criterion);
    unix_socket(&mut criterion);
    criterion.final_summary();
}

fn group<'a>(c: &'a mut Criterion, name: &str) -> BenchmarkGroup<'a, WallTime> {
    c.benchmark_group(name)
}

fn iceoryx2_hops(c: &mut Criterion) {
    let mut transport = TransportConfig {
        prefix: format!("flowssc_tbench{}_", std::process::id()),
        ..TransportConfig::default()
    };
    transport.labels.max_len = SIZES.iter().map(|s| s.1).max().unwrap_or(0);
    {
        let node = create_node(&transport, "flowssc-transport-bench").expect("iceoryx2 node");
        let service = open_tensor_service::<LabelsHop>(&node, &transport).expect("service");
        let publisher = service.publisher().expect("publisher");
        let subscriber = service.subscriber().expect("subscriber");
        let mut g = group(c, "iceoryx2");
        for (name, bytes) in SIZES {
            g.throughput(Throughput::Bytes(bytes as u64));
            g.bench_function(format!("loan/{name}"), |b| {
                b.iter(|| drop(black_box(publisher.loan(bytes).expect("loan"))))
            });
            g.bench_function(format!("loan_write/{name}"), |b| {
                b.iter(|| {
                    let mut s = publisher.loan(bytes).expect("loan");
                    s.payload_mut().fill(7);
                    black_box(s)
                })
            });
            g.bench_function(format!("send_receive/{name}"), |b| {
                b.iter(|| {
                    let s = publisher.loan(bytes).expect("loan");
                    publisher.send(s).expect("send");
                    let got = subscriber.receive().expect("receive").expect("a sample");
                    black_box(got.payload().len())
                })
            });
            g.bench_function(format!("loan_write_send_receive/{name}"), |b| {
                b.iter(|| {
                    let mut s = publisher.loan(bytes).expect("loan");
                    s.payload_mut().fill(7);
                    publisher.send(s).expect("send");
                    let got = subscriber.receive().expect("receive").expect("a sample");
                    black_box(got.payload()[bytes - 1])
                })
            });
        }
        g.finish();
        let _ = subscriber.clear_events();
    }
    if let Err(e) = release_namespace(&transport) {
        eprintln!("cannot release {}: {e}", transport.prefix);
    }
}

fn heartbeat_send(c: &mut Criterion) {
    let transport = TransportConfig {
        prefix: format!("flowssc_tbenchhb{}_", std::process::id()),
        ..TransportConfig::default()
    };
    {
        let node = create_node(&transport, "flowssc-transport-bench").expect("iceoryx2 node");
        let health = open_health(&node, &transport).expect("health service");
        let sender = health.sender().expect("sender");
        let supervisor = health.receiver().expect("receiver");
        let mut g = group(c, "heartbeat");
        for monitors in [0, 1, 2] {
            let pollers: Vec<_> = (0..monitors)
                .map(|_| health.poller().expect("poller"))
                .collect();
            g.bench_function(format!("send/{monitors}_monitors"), |b| {
                b.iter_custom(|iters| {
                    let mut sent = Duration::ZERO;
                    for i in 0..iters {
                        let beat = Heartbeat {
                            beat: i,
                            ..Heartbeat::default()
                        };
                        let start = Instant::now();
                        sender.send(black_box(beat)).expect("send");
                        sent += start.elapsed();
                        supervisor
                            .drain(|b| {
                                black_box(b);
                            })
                            .expect("drain");
                        if i % 16 == 0 {
                            for p in &pollers {
                                p.drain(|b| {
                                    black_box(b);
                                })
                                .expect("drain");
                            }
                        }
                    }
                    sent
                })
            });
        }
    }
    if let Err(e) = release_namespace(&transport) {
        eprintln!("cannot release {}: {e}", transport.prefix);
    }
}

fn round_trip_transport() -> TransportConfig {
    let mut transport = TransportConfig {
        prefix: format!("flowssc_tbenchrt{}_", std::process::id()),
        ..TransportConfig::default()
    };
    transport.coarse.max_len = SIZES.iter().map(|s| s.1).max().unwrap_or(0);
    transport.latent.max_len = 1;
    transport
}

/// The answering side: receives every `coarse` sample and answers each on `latent`; a sample
/// of length 0 ends it.
fn echo(transport: TransportConfig, ready: std::sync::mpsc::Sender<()>) {
    let node = create_node(&transport, "flowssc-transport-echo").expect("echo node");
    let data = open_tensor_service::<CoarseHop>(&node, &transport).expect("data service");
    let acks = open_tensor_service::<LatentHop>(&node, &transport).expect("ack service");
    let subscriber = data.subscriber().expect("echo subscriber");
    let publisher = acks.publisher().expect("echo publisher");
    ready.send(()).expect("bench alive");
    loop {
        while let Some(sample) = subscriber.receive().expect("echo receive") {
            if sample.payload().is_empty() {
                return;
            }
            black_box(sample.payload()[sample.payload().len() - 1]);
            drop(sample);
            let mut ack = publisher.loan(1).expect("ack loan");
            ack.payload_mut()[0] = 1.0;
            publisher.send(ack).expect("ack send");
        }
        subscriber
            .listener()
            .blocking_wait(|_| {})
            .expect("echo wait");
    }
}

fn iceoryx2_round_trip(c: &mut Criterion) {
    let transport = round_trip_transport();
    {
        let node = create_node(&transport, "flowssc-transport-bench").expect("iceoryx2 node");
        let data = open_tensor_service::<CoarseHop>(&node, &transport).expect("data service");
        let acks = open_tensor_service::<LatentHop>(&node, &transport).expect("ack service");
        let publisher = data.publisher().expect("publisher");
        let subscriber = acks.subscriber().expect("ack subscriber");
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let t = transport.clone();
        let thread = std::thread::spawn(move || echo(t, ready_tx));
        ready.recv().expect("echo thread started");
        let mut g = group(c, "iceoryx2");
        for (name, bytes) in SIZES {
            g.throughput(Throughput::Bytes(bytes as u64));
            g.bench_function(format!("cross_thread_round_trip/{name}"), |b| {
                b.iter(|| {
                    let mut s = publisher.loan(bytes).expect("loan");
                    s.payload_mut()[0] = 7;
                    publisher.send(s).expect("send");
                    loop {
                        if let Some(ack) = subscriber.receive().expect("receive") {
                            break black_box(ack.payload()[0]);
                        }
                        subscriber.listener().blocking_wait(|_| {}).expect("wait");
                    }
                })
            });
        }
        g.finish();
        publisher
            .send(publisher.loan(0).expect("loan"))
            .expect("stop the echo");
        thread.join().expect("echo thread");
    }
    if let Err(e) = release_namespace(&transport) {
        eprintln!("cannot release {}: {e}", transport.prefix);
    }
}

fn unix_socket(c: &mut Criterion) {
    let (mut producer, mut consumer) = UnixStream::pair().expect("socket pair");
    let max = SIZES.iter().map(|s| s.1).max().unwrap_or(0);
    let reader = std::thread::spawn(move || {
        let (mut header, mut payload) = (FrameHeader::default(), Vec::<u8>::new());
        while let Ok(Ok(true)) = read_frame(&mut consumer, &mut header, &mut payload, max) {
            black_box(payload.last());
            if consumer.write_all(&[1]).is_err() {
                break;
            }
        }
    });
    let mut g = group(c, "unix_socket");
    for (name, bytes) in SIZES {
        let data = vec![7u8; bytes];
        let header = FrameHeader::default();
        g.throughput(Throughput::Bytes(bytes as u64));
        g.bench_function(format!("write_read/{name}"), |b| {
            b.iter(|| {
                write_frame(&mut producer, &header, &data).expect("write");
                let mut ack = [0u8];
                producer.read_exact(&mut ack).expect("ack");
            })
        });
    }
    g.finish();
    drop(producer);
    let _ = reader.join();
}
