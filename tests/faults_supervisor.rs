//! Fault injection, scenario 3: the supervisor is SIGKILLed mid-run. Its stages notice and exit
//! by themselves (no orphans), and a new supervisor on the same prefix starts cleanly (the
//! dead supervisor's stale node is removed) and runs the dataset to completion: every frame
//! delivered, in order, as the single-process chain computes it, nothing left in /dev/shm.
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use pipeline_support::*;

#[test]
fn a_new_supervisor_on_the_prefix_of_a_killed_one_runs_to_completion() {
    let frames = 30;
    let config = test_config("super", frames);
    let dir = marker_dir(&config);
    let mut faults = TestFaults::default();
    // Refine holds frame 12 (released below), so the kill lands mid-run for certain.
    let marker = dir.join("refine-12");
    faults
        .holds
        .push(hold("refine", 12, HoldPoint::Received, marker.clone()));
    let mut first = Consumer::new(&config);
    let mut pipeline = Pipeline::start_with_faults(&config, &faults);
    assert!(
        wait_for_marker(&marker).is_some(),
        "refine never reached frame 12\n{}",
        pipeline.log()
    );
    assert!(
        first.wait_until(|got| got.len() >= 12),
        "{}",
        pipeline.log()
    );
    pipeline.signal(libc::SIGKILL);
    assert!(pipeline.wait().is_some());
    // The held refine gets its SIGTERM too; let it finish the hold so it can stop.
    release(&marker);
    assert!(
        wait_for_no_alive_nodes(&config, "flowssc-test-consumer"),
        "stages outlived their supervisor: {:?}",
        flowssc_wire::list_nodes(&config.transport)
    );
    let dead: Vec<_> = flowssc_wire::list_nodes(&config.transport)
        .unwrap()
        .into_iter()
        .filter(|n| !n.alive)
        .map(|n| n.name)
        .collect();
    // At most the killed supervisor's own node is left (dead); the next node removes it.
    assert!(dead.iter().all(|n| n == "flowssc-supervisor"), "{dead:?}");
    assert!(first.frames.iter().all(|f| f.correct));
    drop(first);

    // Same prefix, same config (the hold's marker exists, so it does not fire again).
    let mut consumer = Consumer::new(&config);
    let mut second = Pipeline::start_with_faults(&config, &faults);
    let all = consumer.wait_until(|got| got.len() as u64 >= frames);
    let status = second.wait();
    let log = second.log();
    assert!(all, "got {:?}\n{log}", consumer.sequences());
    assert!(status.is_some_and(|s| s.success()), "{status:?}\n{log}");
    assert!(!log.contains("stage failed"), "{log}");
    assert_eq!(
        consumer.sequences(),
        (0..frames).collect::<Vec<_>>(),
        "{log}"
    );
    assert!(consumer.frames.iter().all(|f| f.correct));
    let nodes = flowssc_wire::list_nodes(&config.transport).unwrap();
    assert!(
        nodes
            .iter()
            .all(|n| n.alive && n.name == "flowssc-test-consumer"),
        "{nodes:?}"
    );
    assert_clean(&config, consumer);
    let _ = std::fs::remove_dir_all(&dir);
}
