//! Rewrites the seed corpus `fuzz/corpus/TARGET/` from `flowssc_fuzzing::seed_corpus`
//! (leaving the inputs a fuzzer added there alone).

use std::path::Path;

fn main() -> std::io::Result<()> {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus");
    for seed in flowssc_fuzzing::seed_corpus() {
        let dir = corpus.join(seed.target);
        std::fs::create_dir_all(&dir)?;
        let path = dir.join(format!("seed-{}", seed.name));
        std::fs::write(&path, &seed.bytes)?;
        println!("{} ({} bytes)", path.display(), seed.bytes.len());
    }
    Ok(())
}
