//! The control loop's stops (Ctrl-C, lost offsets, robot faults) and the UDP receiver.
#![allow(clippy::unwrap_used, missing_docs)]

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use flexpath_core::kinematics::fk;
use flexpath_core::path::Path;
use flexpath_core::path::PathSegment;
use flexpath_core::plan::{plan, NoProgress, Plan, PlanConfig};
use flexpath_core::robot::JointLimits;
use flexpath_core::{Joints, RobotModel};
use flexpath_rt::compensation::{
    Compensator, PaperCompensator, RuckigCompensator, TRACKING_HORIZON_S,
};
use flexpath_rt::control::{
    self, FollowingRobot, OffsetSource, RobotIo, RobotState, RunOptions, RunOutcome, StopMode,
    StopReason,
};
use flexpath_rt::executor::{Executor, Interpolation, Offset};
use flexpath_rt::setup::working_limits;
use flexpath_rt::udp::{unix_now_ns, Datagram, Key, UdpOffsets, UdpStats, SEALED_LEN};

fn circle_plan() -> &'static Plan {
    static PLAN: OnceLock<Plan> = OnceLock::new();
    PLAN.get_or_init(|| {
        let model = RobotModel::panda();
        let path = Path::paper_circle(6.0, 0.01).unwrap();
        plan(&model, &path, &PlanConfig::default(), &mut NoProgress)
            .unwrap()
            .0
    })
}

fn compensator(which: &str, q0: Joints) -> Box<dyn Compensator> {
    let l = *RobotModel::panda().limits();
    match which {
        "paper" => Box::new(PaperCompensator::new(&l, q0).tracking(TRACKING_HORIZON_S)),
        _ => Box::new(RuckigCompensator::new(&l, q0)),
    }
}

const MANIFOLD: Interpolation = Interpolation::Manifold {
    q7_time_constant_s: 0.15,
};

/// The largest distance of the commanded flange from the offset path at the logged path
/// time and offset, over the cycles from `from_s` on, m.
fn max_distance_from_path(out: &RunOutcome, from_s: f64) -> f64 {
    let p = circle_plan();
    let model = RobotModel::panda();
    out.log
        .iter()
        .filter(|c| c.t_s >= from_s)
        .map(|c| {
            let x = (c.s_s / p.grid.dt_s).clamp(0.0, p.n() as f64);
            let i = (x.floor() as usize).min(p.n() - 1);
            let (pos, nrm) = PathSegment::new(&p.path, i).position_normal(x - i as f64);
            let expected = pos + nrm * c.offset_m;
            (fk(&model, &c.q).translation.vector - expected).norm()
        })
        .fold(0.0, f64::max)
}

fn run_on<R: RobotIo>(
    robot: &mut R,
    which: &str,
    offsets: &mut dyn OffsetSource,
    stop: &AtomicBool,
) -> RunOutcome {
    let p = circle_plan();
    let mut exec = Executor::with_interpolation(p, MANIFOLD).unwrap();
    let mut comp = compensator(which, exec.start_q());
    control::run(
        &mut exec,
        RobotModel::panda().limits(),
        comp.as_mut(),
        robot,
        offsets,
        stop,
        &RunOptions::default(),
    )
}

/// The run ended at rest: the last commands do not move and the stream kept its limits.
fn assert_clean_stop(out: &RunOutcome) {
    for (i, c) in out.log.iter().enumerate().filter(|(_, c)| c.violation) {
        eprintln!(
            "violation at cycle {i}: qd {:?} qdd {:?} qddd {:?}",
            c.qd, c.qdd, c.qddd
        );
    }
    assert_eq!(out.violation_cycles, 0, "{}", out.stop);
    let last = out.log.last().unwrap();
    assert!(
        last.qd.iter().all(|v| v.abs() < 1e-6) && last.qdd.iter().all(|v| v.abs() < 1e-3),
        "not at rest: qd {:?} qdd {:?}",
        last.qd,
        last.qdd
    );
}

