//! libFuzzer glue for `flowssc_fuzzing`'s `run_files` target.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flowssc_fuzzing::run("run_files", data);
});
