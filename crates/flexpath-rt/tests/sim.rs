//! The real-time loop on a plan of the paper circle: every run finishes inside the limits.
#![allow(clippy::unwrap_used, missing_docs)]

use std::sync::OnceLock;

use flexpath_core::path::Path;
use flexpath_core::plan::{plan, GridSpec, NoProgress, Plan, PlanConfig};
use flexpath_core::RobotModel;
use flexpath_rt::compensation::{Compensator, PaperCompensator, RuckigCompensator};
use flexpath_rt::executor::{Executor, Offset};
use flexpath_rt::{offsets, sim};

/// The paper circle at dt = 10 ms with 360 q7 samples (d = 1), planned once per test binary.
fn circle_plan() -> &'static Plan {
    static PLAN: OnceLock<Plan> = OnceLock::new();
    PLAN.get_or_init(|| {
        let model = RobotModel::panda();
        let path = Path::paper_circle(10.0, 0.01).unwrap();
        let cfg = PlanConfig {
            grid: GridSpec::default(),
            ..PlanConfig::default()
        };
        plan(&model, &path, &cfg, &mut NoProgress).unwrap().0
    })
}

fn run(plan: &Plan, seq: &[Offset], which: &str) -> sim::RunResult {
    let model = RobotModel::panda();
    let q0 = plan.nodes[plan.start as usize].q;
    let mut comp: Box<dyn Compensator> = match which {
        "paper" => Box::new(PaperCompensator::new(model.limits(), q0)),
        _ => Box::new(RuckigCompensator::new(model.limits(), q0)),
    };
    sim::simulate(plan, model.limits(), comp.as_mut(), &mut sim::sequence(seq)).unwrap()
}

fn assert_clean(r: &sim::RunResult, what: &str) {
    assert!(r.fault.is_none(), "{what}: {:?}", r.fault);
    assert!(r.finished, "{what}: did not finish");
    assert_eq!(r.violation_cycles, 0, "{what}: cycles over a limit");
    let last = r.log.last().unwrap();
    assert!(
        last.qd.iter().all(|v| v.abs() < 1e-3),
        "{what}: not at rest at the end"
    );
}

#[test]
fn every_offset_kind_finishes_inside_the_limits_with_both_compensators() {
    let p = circle_plan();
    assert!(p.d >= 1);
    let mut cases: Vec<(String, Vec<Offset>)> = vec![
        ("zero".into(), offsets::zero(p)),
        ("sine".into(), offsets::sine(p, 0.01, 4.0)),
        ("bang".into(), offsets::bang(p)),
        ("zigzag".into(), offsets::zigzag(p)),
    ];
    for seed in 1..=4 {
        cases.push((format!("random seed {seed}"), offsets::random(p, p.d, seed)));
    }
    for which in ["paper", "ruckig"] {
        for (name, seq) in &cases {
            let r = run(p, seq, which);
            assert_clean(&r, &format!("{which}, {name}"));
            assert_eq!(
                r.clamps, 0,
                "{which}, {name}: generated offsets never need clamping"
            );
            // The path's end is reached: every sampling point was visited.
            assert_eq!(r.log.iter().map(|c| c.point).max(), Some(p.n() as u32));
        }
    }
}

#[test]
fn adversarial_steps_follow_exactly_plus_or_minus_d() {
    let p = circle_plan();
    let r = run(p, &offsets::bang(p), "paper");
    assert_clean(&r, "bang");
    // The executor followed the sequence: offset changes of exactly d at each new segment.
    let mut last = 0;
    let mut steps = 0;
    for c in r.log.iter().filter(|c| c.t_s <= p.path[p.n()].t_s) {
        if c.offset_index != last {
            assert_eq!((c.offset_index - last).abs(), p.d);
            last = c.offset_index;
            steps += 1;
        }
    }
    assert!(steps > p.n() / 2, "{steps}");
}

#[test]
fn jumps_nan_and_missing_offsets_are_clamped_or_held_and_counted() {
    let p = circle_plan();
    let n = p.n();
    let mut seq = vec![Offset::Index(0); n];
    seq[10] = Offset::Index(10); // a jump of 10 > d
    seq[20] = Offset::Metres(f64::NAN);
    seq[30] = Offset::Missing;
    seq[40] = Offset::Index(-99); // outside the range too
    seq[50] = Offset::Metres(1e300);
    for (i, s) in seq.iter_mut().enumerate().skip(60).take(5) {
        *s = Offset::Metres(-0.002 * (i as f64 - 59.0)); // in metres, within d per step
    }
    let r = run(p, &seq, "paper");
    assert_clean(&r, "bad offsets");
    assert_eq!(r.holds, 2, "NaN and missing are held");
    assert!(r.clamps >= 3, "jumps are clamped: {}", r.clamps);
    // Never followed: consecutive segment offsets differ by at most d.
    let mut prev = 0;
    let mut seen_seg = u32::MAX;
    for c in &r.log {
        if c.point != seen_seg {
            assert!(
                (c.offset_index - prev).abs() <= p.d,
                "jump followed at point {}",
                c.point
            );
            prev = c.offset_index;
            seen_seg = c.point;
        }
    }
    let flagged_clamps = r.log.iter().filter(|c| c.clamped).count() as u64;
    let flagged_holds = r.log.iter().filter(|c| c.held).count() as u64;
    assert_eq!((flagged_clamps, flagged_holds), (r.clamps, r.holds));
}

#[test]
fn the_reference_passes_through_the_plan_nodes_at_sampling_points() {
    let p = circle_plan();
    let mut exec = Executor::new(p).unwrap();
    let cps = (p.grid.dt_s / flexpath_rt::CYCLE_S).round() as usize;
    let mut node = p.start;
    for i in 0..p.n() {
        let mut last = None;
        for c in 0..cps {
            let t = exec.step(Offset::Index(0));
            assert_eq!(t.new_segment, c == 0);
            last = Some(t);
        }
        let t = last.unwrap();
        node = p.successor(node, 0).unwrap();
        assert_eq!(t.q_ref, p.nodes[node as usize].q, "point {}", i + 1);
    }
    let t = exec.step(Offset::Index(3));
    assert!(t.finished && t.qd_ref == [0.0; 7]);
}
