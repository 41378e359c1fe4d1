//! The fuzz corpus replayed on stable (`fuzz/corpus/TARGET/*`, every target of
//! `flexpath_cli::fuzzing::TARGETS`): every input must come back as a value or an error,
//! never a panic; the seeds (`seed-*`, real files) must be accepted. CI keeps what the fuzzers
//! found (the crashers they found are in the corpus too, fixed).

use std::path::PathBuf;

use flexpath_cli::fuzzing::{run, TARGETS};

fn corpus() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus")
}

#[test]
fn every_corpus_input_returns_and_every_seed_is_accepted() {
    let mut total = 0;
    for target in TARGETS {
        let dir = corpus().join(target);
        let mut entries: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        let seeds = entries
            .iter()
            .filter(|p| {
                p.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with("seed-")
            })
            .count();
        assert!(seeds > 0, "{target}: no seed");
        for path in &entries {
            let data = std::fs::read(path).unwrap();
            let accepted = run(target, &data);
            let name = path.file_name().unwrap().to_string_lossy();
            if name.starts_with("seed-") {
                assert!(accepted, "{target}: the seed {name} is refused");
            }
            total += 1;
        }
    }
    println!("replayed {total} corpus inputs");
    assert!(!run("no such target", b""));
}

#[test]
fn broken_inputs_are_refused_not_panics() {
    // A few by hand, beside what the fuzzers keep: empty, truncated and binary inputs.
    for target in TARGETS {
        for data in [
            &b""[..],
            b"\xff\xfe\x00",
            b"FLEXPLAN\x02\x00\x00\x00\xff\xff\xff\xff",
            b"{\"q\":[1e400]}",
        ] {
            // An empty scene file is a scene without objects.
            if *target == "scene" && data.is_empty() {
                assert!(run(target, data));
                continue;
            }
            assert!(!run(target, data), "{target} accepted {data:?}");
        }
    }
}
