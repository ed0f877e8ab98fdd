//! The running pipeline's `/dev/shm` files match the footprint formula (issue 6): with the
//! default transport config (full-size KITTI image, 2 MiB label grids), every data segment is
//! either one hop's (its [`HopQos::footprint_bytes`] plus at most `SEGMENT_OVERHEAD_MAX`) or a
//! small control-plane one, each hop has exactly one, and all the prefix's files together stay
//! within 1 MiB of the hops' summed footprint. Sizes, not timings: asserting them is stable.
//!
//! [`HopQos::footprint_bytes`]: flowssc_wire::HopQos::footprint_bytes
// TEST ONLY stand-ins and fault hooks: the suite runs with `--features test-kit` (README).
#![cfg(feature = "test-kit")]

mod pipeline_support;

use std::collections::BTreeMap;

use flowssc_wire::{SEGMENT_OVERHEAD_MAX, TransportConfig, footprints};
use pipeline_support::*;

/// Size of every `/dev/shm` file of `prefix`, by name.
fn shm_sizes(prefix: &str) -> BTreeMap<String, u64> {
    std::fs::read_dir("/dev/shm")
        .map(|dir| {
            dir.filter_map(Result::ok)
                .filter_map(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    let size = e.metadata().ok()?.len();
                    name.starts_with(prefix).then_some((name, size))
                })
                .collect()
        })
        .unwrap_or_default()
}

/// Largest control-plane data segment (health, progress: a few dozen bytes per message).
const CONTROL_SEGMENT_MAX: u64 = 256 << 10;
/// Bound on everything beyond the hops' data segments.
const OTHER_FILES_MAX: u64 = 1 << 20;

#[test]
fn a_running_pipeline_maps_what_the_formula_says() {
    let mut config = test_config("shm", 60);
    config.transport = TransportConfig {
        prefix: config.transport.prefix.clone(),
        ..TransportConfig::default()
    };
    config.source.image_shape = [3, 376, 1241];
    let mut pipeline = Pipeline::start(&config);
    // Sample the prefix's files while the pipeline runs; keep the largest snapshot (every
    // stage up, all four hops with their publisher).
    let mut files = BTreeMap::new();
    let give_up = std::time::Instant::now() + PATIENCE;
    while pipeline.child.try_wait().unwrap().is_none() && std::time::Instant::now() < give_up {
        let now = shm_sizes(&config.transport.prefix);
        if now.values().sum::<u64>() > files.values().sum::<u64>() {
            files = now;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    assert!(
        pipeline.wait().is_some_and(|s| s.success()),
        "{}",
        pipeline.log()
    );

    let hops = footprints(&config.transport);
    let mut per_hop = vec![0usize; hops.len()];
    for (name, &size) in files.iter().filter(|(n, _)| n.ends_with(".data")) {
        let hop = hops
            .iter()
            .position(|&(_, f)| (f as u64..=(f + SEGMENT_OVERHEAD_MAX) as u64).contains(&size));
        match hop {
            Some(i) if size > CONTROL_SEGMENT_MAX => per_hop[i] += 1,
            _ => assert!(
                size <= CONTROL_SEGMENT_MAX,
                "{name}: {size} bytes matches no hop's footprint {hops:?}"
            ),
        }
    }
    // Coarse and labels have the same footprint: together they own two segments.
    let coarse_labels: usize = hops
        .iter()
        .zip(&per_hop)
        .filter(|((n, _), _)| n.ends_with("coarse") || n.ends_with("labels"))
        .map(|(_, &c)| c)
        .sum();
    let named = |n: &str| hops.iter().position(|(h, _)| h.ends_with(n)).unwrap();
    assert_eq!(
        (per_hop[named("image")], per_hop[named("latent")]),
        (1, 1),
        "{files:?}"
    );
    assert_eq!(coarse_labels, 2, "{files:?}");
    let total: u64 = files.values().sum();
    let footprint: u64 = hops.iter().map(|&(_, f)| f as u64).sum();
    assert!(
        (footprint..=footprint + OTHER_FILES_MAX).contains(&total),
        "{} files of {total} bytes, footprint {footprint}: {files:?}",
        files.len()
    );
    let _ = flowssc_wire::release_namespace(&config.transport);
    let left = shm_files(&config.transport.prefix);
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}
