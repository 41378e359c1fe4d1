//! A plan read through a window of layers (`StreamedPlan`, issue 25): runs exactly as the plan
//! in memory, never waits for a reader that falls behind (it stops along the path instead),
//! and stops along the path when its file is changed or truncated while it runs.
#![allow(clippy::unwrap_used, missing_docs)]

use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::Duration;

use flexpath_core::path::Path;
use flexpath_core::plan::{
    plan, GridSpec, NoProgress, Plan, PlanConfig, PlanSource, StreamOptions, StreamedPlan,
};
use flexpath_core::RobotModel;
use flexpath_rt::compensation::PaperCompensator;
use flexpath_rt::control::{StopMode, StopReason};
use flexpath_rt::executor::{Interpolation, Offset};
use flexpath_rt::{offsets, sim};

/// The paper circle stretched to 20 s at dt = 10 ms with 360 q7 samples: about 640 000
/// nodes, ten of the file's blocks of 65 536 nodes, most of them in a few seconds of the
/// path, so that a window of 1.5 s holds at most five.
fn long_plan() -> &'static (Plan, Vec<u8>) {
    static PLAN: OnceLock<(Plan, Vec<u8>)> = OnceLock::new();
    PLAN.get_or_init(|| {
        let model = RobotModel::panda();
        let path = Path::paper_circle(20.0, 0.01).unwrap();
        let cfg = PlanConfig {
            grid: GridSpec {
                dt_s: 0.01,
                param_samples: 360,
                ..GridSpec::default()
            },
            ..PlanConfig::default()
        };
        let p = plan(&model, &path, &cfg, &mut NoProgress).unwrap().0;
        let bytes = p.to_bytes();
        (p, bytes)
    })
}

/// The plan's file, written afresh for one test.
fn plan_file(name: &str) -> PathBuf {
    let f = std::env::temp_dir().join(format!("flexpath-stream-{}-{name}.fxp", std::process::id()));
    std::fs::write(&f, &long_plan().1).unwrap();
    f
}

fn window(wait: bool) -> StreamOptions {
    StreamOptions {
        read_ahead_s: 1.5,
        min_ahead_s: 1.0,
        read_delay: Duration::ZERO,
        wait_for_reader: wait,
    }
}

fn run<S: PlanSource + ?Sized>(plan: &S, seq: &[Offset]) -> sim::RunResult {
    let model = RobotModel::panda();
    let q0 = plan.node(plan.head().start).unwrap().q;
    let mut comp = PaperCompensator::new(model.limits(), q0);
    sim::simulate_with(
        plan,
        model.limits(),
        &mut comp,
        &mut sim::sequence(seq),
        Interpolation::Manifold {
            q7_time_constant_s: 0.05,
        },
    )
    .unwrap()
}

/// Every cycle's command and reference, bit for bit (not the compute time).
fn same_motion(a: &sim::RunResult, b: &sim::RunResult) {
    assert_eq!(a.log.len(), b.log.len());
    for (x, y) in a.log.iter().zip(&b.log) {
        assert_eq!(
            (x.q, x.q_ref, x.s_s, x.offset_index, x.offset_m.to_bits()),
            (y.q, y.q_ref, y.s_s, y.offset_index, y.offset_m.to_bits()),
            "at {} s",
            x.t_s
        );
    }
    assert_eq!(a.stop_reason, b.stop_reason);
}

