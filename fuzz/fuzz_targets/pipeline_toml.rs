//! libFuzzer glue for `flowssc_fuzzing`'s `pipeline_toml` target.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flowssc_fuzzing::run("pipeline_toml", data);
});
