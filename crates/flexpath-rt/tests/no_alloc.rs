//! The per-cycle path allocates nothing: executor, paper compensator and monitor over a
//! whole run, stops included. The `ruckig` crate's wrapper allocates three `Vec`s per update
//! that runs Ruckig (counted).
#![allow(unsafe_code, clippy::unwrap_used, missing_docs)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use flexpath_core::path::Path;
use flexpath_core::plan::{plan, GridSpec, NoProgress, PlanConfig};
use flexpath_core::RobotModel;
use flexpath_rt::compensation::{
    Compensator, PaperCompensator, RuckigCompensator, TRACKING_HORIZON_S,
};
use flexpath_rt::control::{self, OffsetSource, RobotIo, RobotState, RunOptions, StopReason};
use flexpath_rt::executor::{Executor, Interpolation, Offset};
use flexpath_rt::monitor::CommandMonitor;
use flexpath_rt::offsets;
use flexpath_rt::udp::{Datagram, UdpOffsets};
use std::sync::atomic::AtomicBool;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards every call unchanged to `System`; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn count() -> usize {
    ALLOCATIONS.with(Cell::get)
}

/// The paper circle of `t_max_s` seconds at 20 ms sampling with 240 q7 samples.
fn small_plan(model: &RobotModel, t_max_s: f64) -> flexpath_core::plan::Plan {
    let path = Path::paper_circle(t_max_s, 0.02).unwrap();
    let cfg = PlanConfig {
        grid: GridSpec {
            dt_s: 0.02,
            param_samples: 240,
            ..GridSpec::default()
        },
        ..PlanConfig::default()
    };
    plan(model, &path, &cfg, &mut NoProgress).unwrap().0
}

#[test]
fn per_cycle_calls_do_not_allocate() {
    let model = RobotModel::panda();
    let p = small_plan(&model, 10.0);
    let mut seq = offsets::random(&p, p.d, 7);
    seq[5] = Offset::Metres(f64::NAN);
    seq[9] = Offset::Missing;
    seq[12] = Offset::Index(99);
    let q0 = p.nodes[p.start as usize].q;

    let mut exec = Executor::new(&p).unwrap();
    let mut paper = PaperCompensator::new(model.limits(), q0);
    let mut monitor = CommandMonitor::new(*model.limits(), q0);
    let cycles = exec.path_cycles() + 500;
    let before = count();
    for _ in 0..cycles {
        let point = exec.point() as usize;
        let tick = exec.step(seq.get(point).copied().unwrap_or(Offset::Missing));
        let cmd = paper.update(&tick).unwrap();
        let d = monitor.push(&cmd.q);
        std::hint::black_box(d);
    }
    assert_eq!(
        count() - before,
        0,
        "executor + paper compensator + monitor allocated"
    );
    assert!(exec.clamp_count() >= 1 && exec.hold_count() >= 2);

    // The manifold interpolation (an IK per cycle) with the tracking compensator.
    let manifold = Interpolation::Manifold {
        q7_time_constant_s: 0.05,
    };
    let mut exec = Executor::with_interpolation(&p, manifold).unwrap();
    let mut paper = PaperCompensator::new(model.limits(), q0).tracking(TRACKING_HORIZON_S);
    let before = count();
    for c in 0..cycles {
        let point = exec.point() as usize;
        let tick = exec.step(seq.get(point).copied().unwrap_or(Offset::Missing));
        std::hint::black_box(paper.update(&tick).unwrap());
        if c == cycles / 2 {
            // A stop along the path too.
            std::hint::black_box(exec.request_stop());
        }
    }
    assert!(exec.stop_requested());
    assert_eq!(
        count() - before,
        0,
        "manifold executor + tracking compensator allocated"
    );

    // The ruckig crate's Rust wrapper copies new_position/velocity/acceleration into fresh
    // Vecs on every update: exactly three allocations per cycle in which Ruckig runs (the
    // offsets jump, so it does), none of them flexpath's, and none while the reference passes
    // through.
    let mut exec = Executor::with_interpolation(&p, manifold).unwrap();
    let mut otg = RuckigCompensator::new(model.limits(), q0);
    let before = count();
    for _ in 0..cycles {
        let point = exec.point() as usize;
        let tick = exec.step(seq.get(point).copied().unwrap_or(Offset::Missing));
        std::hint::black_box(otg.update(&tick).unwrap());
    }
    assert!(otg.ruckig_cycles() > 100, "{}", otg.ruckig_cycles());
    assert!(otg.ruckig_cycles() < cycles, "{}", otg.ruckig_cycles());
    assert_eq!(
        (count() - before) as u64,
        3 * otg.ruckig_cycles(),
        "ruckig wrapper allocations per update"
    );
}