#[test]
fn a_streamed_plan_runs_exactly_as_the_plan_in_memory() {
    let (whole, _) = long_plan();
    assert!(
        whole.nodes.len() > 8 * 65_536,
        "{} nodes",
        whole.nodes.len()
    );
    let file = plan_file("same");
    let streamed = StreamedPlan::open_with(&file, window(true)).unwrap();
    assert_eq!(streamed.node_count(), whole.nodes.len());
    assert_eq!(PlanSource::head(&streamed), &whole.head);
    for from in [0, 1, 500, 1500, whole.n() - 1] {
        assert_eq!(streamed.joint_speeds(from), whole.joint_speeds(from));
    }
    for seq in [
        offsets::zero(whole),
        offsets::random(whole, whole.d, 3),
        offsets::bang(whole),
    ] {
        let a = run(whole, &seq);
        let b = run(&streamed, &seq);
        assert!(a.finished, "{}", a.stop_reason);
        same_motion(&a, &b);
    }
    // The window moved along the path and was read again for each run: more blocks read than
    // the window holds, and the window is smaller than the plan.
    let blocks = whole.nodes.len().div_ceil(65_536);
    assert!(
        streamed.window_blocks() < blocks,
        "{} slots",
        streamed.window_blocks()
    );
    assert!(
        streamed.blocks_read() >= 2 * blocks as u64,
        "{} blocks read of {blocks}",
        streamed.blocks_read()
    );
    drop(streamed);
    std::fs::remove_file(file).unwrap();
}

#[test]
fn a_reader_that_falls_behind_stops_the_run_along_the_path_instead_of_waiting() {
    let (whole, _) = long_plan();
    let file = plan_file("slow");
    // After the first window, each block takes 10 s to read, and the run does not wait: it
    // reaches the end of the first window long before the next block is in.
    let slow = StreamOptions {
        read_delay: Duration::from_secs(10),
        ..window(false)
    };
    let streamed = StreamedPlan::open_with(&file, slow).unwrap();
    let r = run(&streamed, &offsets::random(whole, 1, 5));
    assert!(!r.finished);
    assert!(
        r.stop_reason.contains("window of layers"),
        "{}",
        r.stop_reason
    );
    assert_eq!(r.stop_mode, StopMode::Path);
    assert_eq!(r.violation_cycles, 0);
    // Up to the stop, the motion is the plan's.
    let at = r.stop_requested_s.unwrap();
    assert!(at < 10.0, "{at}");
    let full = run(whole, &offsets::random(whole, 1, 5));
    for (x, y) in r.log.iter().zip(&full.log).take_while(|(x, _)| x.t_s < at) {
        assert_eq!(x.q, y.q, "at {} s", x.t_s);
    }
    assert!(streamed.window_fault().is_none());
    drop(streamed);
    std::fs::remove_file(file).unwrap();
}

#[test]
fn a_plan_file_changed_or_truncated_while_it_runs_stops_the_run_along_the_path() {
    let (whole, bytes) = long_plan();
    for (name, what) in [("changed", "changed"), ("truncated", "read again")] {
        let file = plan_file(name);
        let streamed = StreamedPlan::open_with(&file, window(true)).unwrap();
        // After it was checked and opened: a byte late in the file (a node block far ahead
        // of the first window) changed, or the file cut there.
        let at = bytes.len() * 4 / 5;
        if name == "changed" {
            let mut b = bytes.clone();
            b[at] ^= 0x5a;
            std::fs::write(&file, &b).unwrap();
        } else {
            std::fs::OpenOptions::new()
                .write(true)
                .open(&file)
                .unwrap()
                .set_len(at as u64)
                .unwrap();
        }
        let r = run(&streamed, &offsets::zero(whole));
        assert!(!r.finished, "{name}");
        assert!(
            r.stop_reason.contains("window of layers"),
            "{}",
            r.stop_reason
        );
        assert_eq!(r.stop_mode, StopMode::Path);
        assert_eq!(r.violation_cycles, 0);
        let fault = streamed.window_fault().unwrap();
        assert!(fault.contains(what), "{name}: {fault}");
        // Up to the stop, the motion is the plan's.
        let full = run(whole, &offsets::zero(whole));
        let stop = r.stop_requested_s.unwrap();
        for (x, y) in r.log.iter().zip(&full.log) {
            if x.t_s >= stop {
                break;
            }
            assert_eq!(x.q, y.q, "{name} at {} s", x.t_s);
        }
        // And a second open refuses the file outright.
        drop(streamed);
        let e = StreamedPlan::open(&file).unwrap_err().to_string();
        assert!(e.contains("corrupt"), "{e}");
        std::fs::remove_file(file).unwrap();
    }
    let _ = StopReason::PlanWindow { at_s: 0.0 };
}