#[test]
fn ctrl_c_mid_run_comes_to_rest_along_the_path_within_limits() {
    for which in ["paper", "ruckig"] {
        for stepping in [false, true] {
            let stop = AtomicBool::new(false);
            // Breathing-like offsets in metres, or offsets stepping by d every sampling point
            // (then the arm is moving fast and off the path when stopped).
            let d = circle_plan().d;
            let offsets = |point: u32, cycle: u64| {
                if cycle == 2500 {
                    stop.store(true, Ordering::Relaxed);
                }
                if stepping {
                    Offset::Index(if (point / 4) % 2 == 0 { d } else { -d })
                } else {
                    Offset::Metres(0.008 * (f64::from(point) * 0.01 * 1.5).sin())
                }
            };
            let mut robot =
                FollowingRobot::new(circle_plan().nodes[circle_plan().start as usize].q);
            let stop_ref = &stop;
            let out = {
                let mut src = |p: u32, c: u64| offsets(p, c);
                run_on(&mut robot, which, &mut src, stop_ref)
            };
            assert_eq!(out.stop, StopReason::Interrupted, "{which}");
            assert_eq!(out.stop_mode, StopMode::Path, "{which}");
            assert_clean_stop(&out);
            let t_stop = out.braking_from_s.unwrap();
            let t_end = out.log.last().unwrap().t_s;
            assert!((t_stop - 2.5).abs() < 0.01, "{t_stop}");
            assert!(
                t_end - t_stop < 1.5,
                "{which}: the stop took {} s",
                t_end - t_stop
            );
            // Short of the end: the path time stopped.
            let last = out.log.last().unwrap();
            assert!(
                last.rate == 0.0 && last.s_s < 5.0,
                "{} {}",
                last.rate,
                last.s_s
            );
            // The motion was under way when the stop came.
            let at_stop = &out.log[2499];
            assert!(
                at_stop.qd.iter().any(|v| v.abs() > 0.05),
                "{:?}",
                at_stop.qd
            );
            if !stepping {
                // On the offset path, stop included (the goal while stopping: 5e-4 m).
                let dist = max_distance_from_path(&out, 0.0);
                assert!(dist < 1e-6, "{which}: {dist:.2e} m from the path");
            }
        }
    }
}

#[test]
fn a_stop_requested_by_time_ends_on_the_path_and_a_stop_near_the_end_lets_the_end_ramp_finish() {
    let p = circle_plan();
    for which in ["paper", "ruckig"] {
        for (at, short) in [(1.0, true), (3.0, true), (6.5, false)] {
            let mut exec = Executor::with_interpolation(p, MANIFOLD).unwrap();
            let mut comp = compensator(which, exec.start_q());
            let mut robot = FollowingRobot::new(exec.start_q());
            let never = AtomicBool::new(false);
            let out = control::run(
                &mut exec,
                RobotModel::panda().limits(),
                comp.as_mut(),
                &mut robot,
                &mut |_, _| Offset::Index(0),
                &never,
                &RunOptions {
                    stop_at_s: Some(at),
                    ..RunOptions::default()
                },
            );
            assert_clean_stop(&out);
            assert_eq!(out.stop_mode, StopMode::Path, "{which} {at}");
            let last = out.log.last().unwrap();
            assert_eq!(last.s_s < p.path[p.n()].t_s - 1e-9, short, "{which} {at}");
            let dist = max_distance_from_path(&out, 0.0);
            assert!(dist < 1e-6, "{which} {at}: {dist:.2e} m");
        }
    }
}

/// A live source that stops sending after `silent_after` cycles.
struct Dying {
    silent_after: u64,
}

impl OffsetSource for Dying {
    fn poll(&mut self, _point: u32, cycle: u64) -> Offset {
        if cycle < self.silent_after {
            Offset::Metres(0.002)
        } else {
            Offset::Missing
        }
    }
    fn silent_cycles(&self, cycle: u64) -> Option<u64> {
        Some(cycle.saturating_sub(self.silent_after))
    }
}

#[test]
fn lost_offsets_stop_the_motion_cleanly() {
    for which in ["paper", "ruckig"] {
        let mut robot = FollowingRobot::new(circle_plan().nodes[circle_plan().start as usize].q);
        let never = AtomicBool::new(false);
        let out = run_on(&mut robot, which, &mut Dying { silent_after: 3000 }, &never);
        match out.stop {
            StopReason::OffsetsLost { silent_s } => {
                assert!((silent_s - 0.101).abs() < 0.002, "{silent_s}")
            }
            ref other => panic!("{which}: {other}"),
        }
        assert_clean_stop(&out);
        assert!(out.log.len() < 3200 + 1000, "{}", out.log.len());
    }
}

/// A robot that faults after some cycles, and one that loses packets.
struct Faulty {
    inner: FollowingRobot,
    cycles: u32,
}

