//! The real-time loop on a plan of the paper circle: every run finishes inside the limits.
#![allow(clippy::unwrap_used, missing_docs)]

use std::sync::OnceLock;

use flexpath_core::path::Path;
use flexpath_core::plan::{plan, GridSpec, NoProgress, Plan, PlanConfig};
use flexpath_core::RobotModel;
use flexpath_rt::compensation::{
    Compensator, PaperCompensator, RuckigCompensator, TRACKING_HORIZON_S,
};
use flexpath_rt::executor::{Executor, Interpolation, Offset};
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
    run_with(plan, seq, which, Interpolation::Joint)
}

fn run_with(
    plan: &Plan,
    seq: &[Offset],
    which: &str,
    interpolation: Interpolation,
) -> sim::RunResult {
    let model = RobotModel::panda();
    let q0 = plan.nodes[plan.start as usize].q;
    let manifold = matches!(interpolation, Interpolation::Manifold { .. });
    let mut comp: Box<dyn Compensator> = match which {
        "paper" if manifold => {
            Box::new(PaperCompensator::new(model.limits(), q0).tracking(TRACKING_HORIZON_S))
        }
        "paper" => Box::new(PaperCompensator::new(model.limits(), q0)),
        _ => Box::new(RuckigCompensator::new(model.limits(), q0)),
    };
    sim::simulate_with(
        plan,
        model.limits(),
        comp.as_mut(),
        &mut sim::sequence(seq),
        interpolation,
    )
    .unwrap()
}

const MANIFOLD: Interpolation = Interpolation::Manifold {
    q7_time_constant_s: 0.05,
};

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
    for (which, interp) in [
        ("paper", Interpolation::Joint),
        ("ruckig", Interpolation::Joint),
        ("paper", MANIFOLD),
        ("ruckig", MANIFOLD),
    ] {
        for (name, seq) in &cases {
            let r = run_with(p, seq, which, interp);
            assert_clean(&r, &format!("{which}, {interp:?}, {name}"));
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

#[test]
fn manifold_reference_is_exact_in_cartesian_space_and_tracks_closely() {
    // The headline grid H (720 q7 samples).
    let model = RobotModel::panda();
    let path = Path::paper_circle(10.0, 0.01).unwrap();
    let cfg = PlanConfig {
        grid: GridSpec {
            q7_samples: 720,
            ..GridSpec::default()
        },
        ..PlanConfig::default()
    };
    let p = &plan(&model, &path, &cfg, &mut NoProgress).unwrap().0;
    let model = RobotModel::panda();
    let r = run_with(p, &offsets::zero(p), "paper", MANIFOLD);
    assert_clean(&r, "manifold zero");
    assert_eq!(r.manifold_fallbacks, 0);
    // Away from the start and end (the path begins and ends at full speed), the commanded
    // flange stays within 0.2 mm of the nominal path at zero offset.
    let t_end = p.path[p.n()].t_s;
    let mut worst = 0.0f64;
    for c in r.log.iter().filter(|c| c.t_s > 0.3 && c.t_s < t_end - 0.3) {
        let i = ((c.t_s / p.grid.dt_s).floor() as usize).min(p.n() - 1);
        let u = (c.t_s - p.path[i].t_s) / p.grid.dt_s;
        let expected = p.path[i]
            .base_from_target
            .translation
            .vector
            .lerp(&p.path[i + 1].base_from_target.translation.vector, u);
        let reference = flexpath_core::kinematics::fk(&model, &c.q_ref)
            .translation
            .vector;
        assert!(
            (reference - expected).norm() < 1e-9,
            "reference off the path at t = {}",
            c.t_s
        );
        let actual = flexpath_core::kinematics::fk(&model, &c.q)
            .translation
            .vector;
        worst = worst.max((actual - expected).norm());
    }
    assert!(worst < 2e-4, "steady tracking error {worst:.2e} m");

    // Breathing as a sensor reports it (+-10 mm at 0.25 Hz, in metres): within 0.2 mm of the
    // requested path after the start transient, the goal.
    let seq = offsets::sine(p, 0.01, 4.0);
    let r = run_with(p, &seq, "paper", MANIFOLD);
    assert_clean(&r, "manifold sine");
    let mut worst = 0.0f64;
    for c in r.log.iter().filter(|c| c.t_s > 0.3 && c.t_s < t_end - 0.3) {
        let i = ((c.t_s / p.grid.dt_s).floor() as usize).min(p.n() - 1);
        let u = (c.t_s - p.path[i].t_s) / p.grid.dt_s;
        let (a, b) = (&p.path[i], &p.path[i + 1]);
        let expected = a
            .base_from_target
            .translation
            .vector
            .lerp(&b.base_from_target.translation.vector, u)
            + a.normal.lerp(&b.normal, u).normalize() * c.offset_m;
        let actual = flexpath_core::kinematics::fk(&model, &c.q)
            .translation
            .vector;
        worst = worst.max((actual - expected).norm());
    }
    assert!(worst < 2e-4, "breathing tracking error {worst:.2e} m");
}

#[test]
fn the_baseline_stops_where_the_plan_does_not() {
    use flexpath_rt::baseline::{run_baseline, BaselineConfig, LimitKind};
    let p = circle_plan();
    let model = RobotModel::panda();
    // At full speed from rest, the follower breaks a limit in its first cycle.
    let r = run_baseline(&model, p, &offsets::zero(p), &BaselineConfig::default());
    let stop = r.stop.expect("the baseline must stop at full speed");
    assert!(
        stop.t_s < 0.01
            && matches!(
                stop.limit,
                LimitKind::Acceleration | LimitKind::Jerk | LimitKind::Velocity
            )
    );
    // Entered smoothly, it follows the nominal path at zero offset...
    let smooth = BaselineConfig {
        ramp_s: 0.5,
        ..BaselineConfig::default()
    };
    assert!(run_baseline(&model, p, &offsets::zero(p), &smooth)
        .stop
        .is_none());
    // ...but not offsets that step by d between the range ends, which the plan follows
    // within every limit.
    let seq = offsets::bang(p);
    let b = run_baseline(&model, p, &seq, &smooth);
    let stop = b
        .stop
        .expect("the baseline must stop under stepping offsets");
    assert!(stop.path_fraction < 1.0);
    assert_clean(
        &run_with(p, &seq, "paper", MANIFOLD),
        "plan under the same offsets",
    );
}
