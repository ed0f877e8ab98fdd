//! libFuzzer glue for `flowssc_fuzzing`'s `camera_toml` target.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flowssc_fuzzing::run("camera_toml", data);
});
