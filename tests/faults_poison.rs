//! A poison frame in dataset mode (TEST ONLY transform): refine aborts every time one frame
//! reaches it. After `supervisor.poison-after` crashes the supervisor quarantines that frame,
//! ingest sends it on as a `poison` tombstone, and the run finishes with every other frame
//! delivered, in order, the quarantined one accounted for.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use flowssc_testkit::Crash;
use flowssc_wire::DropReason;
use pipeline_support::*;

#[test]
fn a_frame_that_crashes_its_stage_every_time_is_quarantined_and_the_run_goes_on() {
    let frames = 12;
    let poison = 5;
    let mut config = test_config("poison", frames);
    config.supervisor.poison_after = 3;
    config.supervisor.max_restarts = 10;
    let faults = TestFaults {
        crashes: vec![Crash {
            stage: "refine".into(),
            sequence: poison,
        }],
        ..TestFaults::default()
    };
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start_with_faults(&config, &faults);

    let log = pipeline.finish(&mut consumer, frames);
    let (sequences, _) = consumer.deduplicated();
    assert_eq!(sequences, (0..frames).collect::<Vec<_>>(), "{log}");
    for f in &consumer.frames {
        assert!(
            f.correct,
            "frame {} is not intact: {:?}",
            f.header.sequence, f.header
        );
        let quarantined = f.header.sequence == poison;
        assert_eq!(f.header.is_dropped(), quarantined, "{:?}", f.header);
        if quarantined {
            assert_eq!(f.header.reason(), DropReason::Poison, "{:?}", f.header);
        }
    }
    assert_eq!(log.matches("test fault: crashing").count(), 3, "{log}");
    assert!(log.contains("frame quarantined"), "{log}");
    // The run report counts it once, under its reason.
    assert!(
        log.lines()
            .any(|l| l.contains("dropped (poison 1)") || l.contains("poison 1")),
        "{log}"
    );
    assert_clean(&config, consumer);
}