/// A robot that follows the commands and counts, from the second cycle on, the allocations
/// made between two of its reads: the whole loop body of `control::run`.
struct CountingRobot {
    q: flexpath_core::Joints,
    mark: Option<usize>,
    allocated_in_loop: usize,
    cycles: usize,
}

impl RobotIo for CountingRobot {
    type Error = std::convert::Infallible;
    fn read(&mut self) -> Result<RobotState, Self::Error> {
        let now = count();
        if let Some(m) = self.mark {
            self.allocated_in_loop += now - m;
        }
        self.cycles += 1;
        let state = RobotState {
            q_measured: self.q,
            q_commanded: self.q,
            period_cycles: if self.cycles % 97 == 0 { 2 } else { 1 },
            since_last_s: 0.0,
            wrench: None,
            tissue: None,
        };
        self.mark = Some(count());
        Ok(state)
    }
    fn write(&mut self, q: &flexpath_core::Joints, _finished: bool) -> Result<(), Self::Error> {
        self.q = *q;
        Ok(())
    }
}

#[test]
fn the_control_loop_with_live_udp_offsets_does_not_allocate() {
    let model = RobotModel::panda();
    let p = small_plan(&model, 4.0);
    let q0 = p.nodes[p.start as usize].q;
    let mut udp = UdpOffsets::bind("127.0.0.1:0".parse().unwrap(), None).unwrap();
    let addr = udp.local_addr().unwrap();
    // A sender that keeps sending valid, malformed and out-of-order datagrams for a while
    // and then goes silent, so that the run ends with a clean stop.
    let sender = std::thread::spawn(move || {
        let s = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        for seq in 1..400u64 {
            let d = Datagram {
                seq,
                sent_unix_ns: 0,
                offset: Offset::Metres(0.004 * (seq as f64 * 0.05).sin()),
            };
            s.send_to(&d.encode(), addr).unwrap();
            s.send_to(b"garbage", addr).unwrap();
            s.send_to(&Datagram { seq: 0, ..d }.encode(), addr).unwrap();
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
    });
    // Wait for the first datagram, as `flexpath run` does.
    while !udp.has_offset() {
        udp.drain(0);
        std::thread::yield_now();
    }
    let mut exec = Executor::new(&p).unwrap();
    let mut paper = PaperCompensator::new(model.limits(), q0);
    let mut robot = CountingRobot {
        q: q0,
        mark: None,
        allocated_in_loop: 0,
        cycles: 0,
    };
    let stop = AtomicBool::new(false);
    // Pace the loop at about 1 kHz with a sleep inside the offset poll (no allocation).
    let mut source = Paced(&mut udp);
    // With the clearance guard on (a scene away from the path, a mesh among it, and
    // self-collision): every command's distances are computed, without allocating.
    let scene = flexpath_core::collision::scene::Scene::parse(
        "[[object]]\nname = \"bed\"\nshape = \"box\"\ncenter = [0.6, 0.0, -0.1]\nhalf_extents = [0.3, 0.5, 0.05]\n\n[[object]]\nname = \"post\"\nshape = \"convex\"\npoints = [[0.2,0.5,0],[0.3,0.5,0],[0.2,0.6,0],[0.3,0.6,0],[0.25,0.55,0.8]]\n\n[[object]]\nname = \"plinth\"\nshape = \"mesh\"\nvertices = [[0.45,-0.15,-0.05],[0.75,-0.15,-0.05],[0.45,0.15,-0.05],[0.75,0.15,-0.05],[0.45,-0.15,-0.01],[0.75,-0.15,-0.01],[0.45,0.15,-0.01],[0.75,0.15,-0.01]]\ntriangles = [[0,2,3],[0,3,1],[4,5,7],[4,7,6],[0,1,5],[0,5,4],[2,6,7],[2,7,3],[0,4,6],[0,6,2],[1,3,7],[1,7,5]]\n",
        "test",
    )
    .unwrap();
    let guard = flexpath_core::collision::Checker::new(
        &model,
        Some(&scene),
        flexpath_core::collision::CollisionOptions::default(),
    )
    .unwrap();
    // And with a log tap (run.live.csv's ring), read by nobody here: rows that do not fit are
    // dropped and counted, without allocating or waiting.
    let (tap, _rows) = flexpath_rt::control::LogTap::new(1024);
    let options = RunOptions {
        guard: Some(std::sync::Arc::new(guard)),
        tap: Some(tap.clone()),
        ..RunOptions::default()
    };
    let out = control::run(
        &mut exec,
        model.limits(),
        &mut paper,
        &mut robot,
        &mut source,
        &stop,
        &options,
    );
    sender.join().unwrap();
    assert!(robot.cycles > 500, "{}", robot.cycles);
    assert_eq!(robot.allocated_in_loop, 0, "the control loop allocated");
    assert!(tap.dropped() > 0, "the ring should have filled");
    assert!(
        matches!(out.stop, StopReason::OffsetsLost { .. }),
        "{}",
        out.stop
    );
    assert_eq!(out.violation_cycles, 0);
    let st = udp.stats();
    assert!(
        st.accepted > 100 && st.malformed > 100 && st.out_of_order > 100,
        "{st:?}"
    );
}

/// A simulated probe on tissue that counts the allocations between two of its reads.
struct CountingContact<'a> {
    inner: flexpath_rt::contact::ContactRobot<'a>,
    mark: Option<usize>,
    allocated_in_loop: usize,
    cycles: usize,
}

