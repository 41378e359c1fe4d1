//! Fuzz target `fk_request`: see `flexpath_cli::fuzzing::run`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flexpath_cli::fuzzing::run("fk_request", data);
});