impl RobotIo for Faulty {
    type Error = String;
    fn read(&mut self) -> Result<RobotState, String> {
        self.cycles += 1;
        if self.cycles == 1500 {
            return Err("joint_velocity_violation".into());
        }
        let mut s = self.inner.read().unwrap();
        if self.cycles % 50 == 0 {
            s.period_cycles = 3;
        }
        Ok(s)
    }
    fn write(&mut self, q: &Joints, finished: bool) -> Result<(), String> {
        self.inner.write(q, finished).unwrap();
        Ok(())
    }
}

#[test]
fn robot_faults_end_the_run_and_lost_packets_advance_time() {
    let q0 = circle_plan().nodes[circle_plan().start as usize].q;
    let mut robot = Faulty {
        inner: FollowingRobot::new(q0),
        cycles: 0,
    };
    let never = AtomicBool::new(false);
    let out = run_on(
        &mut robot,
        "paper",
        &mut |_p: u32, _c: u64| Offset::Index(0),
        &never,
    );
    assert_eq!(
        out.stop,
        StopReason::Robot("joint_velocity_violation".into())
    );
    // 1499 reads: the first five answered with the robot's own position (not path cycles),
    // the rest one cycle each, every 50th worth three.
    assert_eq!(out.log.len(), 1494 + 2 * 29);
    assert_eq!(out.violation_cycles, 0);
}

#[test]
fn udp_receiver_drops_bad_datagrams_and_never_blocks() {
    let mut rx = UdpOffsets::bind(
        "127.0.0.1:0".parse().unwrap(),
        Some(Duration::from_millis(500)),
    )
    .unwrap();
    let addr = rx.local_addr().unwrap();
    // Nothing sent yet: returns at once with nothing.
    let t = Instant::now();
    for c in 0..1000 {
        assert_eq!(rx.poll(0, c), Offset::Missing);
    }
    assert!(
        t.elapsed() < Duration::from_secs(1),
        "polling an empty socket waited"
    );
    assert_eq!(rx.silent_cycles(1000), Some(1000));

    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let now = unix_now_ns();
    let dg = |seq: u64, t: u64, y: f64| {
        Datagram {
            seq,
            sent_unix_ns: t,
            offset: Offset::Metres(y),
        }
        .encode()
    };
    tx.send_to(&dg(5, now, 0.003), addr).unwrap(); // accepted
    tx.send_to(&dg(4, now, 0.009), addr).unwrap(); // out of order
    tx.send_to(&dg(5, now, 0.009), addr).unwrap(); // duplicate
    tx.send_to(&dg(6, now - 2_000_000_000, 0.009), addr)
        .unwrap(); // stale (2 s old)
    tx.send_to(&dg(7, now, f64::NAN), addr).unwrap(); // non-finite
    tx.send_to(&dg(8, now, f64::INFINITY), addr).unwrap(); // non-finite
    tx.send_to(b"FPO1 too short", addr).unwrap(); // malformed
    tx.send_to(&[0u8; 100], addr).unwrap(); // malformed (too long)
    let mut bad_magic = dg(9, now, 0.009);
    bad_magic[0] = b'X';
    tx.send_to(&bad_magic, addr).unwrap(); // malformed
    tx.send_to(&dg(10, 0, -0.004), addr).unwrap(); // accepted (no time stamp)
    tx.send_to(
        &Datagram {
            seq: 11,
            sent_unix_ns: now,
            offset: Offset::Index(-3),
        }
        .encode(),
        addr,
    )
    .unwrap(); // accepted
    tx.send_to(&dg(3, now, 0.009), addr).unwrap(); // out of order
    std::thread::sleep(Duration::from_millis(20));
    let got = rx.poll(0, 2000);
    let st = rx.stats();
    assert_eq!(st.received, 12, "{st:?}");
    assert_eq!(st.accepted, 3, "{st:?}");
    assert_eq!(st.out_of_order, 3, "{st:?}");
    assert_eq!(st.stale, 1, "{st:?}");
    assert_eq!(st.non_finite, 2, "{st:?}");
    assert_eq!(st.malformed, 3, "{st:?}");
    assert_eq!(got, Offset::Index(-3), "the newest accepted offset");
    assert_eq!(rx.silent_cycles(2010), Some(10));
    // Nothing new: the newest stays, the silence grows.
    assert_eq!(rx.poll(0, 2100), Offset::Index(-3));
    assert_eq!(rx.silent_cycles(2100), Some(100));
}

