//! Prints the class frequencies of synthetic frames (the table in `docs/synthetic-data.md`):
//!
//! ```text
//! cargo test --release -p flowssc-scene --test synth_stats -- --ignored --nocapture
//! ```
//!
//! Counted over valid voxels (not `.invalid`), as the SSC evaluation masks them, for sequences
//! 0..8 of seed 0, frames 0, 10 and 20 of each.

use flowssc_scene::labels::{CLASS_NAMES, NUM_CLASSES};
use flowssc_scene::synth::{self, SynthConfig, World};

#[test]
#[ignore = "statistics report, about 30 frames"]
fn print_class_frequencies() {
    let mut valid = [0u64; NUM_CLASSES];
    let mut all = [0u64; NUM_CLASSES];
    let mut invalid = 0u64;
    let mut total = 0u64;
    let mut world = World::new();
    for seq in 0..8 {
        for frame in [0, 10, 20] {
            let f = synth::generate_in(&SynthConfig::new(0, seq), frame, &mut world);
            for (&c, &inv) in f.labels.as_slice().iter().zip(f.invalid.as_slice()) {
                all[c as usize] += 1;
                total += 1;
                if inv {
                    invalid += 1;
                } else {
                    valid[c as usize] += 1;
                }
            }
        }
    }
    let occupied_valid: u64 = valid[1..].iter().sum();
    let occupied_all: u64 = all[1..].iter().sum();
    println!(
        "frames: 24, voxels: {total}, invalid: {:.1} %",
        100.0 * invalid as f64 / total as f64
    );
    println!("| class | valid share of occupied | all voxels share of occupied |");
    println!("|---|---:|---:|");
    let mut order: Vec<usize> = (1..NUM_CLASSES).collect();
    order.sort_by_key(|&c| std::cmp::Reverse(valid[c]));
    for c in order {
        println!(
            "| {} | {:.2} % | {:.2} % |",
            CLASS_NAMES[c],
            100.0 * valid[c] as f64 / occupied_valid as f64,
            100.0 * all[c] as f64 / occupied_all as f64
        );
    }
    println!(
        "valid occupied voxels per frame: {:.0}; valid empty per frame: {:.0}",
        occupied_valid as f64 / 24.0,
        valid[0] as f64 / 24.0
    );
}
