//! Config parsing and validation.

use flowssc_model::{ConfigError, ModelConfig, config::PRESETS};

#[test]
fn presets_parse_and_validate() {
    for name in PRESETS {
        let cfg = ModelConfig::preset(name).unwrap();
        assert_eq!(cfg.name, name);
        assert!(cfg.validate().is_ok());
    }
}

#[test]
fn paper_config_matches_the_paper() {
    let cfg = ModelConfig::preset("paper").unwrap();
    assert_eq!(cfg.grid.size, [256, 256, 32]);
    assert_eq!(cfg.triplane.size, [128, 128, 16]);
    assert_eq!(cfg.triplane.channels, 64);
    assert_eq!(cfg.num_queries(), 20480);
    assert_eq!(cfg.canvas(), [144, 144]);
    assert_eq!(cfg.token_grid(), [72, 72]);
    assert_eq!(
        (cfg.dit.dim, cfg.dit.depth, cfg.dit.heads, cfg.dit.patch),
        (768, 12, 12, 2)
    );
}

#[test]
fn load_accepts_preset_names_and_paths() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/models/edge.toml");
    let from_path = ModelConfig::load(root).unwrap();
    assert_eq!(from_path, ModelConfig::load("edge").unwrap());
    assert!(matches!(
        ModelConfig::load("huge"),
        Err(ConfigError::UnknownPreset { .. })
    ));
    let missing = ModelConfig::load("/nonexistent/x.toml").unwrap_err();
    assert!(matches!(missing, ConfigError::Read { .. }), "{missing}");
}

fn tiny_text() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/models/tiny.toml"
    ))
    .unwrap()
}

#[test]
fn unknown_field_is_rejected_with_its_name() {
    let text = tiny_text().replace("heads = 2\npatch", "heads = 2\nwidth = 3\npatch");
    let err = ModelConfig::from_toml_str(&text, "test")
        .unwrap_err()
        .to_string();
    assert!(err.contains("width"), "{err}");
}

#[test]
fn missing_field_is_rejected_with_its_name() {
    let text = tiny_text().replace("freq-dim = 32\n", "");
    let err = ModelConfig::from_toml_str(&text, "test")
        .unwrap_err()
        .to_string();
    assert!(err.contains("freq-dim"), "{err}");
}

#[test]
fn validation_reports_every_problem() {
    let text = tiny_text()
        .replace(
            "dim = 32\ndepth = 2\nheads = 2",
            "dim = 30\ndepth = 2\nheads = 4",
        )
        .replace("ups = [8, 8]", "ups = [8]")
        .replace("patch = 2", "patch = 3")
        .replace("default-steps = 1", "default-steps = 3");
    let err = ModelConfig::from_toml_str(&text, "broken.toml").unwrap_err();
    let ConfigError::Invalid { origin, problems } = &err else {
        panic!("{err}")
    };
    assert_eq!(origin, "broken.toml");
    let all = problems.join("\n");
    for needle in [
        "dit.dim (30)",
        "vae.decoder.ups",
        "dit.patch (3)",
        "sampler.default-steps",
    ] {
        assert!(all.contains(needle), "missing `{needle}` in:\n{all}");
    }
    assert!(problems.len() >= 4, "{all}");
}

#[test]
fn non_uniform_factor_is_rejected() {
    let text = tiny_text().replace("size = [8, 8, 2]", "size = [8, 8, 4]");
    let err = ModelConfig::from_toml_str(&text, "t")
        .unwrap_err()
        .to_string();
    assert!(err.contains("triplane.size"), "{err}");
}

#[test]
fn auto_dtype_is_bf16_only_where_the_cpu_has_native_bf16() {
    use flowssc_kernels::Isa;
    use flowssc_model::config::{DtypeChoice, RuntimeDtype};
    for isa in Isa::ALL {
        let want = if isa == Isa::Avx512Bf16 {
            RuntimeDtype::Bf16
        } else {
            RuntimeDtype::F32
        };
        assert_eq!(DtypeChoice::Auto.resolve(isa), want, "{isa}");
        assert_eq!(DtypeChoice::F32.resolve(isa), RuntimeDtype::F32, "{isa}");
        assert_eq!(DtypeChoice::Bf16.resolve(isa), RuntimeDtype::Bf16, "{isa}");
    }
    for choice in [DtypeChoice::Auto, DtypeChoice::F32, DtypeChoice::Bf16] {
        assert_eq!(DtypeChoice::parse(choice.name()), Ok(choice));
    }
    let err = DtypeChoice::parse("f16").unwrap_err().to_string();
    assert!(
        err.contains("auto, f32 or bf16") && err.contains("f16"),
        "{err}"
    );
}

#[test]
fn the_edge_preset_asks_for_auto_and_a_file_may_force_a_dtype() {
    use flowssc_model::config::DtypeChoice;
    let edge = ModelConfig::preset("edge").unwrap();
    assert_eq!(edge.runtime.dtype, DtypeChoice::Auto);
    let text = include_str!("../../../config/models/edge.toml")
        .replace("dtype = \"auto\"", "dtype = \"bf16\"");
    let forced = ModelConfig::from_toml_str(&text, "forced.toml").unwrap();
    assert_eq!(forced.runtime.dtype, DtypeChoice::Bf16);
    let bad = text.replace("dtype = \"bf16\"", "dtype = \"f64\"");
    let err = ModelConfig::from_toml_str(&bad, "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("bad.toml") && err.contains("auto"), "{err}");
}
