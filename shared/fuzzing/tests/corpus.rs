//! The fuzz targets on stable: every committed input (`fuzz/corpus/`, and `fuzz/regressions/`
//! where a fuzzer found a crash) replays without a panic, every target has its libFuzzer glue
//! and seeds, and a fixed set of byte mutations of each seed runs clean too, so the normal
//! test command keeps checking what fuzzing covered.

use std::path::{Path, PathBuf};

use flowssc_fuzzing::{TARGETS, run, seed_corpus};
use flowssc_scene::synth::rng::Rng;

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz")
}

fn inputs(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .map(|e| e.expect("a directory entry").path())
        .collect();
    files.sort();
    files
}

#[test]
fn every_target_has_its_glue_and_seeds() {
    for target in TARGETS {
        let glue = fuzz_dir().join(format!("fuzz_targets/{}.rs", target.name));
        let text =
            std::fs::read_to_string(&glue).unwrap_or_else(|e| panic!("{}: {e}", glue.display()));
        assert!(
            text.contains(&format!("run(\"{}\"", target.name)),
            "{} must call its own target",
            glue.display()
        );
        let manifest = std::fs::read_to_string(fuzz_dir().join("Cargo.toml")).unwrap();
        assert!(
            manifest.contains(&format!("path = \"fuzz_targets/{}.rs\"", target.name)),
            "fuzz/Cargo.toml declares no bin for `{}`",
            target.name
        );
        assert!(
            !inputs(&fuzz_dir().join("corpus").join(target.name)).is_empty(),
            "no seed corpus for `{}`",
            target.name
        );
    }
}

#[test]
fn the_committed_seeds_are_the_generated_ones() {
    for seed in seed_corpus() {
        let path = fuzz_dir().join(format!("corpus/{}/seed-{}", seed.target, seed.name));
        let committed = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(
            committed == seed.bytes,
            "{} is stale: cargo run -p flowssc-fuzzing --example make_seeds",
            path.display()
        );
    }
}

#[test]
fn every_seed_is_accepted_by_its_parser() {
    for seed in seed_corpus() {
        assert!(
            run(seed.target, &seed.bytes),
            "seed {} is refused by `{}`: the fuzzer would start from noise",
            seed.name,
            seed.target
        );
    }
}

#[test]
fn every_committed_input_replays_clean() {
    for target in TARGETS {
        for kind in ["corpus", "regressions"] {
            for path in inputs(&fuzz_dir().join(kind).join(target.name)) {
                let bytes = std::fs::read(&path).unwrap();
                let outcome = std::panic::catch_unwind(|| run(target.name, &bytes));
                assert!(
                    outcome.is_ok(),
                    "{} crashes `{}`",
                    path.display(),
                    target.name
                );
            }
        }
    }
}

/// `seed` with one of: a flipped bit, a byte set to an edge value, a truncation, a duplicated
/// span (drawn from the project's seeded generator, so every run makes the same mutations).
fn mutate(rng: &mut Rng, seed: &[u8]) -> Vec<u8> {
    let mut out = seed.to_vec();
    if out.is_empty() {
        return out;
    }
    let at = rng.below(out.len());
    match rng.below(4) {
        0 => out[at] ^= 1 << rng.below(8),
        1 => out[at] = [0x00, 0xff, 0x7f, 0x80, b'9', b'-'][rng.below(6)],
        2 => out.truncate(at),
        _ => {
            let end = (at + 1 + rng.below(16)).min(out.len());
            let span = out[at..end].to_vec();
            out.splice(at..at, span);
        }
    }
    out
}

#[test]
fn mutated_seeds_run_clean() {
    let mut rng = Rng::keyed(&[0x9e37_79b9_7f4a_7c15]);
    for seed in seed_corpus() {
        for _ in 0..300 {
            let input = mutate(&mut rng, &seed.bytes);
            let outcome = std::panic::catch_unwind(|| run(seed.target, &input));
            assert!(
                outcome.is_ok(),
                "`{}` crashes on a mutation of seed {}: {input:?}",
                seed.target,
                seed.name
            );
        }
    }
}
