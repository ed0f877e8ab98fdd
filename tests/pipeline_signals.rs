//! Shutdown paths of the real pipeline processes: SIGTERM to the supervisor stops everything
//! cleanly; a SIGKILLed supervisor takes its stages with it (no orphans).
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use flowssc_stage::Mode;
use pipeline_support::*;

fn live_config(tag: &str) -> flowssc_stage::PipelineConfig {
    let mut config = test_config(tag, 0);
    config.mode = Mode::Live;
    config.source.rate_hz = 50.0;
    config
}

#[test]
fn sigterm_stops_the_pipeline_and_leaves_no_shared_memory() {
    let config = live_config("term");
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start(&config);
    assert!(
        consumer.wait_until(|got| got.len() >= 5),
        "{}",
        pipeline.log()
    );
    pipeline.signal(libc::SIGTERM);
    let status = pipeline.wait();
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}\n{}",
        pipeline.log()
    );
    assert!(consumer.frames.iter().all(|f| f.correct));
    assert!(wait_for_no_alive_nodes(&config, "flowssc-test-consumer"));
    let nodes = flowssc_wire::list_nodes(&config.transport).unwrap();
    assert!(
        nodes.iter().all(|n| n.name == "flowssc-test-consumer"),
        "nodes left: {nodes:?}"
    );
    assert_clean(&config, consumer);
}

#[test]
fn stages_exit_when_the_supervisor_is_killed() {
    let config = live_config("orphan");
    let mut consumer = Consumer::new(&config);
    let mut pipeline = Pipeline::start(&config);
    assert!(
        consumer.wait_until(|got| got.len() >= 5),
        "{}",
        pipeline.log()
    );
    pipeline.signal(libc::SIGKILL);
    assert!(pipeline.wait().is_some());
    assert!(
        wait_for_no_alive_nodes(&config, "flowssc-test-consumer"),
        "stages outlived their supervisor: {:?}",
        flowssc_wire::list_nodes(&config.transport)
    );
    // Only the supervisor's own node was left behind (it died); the stages cleaned up.
    let dead: Vec<_> = flowssc_wire::list_nodes(&config.transport)
        .unwrap()
        .into_iter()
        .filter(|n| !n.alive)
        .collect();
    assert!(
        dead.iter().all(|n| n.name == "flowssc-supervisor"),
        "{dead:?}"
    );
    flowssc_wire::cleanup_dead_nodes(consumer.node());
    assert_clean(&config, consumer);
}
