//! Fuzz target `mesh_file`: see `flexpath_cli::fuzzing::run`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flexpath_cli::fuzzing::run("mesh_file", data);
});