#[test]
fn the_stream_continues_from_the_robots_commanded_position() {
    // A robot that held still between motions with its q_d 0.1 mrad away from the plan's
    // start: a stream starting at the plan's start would step 0.1 rad/s in its first cycle.
    let mut q0 = circle_plan().nodes[circle_plan().start as usize].q;
    q0[0] += 1e-4;
    let mut robot = FollowingRobot::new(q0);
    let never = AtomicBool::new(false);
    let out = run_on(
        &mut robot,
        "paper",
        &mut |_p: u32, _c: u64| Offset::Index(0),
        &never,
    );
    assert_eq!(out.stop, StopReason::Finished);
    assert_eq!(out.violation_cycles, 0);
    // The first command is one jerk-limited cycle from the robot's position (j dt^3 = 7.5e-6).
    assert!((out.log[0].q[0] - q0[0]).abs() < 1e-5);
}

#[test]
fn live_offsets_are_read_at_the_moment_they_are_used() {
    let mut rx = UdpOffsets::bind("127.0.0.1:0".parse().unwrap(), None).unwrap();
    let addr = rx.local_addr().unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let now = unix_now_ns();
    // A sensor moving at 0.2 m/s, sampled 5 ms apart, the newest sample 5 ms old.
    for (seq, (age_ms, y)) in [(10u64, 0.000), (5, 0.001)].into_iter().enumerate() {
        let d = Datagram {
            seq: seq as u64 + 1,
            sent_unix_ns: now - age_ms * 1_000_000,
            offset: Offset::Metres(y),
        };
        tx.send_to(&d.encode(), addr).unwrap();
    }
    let deadline = Instant::now() + Duration::from_secs(2);
    while rx.stats().accepted < 2 && Instant::now() < deadline {
        rx.drain(0);
    }
    // Moved on by at most one sending interval: 2 mm, not the newest 1 mm.
    match rx.current() {
        Offset::Metres(y) => assert!((y - 0.002).abs() < 1e-9, "{y}"),
        other => panic!("{other:?}"),
    }
    // Held as it is on request.
    let rx = rx.hold_newest();
    assert_eq!(rx.current(), Offset::Metres(0.001));
}

/// A compensator that faults after some cycles (standing in for a Ruckig error).
struct FaultsAfter {
    inner: PaperCompensator,
    cycles: u64,
    at: u64,
}

impl Compensator for FaultsAfter {
    fn update(
        &mut self,
        tick: &flexpath_rt::executor::Tick,
    ) -> Result<flexpath_rt::compensation::Command, flexpath_rt::Error> {
        self.cycles += 1;
        if self.cycles >= self.at {
            return Err(flexpath_rt::Error::Ruckig {
                code: -100,
                cycle: self.cycles,
            });
        }
        self.inner.update(tick)
    }
    fn current(&self) -> &flexpath_rt::compensation::Command {
        self.inner.current()
    }
    fn name(&self) -> &'static str {
        "faulty"
    }
    fn limits(&self) -> &flexpath_core::robot::JointLimits {
        self.inner.limits()
    }
    fn reset_at_rest(&mut self, q: Joints) {
        self.inner.reset_at_rest(q);
    }
}

#[test]
fn a_compensator_fault_hands_over_and_stops_along_the_path() {
    let p = circle_plan();
    let mut exec = Executor::with_interpolation(p, MANIFOLD).unwrap();
    let l = *RobotModel::panda().limits();
    let mut comp = FaultsAfter {
        inner: PaperCompensator::new(&l, exec.start_q()).tracking(TRACKING_HORIZON_S),
        cycles: 0,
        at: 2000,
    };
    let mut robot = FollowingRobot::new(exec.start_q());
    let never = AtomicBool::new(false);
    let out = control::run(
        &mut exec,
        &l,
        &mut comp,
        &mut robot,
        &mut |point: u32, _| Offset::Metres(0.006 * (f64::from(point) * 0.015).sin()),
        &never,
        &RunOptions::default(),
    );
    assert!(
        matches!(out.stop, StopReason::Compensator(_)),
        "{}",
        out.stop
    );
    assert_eq!(out.stop_mode, StopMode::Path);
    assert_clean_stop(&out);
    let t_stop = out.braking_from_s.unwrap();
    assert!((t_stop - 2.0).abs() < 0.01, "{t_stop}");
    assert!(out.log.last().unwrap().t_s - t_stop < 1.5);
    let dist = max_distance_from_path(&out, 0.0);
    assert!(dist < 1e-6, "{dist:.2e} m from the path");
}

