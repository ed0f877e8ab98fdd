//! The committed pipeline config equals `flowssc gen-config`, and a bad config fails with a
//! clear message before any process starts.

use std::process::Command;

#[test]
fn committed_config_equals_the_defaults() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/pipeline.toml");
    let committed = std::fs::read_to_string(path).expect("config/pipeline.toml");
    assert_eq!(
        committed,
        flowssc_stage::default_config_text(),
        "config/pipeline.toml drifted: regenerate it with `flowssc gen-config > config/pipeline.toml`"
    );
    let out = Command::new(env!("CARGO_BIN_EXE_flowssc"))
        .arg("gen-config")
        .output()
        .unwrap();
    assert!(out.status.success());
    assert_eq!(String::from_utf8(out.stdout).unwrap(), committed);
}

#[test]
fn the_two_core_layout_differs_from_the_defaults_only_in_its_stage_layout() {
    use flowssc_stage::PipelineConfig;
    let path = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/pipeline-2core.toml"
    ));
    let two_core = PipelineConfig::from_file(path).expect("config/pipeline-2core.toml loads");
    two_core.validate(path).expect("and validates");
    let defaults = PipelineConfig::from_toml(
        &flowssc_stage::default_config_text(),
        std::path::Path::new("defaults"),
    )
    .unwrap();
    let layout = |c: &PipelineConfig| {
        let s = &c.stages;
        [&s.ingest, &s.coarse, &s.refine, &s.decode].map(|st| (st.cores.clone(), st.threads))
    };
    assert_eq!(
        layout(&two_core),
        [(vec![0], 1), (vec![0], 1), (vec![1], 1), (vec![0], 1)]
    );
    let mut relaid = two_core.clone();
    relaid.stages = defaults.stages.clone();
    assert_eq!(
        relaid, defaults,
        "only [stages.*] cores and threads may differ"
    );
}

#[test]
fn the_producer_config_differs_from_the_defaults_only_in_mode_source_and_prefix() {
    use flowssc_stage::{Mode, PipelineConfig, SourceKind};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let path = root.join("config/pipeline-service.toml");
    let service = PipelineConfig::from_file(&path).expect("config/pipeline-service.toml loads");
    service.validate(&path).expect("and validates");
    assert_eq!(
        (service.mode, service.source.kind),
        (Mode::Live, SourceKind::Service)
    );
    // Its camera (relative to the repository root, where the README's commands run) reads.
    let camera = service.source.camera.clone().expect("a camera");
    let camera = flowssc_scene::camera::Camera::read_toml(&root.join(camera)).unwrap();
    assert_eq!((camera.config().width, camera.config().height), (1226, 370));
    let defaults = PipelineConfig::from_toml(
        &flowssc_stage::default_config_text(),
        std::path::Path::new("defaults"),
    )
    .unwrap();
    let mut back = service.clone();
    back.mode = defaults.mode;
    back.source = defaults.source.clone();
    back.transport.prefix = defaults.transport.prefix.clone();
    assert_eq!(
        back, defaults,
        "only mode, [source] and the prefix may differ"
    );
}

#[test]
fn an_unknown_key_is_refused_with_file_and_key() {
    let dir = std::env::temp_dir().join(format!("flowssc-badcfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    let text = flowssc_stage::default_config_text().replace("[flow]", "[flow]\nwindw = 2");
    std::fs::write(&path, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_flowssc"))
        .args(["stage", "supervisor", "--config"])
        .arg(&path)
        .output()
        .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml") && err.contains("windw"), "{err}");
}
