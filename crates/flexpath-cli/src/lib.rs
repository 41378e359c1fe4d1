//! The library half of the `flexpath` command-line tool: what the binary shares with the
//! fuzz targets (`fuzz/`) and the corpus replay test, namely the JSON-lines protocol of
//! `flexpath fk` and `flexpath ik`; and every parser of outside input by name (`fuzzing`).

pub mod fuzzing;
pub mod protocol;