/// The largest ratio of the commanded acceleration and jerk to `limits` over the cycles from
/// `from_s` on.
fn max_accel_jerk_ratio(out: &RunOutcome, limits: &JointLimits, from_s: f64) -> (f64, f64) {
    out.log
        .iter()
        .filter(|c| c.t_s >= from_s)
        .fold((0.0f64, 0.0f64), |(a, j), c| {
            (0..7).fold((a, j), |(a, j), k| {
                (
                    a.max(c.qdd[k].abs() / limits.qdd_max_rad_s2[k]),
                    j.max(c.qddd[k].abs() / limits.qddd_max_rad_s3[k]),
                )
            })
        })
}

#[test]
fn the_fallback_and_the_brake_keep_the_compensators_working_limits() {
    let p = circle_plan();
    let l = *RobotModel::panda().limits();
    let half = working_limits(&l, 0.5).unwrap();
    assert_eq!(half.qd_max_rad_s, l.qd_max_rad_s);
    assert!((half.qdd_max_rad_s2[0] - 0.5 * l.qdd_max_rad_s2[0]).abs() < 1e-12);
    assert!(working_limits(&l, 0.0).is_err() && working_limits(&l, f64::NAN).is_err());
    let never = AtomicBool::new(false);
    let offsets = |point: u32, _| Offset::Metres(0.006 * (f64::from(point) * 0.015).sin());

    let run_at_half = |comp: &mut dyn Compensator, options: &RunOptions| {
        let mut exec = Executor::with_interpolation(p, MANIFOLD).unwrap();
        let mut robot = FollowingRobot::new(exec.start_q());
        control::run(
            &mut exec,
            &l,
            comp,
            &mut robot,
            &mut { offsets },
            &never,
            options,
        )
    };
    let q0 = Executor::with_interpolation(p, MANIFOLD).unwrap().start_q();

    // A compensator at half the limits faults after 2 s: its fallback takes over, at half.
    let mut comp = FaultsAfter {
        inner: PaperCompensator::new(&half, q0).tracking(TRACKING_HORIZON_S),
        cycles: 0,
        at: 2000,
    };
    let out = run_at_half(&mut comp, &RunOptions::default());
    assert!(
        matches!(out.stop, StopReason::Compensator(_)),
        "{}",
        out.stop
    );
    assert_clean_stop(&out);
    let (a, j) = max_accel_jerk_ratio(&out, &half, 0.0);
    assert!(
        a <= 1.0 + 1e-9 && j <= 1.0 + 1e-9,
        "{a} {j} of the working limits"
    );

    // A stop that cannot settle along the path brakes every joint: as hard as half the
    // limits allow, and no harder.
    let mut comp = PaperCompensator::new(&half, q0).tracking(TRACKING_HORIZON_S);
    let out = run_at_half(
        &mut comp,
        &RunOptions {
            stop_at_s: Some(3.0),
            max_settle_s: 0.0,
            ..RunOptions::default()
        },
    );
    assert_eq!(out.stop_mode, StopMode::Joints, "{}", out.stop);
    assert_clean_stop(&out);
    let (a, j) = max_accel_jerk_ratio(&out, &half, 3.0);
    assert!(
        a <= 1.0 + 1e-9 && j <= 1.0 + 1e-9,
        "{a} {j} of the working limits"
    );
    assert!(j > 0.99, "the brake used {j} of the working jerk limit");
}

/// The Panda's clearance guard against a ball on the circle (radius 0.1 m about (0.6, 0) at
/// z = 0.1, flange pointing down) half way round, which the plan was made without.
fn ball_on_the_circle() -> (
    RobotModel,
    std::sync::Arc<flexpath_core::collision::Checker>,
) {
    use flexpath_core::collision::scene::Scene;
    use flexpath_core::collision::{Checker, CollisionOptions};
    let scene = Scene::parse(
        "[[object]]\nname = \"ball\"\nshape = \"sphere\"\ncenter = [0.7, 0.0, 0.1]\nradius = 0.02\n",
        "test",
    )
    .unwrap();
    let model = RobotModel::panda();
    let guard = std::sync::Arc::new(
        Checker::new(&model, Some(&scene), CollisionOptions::default()).unwrap(),
    );
    (model, guard)
}

