//! The 1 kHz loop against a simulated robot that follows the commanded positions exactly
//! (the paper's simulated experiment), with the command stream checked as libfranka would.

use std::time::Instant;

use flexpath_core::plan::Plan;
use flexpath_core::robot::JointLimits;
use flexpath_core::Joints;

use crate::compensation::Compensator;
use crate::executor::{Executor, Interpolation, Offset};
use crate::monitor::CommandMonitor;
use crate::Error;

/// Longest time allowed to come to rest after the last sampling point, seconds.
pub const MAX_SETTLE_S: f64 = 2.0;

/// One cycle of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleLog {
    /// Time since the start, seconds.
    pub t_s: f64,
    /// Commanded position, rad.
    pub q: Joints,
    /// Backward-difference velocity of the commands, rad/s.
    pub qd: Joints,
    /// Backward-difference acceleration, rad/s^2.
    pub qdd: Joints,
    /// Backward-difference jerk, rad/s^3.
    pub qddd: Joints,
    /// The executor's interpolated reference (before compensation), rad.
    pub q_ref: Joints,
    /// Sampling point the segment started at.
    pub point: u32,
    /// Offset index of the segment's target.
    pub offset_index: i32,
    /// The requested offset at this cycle, metres (see [`crate::executor::Tick::offset_m`]).
    pub offset_m: f64,
    /// The offset read this cycle was clamped.
    pub clamped: bool,
    /// No valid offset arrived this cycle.
    pub held: bool,
    /// The command broke a limit (position, velocity, acceleration or jerk).
    pub violation: bool,
    /// Time spent in executor, compensator and monitor this cycle, nanoseconds.
    pub compute_ns: u32,
}

/// What a run did.
#[derive(Debug, Clone, PartialEq)]
pub struct RunResult {
    /// Every cycle.
    pub log: Vec<CycleLog>,
    /// The path's last point was reached and the motion came to rest.
    pub finished: bool,
    /// Offsets clamped.
    pub clamps: u64,
    /// Offsets held.
    pub holds: u64,
    /// Cycles whose command broke any limit.
    pub violation_cycles: u64,
    /// The compensator's fault, if it stopped the run.
    pub fault: Option<Error>,
    /// Cycles whose manifold interpolation fell back (see [`Interpolation::Manifold`]).
    pub manifold_fallbacks: u64,
}

/// Runs `plan` to the end against a robot that follows the commands. Every cycle,
/// `offsets(point, cycle)` gives the offset read for the sampling point after `point` (the
/// executor uses it when a segment begins).
///
/// # Errors
/// [`Error`] if the plan cannot be executed at all (see [`Executor::new`]).
pub fn simulate(
    plan: &Plan,
    limits: &JointLimits,
    compensator: &mut dyn Compensator,
    offsets: &mut dyn FnMut(u32, u64) -> Offset,
) -> Result<RunResult, Error> {
    simulate_with(plan, limits, compensator, offsets, Interpolation::Joint)
}

/// [`simulate`] with a choice of interpolation.
///
/// # Errors
/// As [`simulate`].
pub fn simulate_with(
    plan: &Plan,
    limits: &JointLimits,
    compensator: &mut dyn Compensator,
    offsets: &mut dyn FnMut(u32, u64) -> Offset,
    interpolation: Interpolation,
) -> Result<RunResult, Error> {
    let mut exec = Executor::with_interpolation(plan, interpolation)?;
    let q0 = exec.start_q();
    let mut monitor = CommandMonitor::new(*limits, q0);
    let settle_cycles = (MAX_SETTLE_S / crate::CYCLE_S) as u64;
    let mut log = Vec::with_capacity((exec.path_cycles() + settle_cycles) as usize);
    let (mut violation_cycles, mut fault) = (0u64, None);
    let mut extra = 0u64;
    let mut finished = false;
    let mut cycle = 0u64;
    loop {
        let offset = offsets(exec.point(), cycle);
        let t = Instant::now();
        let tick = exec.step(offset);
        let cmd = match compensator.update(&tick) {
            Ok(c) => c,
            Err(e) => {
                fault = Some(e);
                break;
            }
        };
        let d = monitor.push(&cmd.q);
        let compute_ns = t.elapsed().as_nanos().min(u128::from(u32::MAX)) as u32;
        cycle += 1;
        violation_cycles += u64::from(d.any_violation());
        log.push(CycleLog {
            t_s: cycle as f64 * crate::CYCLE_S,
            q: cmd.q,
            qd: d.qd,
            qdd: d.qdd,
            qddd: d.qddd,
            q_ref: tick.q_ref,
            point: tick.point,
            offset_index: tick.offset_index,
            offset_m: tick.offset_m,
            clamped: tick.clamped,
            held: tick.held,
            violation: d.any_violation(),
            compute_ns,
        });
        if tick.finished {
            // At rest both in the compensator's state and in the command stream itself.
            let stream_rest =
                d.qd.iter().all(|v| v.abs() < 1e-6) && d.qdd.iter().all(|v| v.abs() < 1e-3);
            if compensator.at_rest(&tick.target) && stream_rest {
                finished = true;
                break;
            }
            extra += 1;
            if extra > settle_cycles {
                break;
            }
        }
    }
    Ok(RunResult {
        log,
        finished,
        clamps: exec.clamp_count(),
        holds: exec.hold_count(),
        violation_cycles,
        fault,
        manifold_fallbacks: exec.manifold_fallbacks(),
    })
}

/// An offset callback over a precomputed sequence (entry `i` is the offset for point `i + 1`).
pub fn sequence(offsets: &[Offset]) -> impl FnMut(u32, u64) -> Offset + '_ {
    move |point, _| {
        offsets
            .get(point as usize)
            .copied()
            .unwrap_or(Offset::Missing)
    }
}
