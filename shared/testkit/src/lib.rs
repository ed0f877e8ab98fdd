//! TEST ONLY: what the test suite runs instead of, or around, the real stages. Never linked into
//! a release build: the `flowssc` binary takes it with its `test-kit` feature only (the README's
//! test command turns it on).
//!
//! * [`transform`]: a deterministic hash transform (`compute = "test-transform"`) and a test
//!   pattern source (`source.kind = "test-pattern"`) that prove transport, ordering and
//!   supervision across real processes without models; [`expected_output`] recomputes the chain.
//! * [`faults`]: hooks that hold a stage at a chosen point or slow it down, around any compute,
//!   read from the TOML file named by [`TEST_FAULTS_ENV`].

pub mod faults;
pub mod transform;

pub use faults::{Crash, FaultsError, TEST_FAULTS_ENV, TestFaults};
pub use transform::{
    HashTransform, TEST_MODEL_ID, TestPatternSource, expected_coarse, expected_output,
    transform_into,
};

use flowssc_stage::{PipelineConfig, StageError, StageExit, run_ingest, run_transform};
use flowssc_wire::{CoarseHop, ImageHop, LabelsHop, LatentHop, Stage};

/// Runs `stage` with the hash transform (or, for ingest, the test-pattern source), wrapped in
/// the faults `f`.
pub fn run_test_stage(
    config: &PipelineConfig,
    stage: Stage,
    f: &TestFaults,
) -> Result<StageExit, StageError> {
    use faults::{Faulty, FaultySource};
    let t = &config.transport;
    match stage {
        Stage::Ingest => run_ingest(
            config,
            FaultySource::new(
                f,
                TestPatternSource::new(config.source.frames, config.source.image_shape),
            ),
        ),
        Stage::Coarse => run_transform(
            config,
            stage,
            Faulty::new(
                f,
                stage,
                HashTransform::<ImageHop, CoarseHop>::new(stage, t.coarse.max_len),
            ),
        ),
        Stage::Refine => run_transform(
            config,
            stage,
            Faulty::new(
                f,
                stage,
                HashTransform::<CoarseHop, LatentHop>::new(stage, t.latent.max_len),
            ),
        ),
        Stage::Decode => run_transform(
            config,
            stage,
            Faulty::new(
                f,
                stage,
                HashTransform::<LatentHop, LabelsHop>::new(stage, t.labels.max_len),
            ),
        ),
    }
}
