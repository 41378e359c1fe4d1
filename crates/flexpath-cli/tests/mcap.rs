//! `flexpath mcap` and `--mcap` end to end: the files read back with the `mcap` crate's reader
//! (python/tests/test_mcap.py reads them with readers nobody here wrote), and bad input.
#![allow(clippy::unwrap_used, missing_docs)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flexpath"))
        .args(args)
        .output()
        .unwrap()
}

fn flexpath(args: &[&str]) -> Output {
    let out = run(args);
    assert!(
        out.status.success(),
        "flexpath {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("flexpath-mcap-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Messages per topic, and each topic's schema name; the summary's message count must agree.
fn topics(file: &Path) -> BTreeMap<String, (usize, String)> {
    let bytes = std::fs::read(file).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let mut out: BTreeMap<String, (usize, String)> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "ros2msg");
        assert_eq!(m.channel.message_encoding, "cdr");
        // CDR little endian, XCDR1.
        assert_eq!(&m.data[..4], &[0, 1, 0, 0]);
        let e = out
            .entry(m.channel.topic.clone())
            .or_insert((0, schema.name.clone()));
        e.0 += 1;
    }
    let total: usize = out.values().map(|v| v.0).sum();
    assert_eq!(summary.stats.unwrap().message_count, total as u64);
    out
}

fn no_partial_files(dir: &Path) {
    for e in std::fs::read_dir(dir).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!name.ends_with(".partial"), "{name} left behind");
    }
}

#[test]
fn plans_and_runs_write_every_topic_and_bad_input_leaves_no_file() {
    let dir = temp_dir("all");
    let d = |f: &str| dir.join(f).to_str().unwrap().to_string();
    flexpath(&[
        "plan",
        "--dt",
        "0.02",
        "--samples",
        "240",
        "--out",
        &d("p.fxp"),
    ]);
    // A plan: the zero-offset policy at the sampling rate, once as a trajectory.
    let out = flexpath(&["mcap", &d("p.fxp")]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("p.mcap"));
    let t = topics(&dir.join("p.mcap"));
    assert_eq!(t["/flexpath/plan/joint_trajectory"].0, 1);
    assert_eq!(
        t["/flexpath/plan/joint_trajectory"].1,
        "trajectory_msgs/msg/JointTrajectory"
    );
    assert_eq!(t["/joint_states"].0, 501);
    assert_eq!(t["/tf"], (501, "tf2_msgs/msg/TFMessage".into()));
    assert_eq!(
        t["/flexpath/markers"].1,
        "visualization_msgs/msg/MarkerArray"
    );

    // A run: one message per cycle on the 1 kHz topics, the same from memory and from the CSV.
    flexpath(&[
        "simulate",
        &d("p.fxp"),
        "--offsets",
        "sine",
        "--out",
        &d("sim"),
        "--no-plots",
        "--mcap",
    ]);
    let rows = std::fs::read_to_string(dir.join("sim/sim.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    let a = topics(&dir.join("sim/run.mcap"));
    for topic in [
        "/joint_states",
        "/tf",
        "/flexpath/pose/commanded",
        "/flexpath/pose/expected",
        "/flexpath/offset",
    ] {
        assert_eq!(a[topic].0, rows, "{topic}");
    }
    assert!(
        !a.contains_key("/flexpath/force"),
        "no force without force following"
    );
    assert!(
        !a.contains_key("/joint_states/measured"),
        "a simulation measures nothing"
    );
    flexpath(&["mcap", &d("sim"), "--out", &d("again.mcap")]);
    assert_eq!(a, topics(&dir.join("again.mcap")));

    // Bad input: one clear error each, and no file.
    let fails = |args: &[&str], says: &str| {
        let out = run(args);
        assert!(!out.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{args:?}: {err}");
    };
    fails(
        &["mcap", &d("p.fxp"), "--out", &d("missing/dir/x.mcap")],
        "does not exist",
    );
    assert!(!dir.join("missing").exists());
    std::fs::create_dir_all(dir.join("empty")).unwrap();
    fails(&["mcap", &d("empty")], "has no sim.csv or run.csv");
    std::fs::write(dir.join("bad.fxp"), b"not a plan").unwrap();
    fails(&["mcap", &d("bad.fxp"), "--out", &d("bad.mcap")], "bad.fxp");
    assert!(!dir.join("bad.mcap").exists());
    // A log cut in the middle of a row: the error names the line; the old file stays whole.
    std::fs::create_dir_all(dir.join("cut")).unwrap();
    let csv = std::fs::read_to_string(dir.join("sim/sim.csv")).unwrap();
    std::fs::write(dir.join("cut/sim.csv"), &csv[..csv.len() / 2]).unwrap();
    std::fs::copy(dir.join("again.mcap"), dir.join("cut/run.mcap")).unwrap();
    fails(
        &["mcap", &d("cut"), "--plan", &d("p.fxp")],
        "cut/sim.csv: line",
    );
    assert_eq!(a, topics(&dir.join("cut/run.mcap")));
    no_partial_files(&dir);
    no_partial_files(&dir.join("cut"));
    // The run's summary names its plan; a plan file changed since is refused, not drawn.
    flexpath(&["plan", "--dt", "0.05", "--out", &d("p.fxp")]);
    fails(&["mcap", &d("sim")], "has changed since the run");
    fails(&["view", &d("sim")], "has changed since the run");
}
