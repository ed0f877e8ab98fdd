//! Writes random weights like `flowssc init-weights`, building only this crate (used by
//! `reference/make_fixtures.py`): `cargo run -p flowssc-model --example init_weights -- CONFIG
//! SEED OUT [f32|bf16|f16]`.

use std::path::PathBuf;

use flowssc_model::init::write_init_weights;
use flowssc_model::{ModelConfig, StoredDtype, WeightFile};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [config, seed, out, rest @ ..] = args.as_slice() else {
        return Err("usage: init_weights CONFIG SEED OUT [f32|bf16|f16]".into());
    };
    let dtype = match rest.first().map(String::as_str) {
        None | Some("f32") => StoredDtype::F32,
        Some("bf16") => StoredDtype::Bf16,
        Some("f16") => StoredDtype::F16,
        Some(other) => return Err(format!("unknown dtype `{other}`").into()),
    };
    let cfg = ModelConfig::load(config)?;
    let out = PathBuf::from(out);
    write_init_weights(&cfg, seed.parse()?, dtype, &out)?;
    WeightFile::open_validated(&out, &cfg)?;
    Ok(())
}
