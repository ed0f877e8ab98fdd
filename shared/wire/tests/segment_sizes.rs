//! The pipeline's shared-memory files match the footprint formula ([`HopQos::footprint_bytes`]):
//! each hop's data segment file is the formula's size plus at most [`SEGMENT_OVERHEAD_MAX`]
//! bytes, and all the prefix's files together stay within 1 MiB of the summed footprints.
//! (With a 64-byte `payload_alignment`, iceoryx2 0.10 made these files 16-64x larger.)

use std::collections::BTreeMap;

use flowssc_wire::{
    CoarseHop, Hop, ImageHop, LabelsHop, LatentHop, SEGMENT_OVERHEAD_MAX, TransportConfig,
    create_node, footprints, open_tensor_service, service_name,
};

/// Size in bytes of every `/dev/shm` file of `prefix`, by name.
fn shm_files(prefix: &str) -> BTreeMap<String, u64> {
    std::fs::read_dir("/dev/shm")
        .map(|dir| {
            dir.filter_map(|e| e.ok())
                .filter_map(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    let size = e.metadata().ok()?.len();
                    name.starts_with(prefix).then_some((name, size))
                })
                .collect()
        })
        .unwrap_or_default()
}

/// Bound on everything but the data segments: service, port and connection bookkeeping.
const OTHER_FILES_MAX: u64 = 1 << 20;

#[test]
fn data_segments_match_the_footprint_formula() {
    let transport = TransportConfig {
        prefix: format!("fws{}_", std::process::id()),
        ..TransportConfig::default()
    };
    {
        let node = create_node(&transport, "wire-test").unwrap();
        // As in the pipeline: one publisher and one subscriber (the next stage) per hop.
        let image = open_tensor_service::<ImageHop>(&node, &transport).unwrap();
        let coarse = open_tensor_service::<CoarseHop>(&node, &transport).unwrap();
        let latent = open_tensor_service::<LatentHop>(&node, &transport).unwrap();
        let labels = open_tensor_service::<LabelsHop>(&node, &transport).unwrap();
        let _ports = (
            (image.publisher().unwrap(), image.subscriber().unwrap()),
            (coarse.publisher().unwrap(), coarse.subscriber().unwrap()),
            (latent.publisher().unwrap(), latent.subscriber().unwrap()),
            (labels.publisher().unwrap(), labels.subscriber().unwrap()),
        );

        let files = shm_files(&transport.prefix);
        let mut segments: Vec<u64> = files
            .iter()
            .filter(|(name, _)| name.ends_with(".data"))
            .map(|(_, &size)| size)
            .collect();
        segments.sort_unstable();
        let per_hop = footprints(&transport);
        let mut expected: Vec<u64> = per_hop.iter().map(|&(_, b)| b as u64).collect();
        expected.sort_unstable();
        let total: u64 = files.values().sum();
        eprintln!("data segments {segments:?}, formula {expected:?}, all {total} bytes");
        assert_eq!(segments.len(), 4, "one data segment per hop: {files:?}");
        for (&found, &formula) in segments.iter().zip(&expected) {
            assert!(
                (formula..=formula + SEGMENT_OVERHEAD_MAX as u64).contains(&found),
                "data segment of {found} bytes, formula {formula} (+ at most \
                 {SEGMENT_OVERHEAD_MAX}); per hop {per_hop:?}"
            );
        }
        let footprint: u64 = expected.iter().sum();
        assert!(
            (footprint..=footprint + OTHER_FILES_MAX).contains(&total),
            "all {} files {total} bytes vs footprint {footprint}: {files:?}",
            files.len()
        );
        // The image hop of a default config is the 376 x 1241 x 3 KITTI image, not inflated.
        let image_bytes = per_hop
            .iter()
            .find(|(name, _)| *name == service_name(ImageHop::NAME))
            .map(|&(_, b)| b)
            .unwrap();
        let samples = transport.image.samples_per_publisher();
        assert!(
            image_bytes < samples * (3 * 376 * 1241 + 512),
            "{image_bytes}"
        );
        assert!(<ImageHop as Hop>::qos(&transport).max_len == 3 * 376 * 1241);
    }
    assert!(flowssc_wire::release_namespace(&transport).unwrap());
    assert!(shm_files(&transport.prefix).is_empty());
}