#[test]
fn the_clearance_guard_stops_along_the_path_before_an_object_that_the_plan_did_not_know() {
    let (model, guard) = ball_on_the_circle();
    let p = circle_plan();
    let mut exec = Executor::with_interpolation(p, MANIFOLD).unwrap();
    let mut comp = compensator("paper", exec.start_q());
    let mut robot = FollowingRobot::new(exec.start_q());
    let stop = AtomicBool::new(false);
    let out = control::run(
        &mut exec,
        model.limits(),
        comp.as_mut(),
        &mut robot,
        &mut |_: u32, _: u64| Offset::Metres(0.0),
        &stop,
        &RunOptions {
            guard: Some(guard.clone()),
            ..RunOptions::default()
        },
    );
    let StopReason::Clearance { at_s, margin_m, .. } = out.stop else {
        panic!("{}", out.stop)
    };
    assert!(
        margin_m < 0.0 && at_s > 0.5 && at_s < 3.5,
        "{at_s} {margin_m}"
    );
    assert_eq!(out.stop_mode, StopMode::Path);
    assert_clean_stop(&out);
    assert!(max_distance_from_path(&out, 0.0) < 1e-6);
    // It stopped in time: every command before the request kept the clearance, and the
    // closest approach while stopping stays well away from touching.
    let before: Vec<Joints> = out
        .log
        .iter()
        .filter(|c| c.t_s < at_s)
        .map(|c| c.q)
        .collect();
    assert_eq!(guard.sweep(&before).below, 0);
    let all: Vec<Joints> = out.log.iter().map(|c| c.q).collect();
    let closest = guard.sweep(&all).min_scene_m.unwrap();
    assert!(closest > 0.0, "touched the ball: {closest}");
}

/// A live source fed directly (no socket, so that no datagram is lost to a full buffer): the
/// sensor's authenticated datagrams at 200 Hz of a breathing offset, and, with `attacks`, an
/// attacker's datagrams between them: forged tags, replays of the sensor's earlier datagrams,
/// truncated and overlong ones, unauthenticated ones, random bytes.
struct Attacked {
    rx: UdpOffsets,
    key: Key,
    attacks_per_cycle: usize,
    attacks_sent: u64,
    max_attacks: u64,
    captured: Vec<[u8; SEALED_LEN]>,
    rng: rand::rngs::StdRng,
}

impl Attacked {
    fn new(attacks_per_cycle: usize, max_attacks: u64) -> Self {
        use rand::SeedableRng;
        let key = Key::from_bytes(&[0x5a; 32]);
        let rx = UdpOffsets::bind_authenticated(
            "127.0.0.1:0".parse().unwrap(),
            key.clone(),
            Duration::from_millis(100),
        )
        .unwrap()
        .hold_newest();
        Self {
            rx,
            key,
            attacks_per_cycle,
            attacks_sent: 0,
            max_attacks,
            captured: Vec::new(),
            rng: rand::rngs::StdRng::seed_from_u64(26),
        }
    }

    fn attack(&mut self, cycle: u64) {
        use rand::Rng;
        let now = unix_now_ns();
        let mut bytes = [0u8; 2 * SEALED_LEN];
        let n = match self.rng.random_range(0..6u32) {
            // A well-formed offset far into the band under a made-up tag.
            0 => {
                let d = Datagram {
                    seq: u64::MAX - self.rng.random_range(0..1000u64),
                    sent_unix_ns: now,
                    offset: Offset::Metres(0.03),
                };
                bytes[..32].copy_from_slice(&d.encode());
                self.rng.fill(&mut bytes[32..64]);
                SEALED_LEN
            }
            // A replay of one of the sensor's datagrams (the newest, or an older one).
            1 if !self.captured.is_empty() => {
                let i = self.rng.random_range(0..self.captured.len());
                bytes[..SEALED_LEN].copy_from_slice(&self.captured[i]);
                SEALED_LEN
            }
            // A genuine datagram cut short, or with bytes added.
            2 if !self.captured.is_empty() => {
                let last = self.captured[self.captured.len() - 1];
                bytes[..SEALED_LEN].copy_from_slice(&last);
                let mut n = self.rng.random_range(0..2 * SEALED_LEN);
                if n == SEALED_LEN {
                    n -= 1;
                }
                n
            }
            // Unauthenticated: the 32-byte datagram of the open format.
            3 => {
                let d = Datagram {
                    seq: cycle + 1_000_000,
                    sent_unix_ns: now,
                    offset: Offset::Index(-3),
                };
                bytes[..32].copy_from_slice(&d.encode());
                32
            }
            // A genuine body with one bit of its value changed.
            4 if !self.captured.is_empty() => {
                bytes[..SEALED_LEN].copy_from_slice(&self.captured[self.captured.len() - 1]);
                let bit = self.rng.random_range(0..64u32);
                bytes[24 + (bit / 8) as usize] ^= 1 << (bit % 8);
                SEALED_LEN
            }
            // Random bytes of a random length.
            _ => {
                let n = self.rng.random_range(0..=2 * SEALED_LEN);
                self.rng.fill(&mut bytes[..n]);
                n
            }
        };
        self.rx.take(&bytes[..n], cycle);
        self.attacks_sent += 1;
    }
}

