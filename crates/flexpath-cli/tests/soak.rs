//! The ten-minute soak of `flexpath simulate --repeat`, in its own test binary: cargo runs
//! test binaries one after another, so its timing is not measured beside the other
//! end-to-end tests running in parallel on the same cores.
#![allow(clippy::unwrap_used, missing_docs)]

use std::path::PathBuf;
use std::process::{Command, Output};

fn flexpath(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flexpath"))
        .args(args)
        .output()
        .unwrap()
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("flexpath-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn a_ten_minute_soak_keeps_memory_timing_and_limits() {
    let dir = temp_dir("soak");
    let plan = dir.join("p.fxp");
    let out = flexpath(&[
        "plan",
        "--dt",
        "0.02",
        "--q7-samples",
        "240",
        "--out",
        plan.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    // 56 repetitions of the 10 s circle (10.95 s each with its ramps and settling): just over
    // ten simulated minutes at 1 kHz.
    let sim = dir.join("soak");
    let out = flexpath(&[
        "simulate",
        plan.to_str().unwrap(),
        "--offsets",
        "sine",
        "--repeat",
        "56",
        "--no-plots",
        "--out",
        sim.to_str().unwrap(),
    ]);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(said.contains("soak: 56 repetitions"), "{said}");
    let k: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sim.join("soak.json")).unwrap()).unwrap();
    let num = |key: &str| k[key].as_f64().unwrap_or_else(|| panic!("{key}: {k:#}"));
    assert!(num("simulated_s") >= 600.0, "{k:#}");
    assert_eq!(k["cycles_over_limit"], 0, "{k:#}");
    assert_eq!(
        (k["not_finished"].as_u64(), k["faults"].as_u64()),
        (Some(0), Some(0))
    );
    // Memory flat after the first minute (the goal: at most 1 MiB of growth over an hour).
    assert!(num("rss_growth_after_first_minute_mib") <= 1.0, "{k:#}");
    // The per-cycle p99 of the last minute against the first: the goal is 10 % (a benchmark,
    // BENCHMARKS.md); here, on a shared machine whose other jobs come and go, anything that
    // grows with the run would still show as a multiple.
    assert!(num("p99_ratio") < 2.0, "{k:#}");
    // The log as documented: soak.csv has a header and one row per repetition; sim.csv and
    // summary.json are one repetition's (as long as a single run's).
    let csv = std::fs::read_to_string(sim.join("soak.csv")).unwrap();
    assert_eq!(csv.lines().count(), 57);
    assert_eq!(csv.len() as f64, num("soak_csv_bytes"));
    let rows = std::fs::read_to_string(sim.join("sim.csv"))
        .unwrap()
        .lines()
        .count();
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sim.join("summary.json")).unwrap()).unwrap();
    assert_eq!(rows as u64, s["cycles"].as_u64().unwrap() + 1);
    assert!(s["cycles"].as_u64().unwrap() < 12_000);
    // Force following is not repeated (yet), and a zero count is refused.
    for (extra, words) in [
        (&["--offsets", "force", "--repeat", "2"][..], "not repeated"),
        (&["--repeat", "0"][..], "at least 1"),
    ] {
        let mut args = vec!["simulate", plan.to_str().unwrap(), "--no-plots", "--out"];
        args.push(sim.to_str().unwrap());
        args.extend_from_slice(extra);
        let out = flexpath(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(words),
            "{extra:?}: {err}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
