//! What a subscriber keeps of a publisher that goes away (dropped here; a killed stage's goes
//! the same way once the supervisor cleans up its dead node): everything once it has connected (called `receive()` while the publisher lived),
//! nothing when it never did. The pipeline's exactly-once delivery to an output consumer across
//! a decode restart rests on the first half; the second is why a consumer must keep receiving.

use flowssc_wire::{LabelsHop, TransportConfig, create_node, open_tensor_service};

/// Sends sequences 0..3 from a publisher on its own node that is dropped afterwards; returns
/// what the subscriber, created first, receives after that.
fn received_after_the_publisher_is_gone(tag: &str, connect_first: bool) -> Vec<u64> {
    let mut transport = TransportConfig {
        prefix: format!("fwv{}{tag}_", std::process::id()),
        ..TransportConfig::default()
    };
    transport.labels.max_len = 16;
    transport.labels.buffer_size = 8;
    let consumer = create_node(&transport, "consumer").unwrap();
    let service = open_tensor_service::<LabelsHop>(&consumer, &transport).unwrap();
    let subscriber = service.subscriber().unwrap();
    {
        let producer = create_node(&transport, "decode").unwrap();
        let publisher = open_tensor_service::<LabelsHop>(&producer, &transport)
            .unwrap()
            .publisher()
            .unwrap();
        if connect_first {
            assert!(subscriber.receive().unwrap().is_none());
        }
        for sequence in 0..3 {
            let mut sample = publisher.loan(4).unwrap();
            sample.payload_mut().fill(0);
            sample.user_header_mut().sequence = sequence;
            assert_eq!(
                publisher.send(sample).unwrap(),
                1,
                "delivered to the subscriber"
            );
        }
    }
    let mut got = Vec::new();
    while let Some(sample) = subscriber.receive().unwrap() {
        got.push(sample.user_header().sequence);
    }
    drop((subscriber, service, consumer));
    assert!(flowssc_wire::release_namespace(&transport).unwrap());
    got
}

#[test]
fn a_connected_subscriber_keeps_the_samples_of_a_vanished_publisher() {
    assert_eq!(
        received_after_the_publisher_is_gone("conn", true),
        [0, 1, 2]
    );
}

#[test]
fn a_never_connected_subscriber_loses_them() {
    // iceoryx2 0.10 behaviour; should this start failing, subscribers connect eagerly now.
    assert!(received_after_the_publisher_is_gone("lazy", false).is_empty());
}
