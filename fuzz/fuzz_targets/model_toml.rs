//! libFuzzer glue for `flowssc_fuzzing`'s `model_toml` target.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flowssc_fuzzing::run("model_toml", data);
});