impl RobotIo for CountingContact<'_> {
    type Error = std::convert::Infallible;
    fn read(&mut self) -> Result<RobotState, Self::Error> {
        let now = count();
        if let Some(m) = self.mark {
            self.allocated_in_loop += now - m;
        }
        self.cycles += 1;
        let state = self.inner.read();
        self.mark = Some(count());
        state
    }
    fn write(&mut self, q: &flexpath_core::Joints, finished: bool) -> Result<(), Self::Error> {
        self.inner.write(q, finished)
    }
}

#[test]
fn the_control_loop_with_force_following_does_not_allocate() {
    use flexpath_rt::contact::{ContactRobot, ContactSim};
    use flexpath_rt::force::{ForceConfig, ForceFollower, Surface};
    let model = RobotModel::panda();
    let p = small_plan(&model, 4.0);
    let q0 = p.nodes[p.start as usize].q;
    let sim = ContactSim {
        surface: Surface::Sine {
            amplitude_m: 0.005,
            period_s: 2.0,
        },
        noise_n: 0.5,
        ..ContactSim::default()
    };
    let mut inner = ContactRobot::new(&model, &p.path, q0, sim);
    let tare = inner.free_air_mean(100);
    let mut follower = ForceFollower::new(&p, ForceConfig::default(), tare).unwrap();
    let mut robot = CountingContact {
        inner,
        mark: None,
        allocated_in_loop: 0,
        cycles: 0,
    };
    let mut exec = Executor::new(&p).unwrap();
    let mut paper = PaperCompensator::new(model.limits(), q0);
    let stop = AtomicBool::new(false);
    let out = control::run(
        &mut exec,
        model.limits(),
        &mut paper,
        &mut robot,
        &mut follower,
        &stop,
        &RunOptions::default(),
    );
    assert!(robot.cycles > 3000, "{}", robot.cycles);
    assert_eq!(
        robot.allocated_in_loop, 0,
        "the force-following loop allocated"
    );
    assert_eq!(out.stop, StopReason::Finished, "{}", out.stop);
    assert!(out.log.iter().any(|c| c.contact && c.force_n > 4.0));
}

