//! `flowssc model-info`: parameters, FLOPs per stage and activation memory of a model config.

use anyhow::Context;
use flowssc_model::ModelConfig;
use flowssc_model::flops::{ModelCost, model_cost};
use flowssc_model::weights::expected_tensors;

/// Arguments of `flowssc model-info`.
#[derive(clap::Args)]
pub struct ModelInfoArgs {
    /// Preset name (tiny, edge, paper) or path to a model TOML file.
    #[arg(long)]
    pub config: String,
    /// Print one JSON object (`params`, `gflops`, `activation_mib`, each keyed by stage).
    #[arg(long)]
    pub json: bool,
    /// Weights file: also print the model identity (`model_id`, 64 hex digits) that the
    /// pipeline writes into every frame header for this config and these weights.
    #[arg(long)]
    pub weights: Option<std::path::PathBuf>,
}

/// Runs the subcommand.
pub fn run(args: ModelInfoArgs) -> anyhow::Result<()> {
    let cfg = ModelConfig::load(&args.config)
        .with_context(|| format!("loading model config `{}`", args.config))?;
    let cost = model_cost(&cfg);
    let model_id = match &args.weights {
        Some(w) => Some(flowssc_model::model_id_hex(&flowssc_model::model_identity(
            &cfg, w,
        )?)),
        None => None,
    };
    if args.json {
        let mut report = json_report(&cfg, &cost);
        if let Some(id) = &model_id {
            report["model_id"] = id.as_str().into();
        }
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", text_report(&cfg, &cost));
        if let Some(id) = &model_id {
            println!("model_id {id}");
        }
    }
    Ok(())
}

/// The `--json` object: `params`, `gflops`, `activation_mib` keyed by stage, plus totals.
pub fn json_report(cfg: &ModelConfig, cost: &ModelCost) -> serde_json::Value {
    let mut params = serde_json::Map::new();
    let mut gflops = serde_json::Map::new();
    let mut act = serde_json::Map::new();
    for (stage, c) in cost.stages() {
        params.insert(stage.into(), c.params.into());
        gflops.insert(stage.into(), (c.flops / 1e9).into());
        act.insert(
            stage.into(),
            (c.activation_bytes as f64 / (1024.0 * 1024.0)).into(),
        );
    }
    let steps = cfg.sampler.default_steps;
    serde_json::json!({
        "config": cfg.name,
        "params": params,
        "gflops": gflops,
        "activation_mib": act,
        "total_params": total_params(cfg),
        "frame_gflops": cost.frame_flops(steps) / 1e9,
        "default_steps": steps,
        "dtype_choice": cfg.runtime.dtype.name(),
        "dtype": cfg.runtime_dtype().name(),
        "isa": flowssc_kernels::Isa::active().name(),
    })
}

/// Parameters of the whole file (the latent statistics are shared by encoder and decoder).
fn total_params(cfg: &ModelConfig) -> usize {
    expected_tensors(cfg).iter().map(|t| t.numel()).sum()
}

fn text_report(cfg: &ModelConfig, cost: &ModelCost) -> String {
    let mut out = format!(
        "model config `{}`: grid {:?}, triplane {:?} x {}, DiT {} tokens x {} wide, {} blocks\n",
        cfg.name,
        cfg.grid.size,
        cfg.triplane.size,
        cfg.triplane.channels,
        cfg.token_grid()[0] * cfg.token_grid()[1],
        cfg.dit.dim,
        cfg.dit.depth
    );
    out.push_str(&format!(
        "{:<12} {:>14} {:>12} {:>16}\n",
        "stage", "params", "GFLOP", "activations MiB"
    ));
    for (stage, c) in cost.stages() {
        out.push_str(&format!(
            "{stage:<12} {:>14} {:>12.3} {:>16.1}\n",
            c.params,
            c.flops / 1e9,
            c.activation_bytes as f64 / (1024.0 * 1024.0)
        ));
    }
    out.push_str(&format!("total params {}\n", total_params(cfg)));
    out.push_str(&format!(
        "runtime dtype on this CPU: {}\n",
        cfg.runtime_dtype_text()
    ));
    let steps = cfg.sampler.default_steps;
    out.push_str(&format!(
        "frame ({steps} step(s), encoder at {} tokens): {:.3} GFLOP\n",
        cfg.vae.encoder.expected_tokens,
        cost.frame_flops(steps) / 1e9
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_has_params_and_gflops_keyed_by_stage() {
        for name in flowssc_model::config::PRESETS {
            let cfg = ModelConfig::preset(name).unwrap();
            let report = json_report(&cfg, &model_cost(&cfg));
            for key in ["params", "gflops", "activation_mib"] {
                let map = report[key]
                    .as_object()
                    .unwrap_or_else(|| panic!("{name}: no `{key}`"));
                let mut stages: Vec<&str> = map.keys().map(String::as_str).collect();
                stages.sort_unstable();
                assert_eq!(
                    stages,
                    ["coarse", "dit_step", "vae_decoder", "vae_encoder"],
                    "{name} {key}"
                );
                assert!(
                    map.values().all(|v| v.as_f64().is_some_and(|x| x > 0.0)),
                    "{name} {key}"
                );
            }
        }
    }

    #[test]
    fn paper_dit_step_is_about_two_teraflops() {
        let cfg = ModelConfig::preset("paper").unwrap();
        let g = model_cost(&cfg).dit_step.flops / 1e9;
        assert!((1800.0..2000.0).contains(&g), "paper DiT step {g} GFLOP");
    }
}
