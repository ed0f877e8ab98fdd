//! libFuzzer glue for `flowssc_fuzzing`'s `calib` target.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flowssc_fuzzing::run("calib", data);
});
