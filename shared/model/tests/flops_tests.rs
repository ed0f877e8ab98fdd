//! Cost estimates: sanity checks against hand counts, and the per-preset table (printed with
//! `--nocapture`, copied into docs/model-spec.md section 8).

use flowssc_model::ModelConfig;
use flowssc_model::flops::model_cost;

#[test]
fn paper_dit_step_matches_the_hand_count() {
    let cfg = ModelConfig::preset("paper").unwrap();
    let (t, d) = (5184.0f64, 768.0f64);
    // Per block: qkv 6 t d^2, attention 4 t^2 d, proj 2 t d^2, MLP 16 t d^2.
    let per_block = 24.0 * t * d * d + 4.0 * t * t * d;
    let hand = 12.0 * per_block;
    let got = model_cost(&cfg).dit_step.flops;
    assert!(
        (got - hand).abs() / hand < 0.02,
        "got {got:e}, hand {hand:e}"
    );
}

#[test]
fn local_attention_is_cheaper_than_global() {
    let mut cfg = ModelConfig::preset("edge").unwrap();
    let local = model_cost(&cfg).vae_encoder.flops;
    cfg.vae.encoder.attention = flowssc_model::config::AttentionMode::Global;
    let global = model_cost(&cfg).vae_encoder.flops;
    assert!(local * 10.0 < global, "local {local:e} global {global:e}");
}

#[test]
fn cost_table_of_every_preset() {
    for name in flowssc_model::config::PRESETS {
        let cfg = ModelConfig::preset(name).unwrap();
        let cost = model_cost(&cfg);
        for (stage, c) in cost.stages() {
            assert!(
                c.params > 0 && c.flops > 0.0 && c.activation_bytes > 0,
                "{name} {stage}"
            );
            println!(
                "| {name} | {stage} | {:.3} M | {:.3} | {:.1} |",
                c.params as f64 / 1e6,
                c.flops / 1e9,
                c.activation_bytes as f64 / 1048576.0
            );
        }
        println!(
            "| {name} | frame (1 step) | | {:.3} | |",
            cost.frame_flops(1) / 1e9
        );
    }
}
