//! Fuzz target `udp_datagram`: see `flexpath_cli::fuzzing::run`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flexpath_cli::fuzzing::run("udp_datagram", data);
});
