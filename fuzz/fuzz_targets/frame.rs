//! libFuzzer glue for `flowssc_fuzzing`'s `frame` target.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flowssc_fuzzing::run("frame", data);
});