impl OffsetSource for Attacked {
    fn poll(&mut self, point: u32, cycle: u64) -> Offset {
        for _ in 0..self.attacks_per_cycle {
            if self.attacks_sent < self.max_attacks {
                self.attack(cycle);
            }
        }
        if cycle % 5 == 0 {
            let d = Datagram {
                seq: cycle + 1,
                sent_unix_ns: unix_now_ns(),
                offset: Offset::Metres(0.006 * (cycle as f64 * 1e-3 * 1.6).sin()),
            };
            let sealed = self.key.seal(&d.encode());
            self.rx.take(&sealed, cycle);
            self.captured.push(sealed);
        }
        // More attacks after the genuine datagram: its replays come now.
        for _ in 0..self.attacks_per_cycle {
            if self.attacks_sent < self.max_attacks {
                self.attack(cycle);
            }
        }
        self.rx.poll(point, cycle)
    }

    fn silent_cycles(&self, cycle: u64) -> Option<u64> {
        self.rx.silent_cycles(cycle)
    }
}

#[test]
fn forged_replayed_and_random_datagrams_change_nothing_in_a_run() {
    let never = AtomicBool::new(false);
    let q0 = circle_plan().nodes[circle_plan().start as usize].q;
    let mut clean = Attacked::new(0, 0);
    let a = run_on(&mut FollowingRobot::new(q0), "paper", &mut clean, &never);
    // 100 000 attacks over the run's cycles (about 8 before and 8 after each sensor read).
    let mut attacked = Attacked::new(8, 100_000);
    let b = run_on(&mut FollowingRobot::new(q0), "paper", &mut attacked, &never);
    assert_eq!(a.stop, StopReason::Finished);
    assert_eq!(b.stop, StopReason::Finished);
    assert_eq!(attacked.attacks_sent, 100_000, "the run was too short");
    let (sa, sb): (UdpStats, UdpStats) = (clean.rx.stats(), attacked.rx.stats());
    eprintln!("clean {sa:?}\nattacked {sb:?}");
    assert_eq!(sa.dropped(), 0, "{sa:?}");
    assert_eq!(sb.accepted, sa.accepted, "{sb:?}");
    assert_eq!(sb.dropped(), 100_000, "every attack dropped: {sb:?}");
    assert!(
        sb.bad_tag > 30_000 && sb.out_of_order > 10_000 && sb.malformed > 10_000,
        "{sb:?}"
    );
    // The same commands, cycle for cycle, bit for bit.
    assert_eq!(a.log.len(), b.log.len());
    for (x, y) in a.log.iter().zip(&b.log) {
        assert_eq!((x.q, x.offset_m), (y.q, y.offset_m), "at {} s", x.t_s);
    }
    assert!(
        a.log.iter().any(|c| c.offset_m.abs() > 0.004),
        "the offsets moved"
    );
}

/// A robot that follows the commands, losing states as told: `lost(cycle)` gives the cycles
/// a state reports (1: none lost) and the wall-clock gap before it.
struct Lossy<F: FnMut(u64) -> (u32, f64)> {
    inner: FollowingRobot,
    reads: u64,
    lost: F,
}

impl<F: FnMut(u64) -> (u32, f64)> RobotIo for Lossy<F> {
    type Error = std::convert::Infallible;
    fn read(&mut self) -> Result<RobotState, Self::Error> {
        let mut s = self.inner.read()?;
        self.reads += 1;
        (s.period_cycles, s.since_last_s) = (self.lost)(self.reads);
        Ok(s)
    }
    fn write(&mut self, q: &Joints, finished: bool) -> Result<(), Self::Error> {
        self.inner.write(q, finished)
    }
}

