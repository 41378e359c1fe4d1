//! Fuzz target `offsets_csv`: see `flexpath_cli::fuzzing::run`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flexpath_cli::fuzzing::run("offsets_csv", data);
});