#[test]
fn the_strict_clearance_guard_and_its_brake_do_not_allocate() {
    // A ball on the circle that the plan did not know: the strict guard requests a stop along
    // the path (calm offsets, or offsets jumping by d), or brakes every joint (the ball at the
    // start); neither allocates.
    let model = RobotModel::panda();
    let p = small_plan(&model, 4.0);
    let q0 = p.nodes[p.start as usize].q;
    let guard_with_ball_at = |x: f64| {
        let scene = flexpath_core::collision::scene::Scene::parse(
            &format!("[[object]]\nname = \"ball\"\nshape = \"sphere\"\ncenter = [{x}, 0.0, 0.1]\nradius = 0.02\n"),
            "test",
        )
        .unwrap();
        std::sync::Arc::new(
            flexpath_core::collision::Checker::new(
                &model,
                Some(&scene),
                flexpath_core::collision::CollisionOptions::default(),
            )
            .unwrap(),
        )
    };
    // Half way round; and at the start, where the first command cannot be certified.
    let (ahead, at_start) = (guard_with_ball_at(0.7), guard_with_ball_at(0.5));
    let mut reasons = Vec::new();
    for (guard, jump) in [(&ahead, 0), (&ahead, p.d), (&at_start, 0)] {
        let mut robot = CountingRobot {
            q: q0,
            mark: None,
            allocated_in_loop: 0,
            cycles: 0,
        };
        let mut exec = Executor::with_interpolation(
            &p,
            flexpath_rt::executor::Interpolation::Manifold {
                q7_time_constant_s: 0.15,
            },
        )
        .unwrap();
        let mut paper = PaperCompensator::new(model.limits(), q0).tracking(0.03);
        let stop = AtomicBool::new(false);
        let (o, mut k) = (p.o(), 0);
        let out = control::run(
            &mut exec,
            model.limits(),
            &mut paper,
            &mut robot,
            &mut |_: u32, _: u64| {
                k = if k + jump > o { -o } else { k + jump };
                Offset::Index(k)
            },
            &stop,
            &RunOptions {
                guard: Some(guard.clone()),
                guard_strict: true,
                ..RunOptions::default()
            },
        );
        assert!(robot.cycles > 5, "{}", robot.cycles);
        assert_eq!(robot.allocated_in_loop, 0, "the strict guard allocated");
        assert!(
            matches!(out.stop, StopReason::Clearance { .. }),
            "{}",
            out.stop
        );
        reasons.push(out.stop);
    }
    // Both of the guard's ways to stop ran.
    assert!(
        reasons
            .iter()
            .any(|r| matches!(r, StopReason::Clearance { braked: true, .. }))
            && reasons
                .iter()
                .any(|r| matches!(r, StopReason::Clearance { braked: false, .. })),
        "{reasons:?}"
    );
}

struct Paced<'a>(&'a mut UdpOffsets);

impl OffsetSource for Paced<'_> {
    fn poll(&mut self, point: u32, cycle: u64) -> Offset {
        std::thread::sleep(std::time::Duration::from_micros(900));
        self.0.poll(point, cycle)
    }
    fn silent_cycles(&self, cycle: u64) -> Option<u64> {
        self.0.silent_cycles(cycle)
    }
}

#[test]
fn the_executor_on_a_streamed_plan_does_not_allocate() {
    use flexpath_core::plan::{StreamOptions, StreamedPlan};
    // Ten of the file's node blocks, a window of two or three: the window moves on, and its
    // reader (another thread, whose allocations are its own) reads the blocks ahead.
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
    let file = std::env::temp_dir().join(format!("flexpath-noalloc-{}.fxp", std::process::id()));
    std::fs::write(&file, p.to_bytes()).unwrap();
    let options = StreamOptions {
        read_ahead_s: 1.5,
        ..StreamOptions::default()
    };
    let streamed = StreamedPlan::open_with(&file, options).unwrap();
    assert!(streamed.window_blocks() < p.nodes.len().div_ceil(65_536));
    let seq = offsets::random(&p, p.d, 11);
    let q0 = p.nodes[p.start as usize].q;
    let manifold = Interpolation::Manifold {
        q7_time_constant_s: 0.05,
    };
    let mut exec = Executor::with_interpolation(&streamed, manifold).unwrap();
    let mut paper = PaperCompensator::new(model.limits(), q0);
    let cycles = exec.path_cycles() + 500;
    let before = count();
    for _ in 0..cycles {
        let point = exec.point() as usize;
        let tick = exec.step(seq.get(point).copied().unwrap_or(Offset::Missing));
        std::hint::black_box(paper.update(&tick).unwrap());
        if tick.at_rest() {
            break;
        }
    }
    assert_eq!(count() - before, 0, "executor on a streamed plan allocated");
    // The run went on while the reader read ahead (it does not wait for it: if it fell
    // behind, the executor stopped along the path, also without allocating).
    assert!(streamed.blocks_read() > streamed.window_blocks() as u64 || exec.window_lost());
    drop(exec);
    drop(streamed);
    std::fs::remove_file(file).unwrap();
}

#[test]
fn the_counter_can_fail() {
    let before = count();
    std::hint::black_box(vec![1u8; 8]);
    assert_eq!(count() - before, 1);
}
