//! The per-cycle path allocates nothing: executor, paper compensator and monitor over a
//! whole run. The `ruckig` crate's wrapper allocates three `Vec`s per update (counted).
#![allow(unsafe_code, clippy::unwrap_used, missing_docs)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use flexpath_core::path::Path;
use flexpath_core::plan::{plan, GridSpec, NoProgress, PlanConfig};
use flexpath_core::RobotModel;
use flexpath_rt::compensation::{
    Compensator, PaperCompensator, RuckigCompensator, TRACKING_HORIZON_S,
};
use flexpath_rt::executor::{Executor, Interpolation, Offset};
use flexpath_rt::monitor::CommandMonitor;
use flexpath_rt::offsets;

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

#[test]
fn per_cycle_calls_do_not_allocate() {
    let model = RobotModel::panda();
    let path = Path::paper_circle(10.0, 0.02).unwrap();
    let cfg = PlanConfig {
        grid: GridSpec {
            dt_s: 0.02,
            q7_samples: 240,
            ..GridSpec::default()
        },
        ..PlanConfig::default()
    };
    let p = plan(&model, &path, &cfg, &mut NoProgress).unwrap().0;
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
    for _ in 0..cycles {
        let point = exec.point() as usize;
        let tick = exec.step(seq.get(point).copied().unwrap_or(Offset::Missing));
        std::hint::black_box(paper.update(&tick).unwrap());
    }
    assert_eq!(
        count() - before,
        0,
        "manifold executor + tracking compensator allocated"
    );

    // The ruckig crate's Rust wrapper copies new_position/velocity/acceleration into fresh
    // Vecs on every update: exactly three allocations per cycle, none of them flexpath's.
    let mut exec = Executor::new(&p).unwrap();
    let mut otg = RuckigCompensator::new(model.limits(), q0);
    let n = 1000usize;
    let before = count();
    for _ in 0..n {
        let tick = exec.step(Offset::Index(0));
        std::hint::black_box(otg.update(&tick).unwrap());
    }
    assert_eq!(
        count() - before,
        3 * n,
        "ruckig wrapper allocations per update"
    );
}

#[test]
fn the_counter_can_fail() {
    let before = count();
    std::hint::black_box(vec![1u8; 8]);
    assert_eq!(count() - before, 1);
}