#[test]
fn a_silent_robot_link_stops_along_the_path_and_scattered_losses_do_not() {
    let p = circle_plan();
    let q0 = p.nodes[p.start as usize].q;
    let never = AtomicBool::new(false);
    let sine = |point: u32, _c: u64| Offset::Metres(0.005 * (f64::from(point) * 0.015).sin());
    // 1 % of the states arrive after a lost one (two cycles), scattered: the run finishes.
    let mut robot = Lossy {
        inner: FollowingRobot::new(q0),
        reads: 0,
        lost: |r: u64| match r % 100 {
            37 => (2, 0.002),
            71 => (1, 0.04),
            _ => (1, 0.001),
        },
    };
    let out = run_on(&mut robot, "paper", &mut { sine }, &never);
    assert_eq!(out.stop, StopReason::Finished);
    assert_eq!(out.violation_cycles, 0);
    assert!(out.lost_cycles > 50, "{}", out.lost_cycles);
    assert!(
        (out.longest_gap_s - 0.002).abs() < 1e-12,
        "{}",
        out.longest_gap_s
    );
    // 30 states lost in a row (the robot's count says 31 cycles), or a state 100 ms late by the
    // clock while the count says one cycle (a stalled simulator; 40 ms late is tolerated, the
    // clock's limit being 75 ms): a stop along the path,
    // within the limits, reported with the gap.
    for (what, gap) in [("30 lost", (31u32, 0.031)), ("100 ms stall", (1u32, 0.1))] {
        let mut robot = Lossy {
            inner: FollowingRobot::new(q0),
            reads: 0,
            lost: |r: u64| if r == 3000 { gap } else { (1, 0.001) },
        };
        let out = run_on(&mut robot, "paper", &mut { sine }, &never);
        let StopReason::RobotLink {
            at_s,
            gap_s,
            by_clock,
        } = out.stop
        else {
            panic!("{what}: {}", out.stop);
        };
        assert_eq!(by_clock, gap.0 == 1, "{what}");
        let want = (f64::from(gap.0) * 1e-3).max(gap.1);
        assert!((gap_s - want).abs() < 1e-9, "{what}: {gap_s}");
        assert!((at_s - 3.0).abs() < 0.01, "{what}: {at_s}");
        assert_eq!(out.stop_mode, StopMode::Path, "{what}");
        assert_clean_stop(&out);
        assert!(
            out.stop.to_string().contains("robot link was silent"),
            "{}",
            out.stop
        );
    }
}

#[test]
fn the_strict_guard_certifies_every_command_of_the_run_and_of_its_stop() {
    // The ball on the circle that the plan did not know, as above; offsets that jump by d
    // between the range ends and a calm run, both compensators.
    let (model, guard) = ball_on_the_circle();
    let p = circle_plan();
    let (o, d) = (p.o(), p.d);
    for which in ["paper", "ruckig"] {
        for bang in [false, true] {
            let mut exec = Executor::with_interpolation(p, MANIFOLD).unwrap();
            let mut comp = compensator(which, exec.start_q());
            let mut robot = FollowingRobot::new(exec.start_q());
            let stop = AtomicBool::new(false);
            let mut k = 0;
            let out = control::run(
                &mut exec,
                model.limits(),
                comp.as_mut(),
                &mut robot,
                &mut |_: u32, _: u64| {
                    if bang {
                        k = if k >= o { -o } else { (k + d).min(o) };
                    }
                    Offset::Index(k)
                },
                &stop,
                &RunOptions {
                    guard: Some(guard.clone()),
                    guard_strict: true,
                    ..RunOptions::default()
                },
            );
            let label = format!("{which}, bang {bang}: {}", out.stop);
            let StopReason::Clearance { at_s, .. } = out.stop else {
                panic!("{label}")
            };
            // Calm: before the ball (about 1.5 s in); jumping offsets need far more room to
            // brake in, and the bound is conservative: it stops at once.
            assert!(at_s < 3.5 && (bang || at_s > 0.3), "{label}");
            assert_eq!(out.violation_cycles, 0, "{label}");
            // Every command, the stop's included, and every motion between two of them keeps
            // the clearance: measured again over the whole log, and certified.
            let all: Vec<Joints> = out.log.iter().map(|c| c.q).collect();
            let sweep = guard.sweep(&all);
            assert_eq!(sweep.below, 0, "{label}");
            assert!(
                sweep.certified_margin_m.unwrap() >= 0.0,
                "{label}: {sweep:?}"
            );
            assert!(out.guard_margin_m.unwrap() >= 0.0, "{label}");
            let last = out.log.last().unwrap();
            assert!(
                last.qd.iter().all(|v| v.abs() < 1e-6),
                "{label}: not at rest"
            );
        }
    }
}
