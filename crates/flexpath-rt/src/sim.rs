//! The 1 kHz loop against a simulated robot that follows the commanded positions exactly
//! (the paper's simulated experiment), with the command stream checked as libfranka would.

use std::sync::atomic::AtomicBool;

use flexpath_core::plan::Plan;
use flexpath_core::robot::JointLimits;
use flexpath_core::Joints;

use crate::compensation::Compensator;
use crate::control::{self, FollowingRobot, RunOptions, RunOutcome, StopMode, StopReason};
use crate::executor::{Executor, Interpolation, Offset, TimingOptions};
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
    /// Measured position at the start of the cycle, rad (a simulated robot that follows the
    /// commands reports the previous command).
    pub q_measured: Joints,
    /// Backward-difference velocity of the commands, rad/s.
    pub qd: Joints,
    /// Backward-difference acceleration, rad/s^2.
    pub qdd: Joints,
    /// Backward-difference jerk, rad/s^3.
    pub qddd: Joints,
    /// The executor's interpolated reference (before compensation), rad.
    pub q_ref: Joints,
    /// Path time of the reference, seconds.
    pub s_s: f64,
    /// Path rate `ds/dt` (1 at the path's own speed).
    pub rate: f64,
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
    /// Force following: the measured normal force (tared, signed), N; NaN otherwise.
    pub force_n: f64,
    /// Force following: the target, N; NaN otherwise.
    pub force_target_n: f64,
    /// Force following: the probe is in contact (the loop's view).
    pub contact: bool,
    /// Simulated tissue: the tissue law's force (no noise, no bias), N; NaN otherwise.
    pub force_true_n: f64,
    /// Simulated tissue: where the undeformed skin lies along the normal, metres; NaN
    /// otherwise.
    pub surface_m: f64,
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
    /// How far the reference went from the joint interpolation between the nodes, largest over
    /// the joints (manifold interpolation), rad.
    pub node_deviation_max_rad: f64,
    /// Why the run ended, in words.
    pub stop_reason: String,
    /// How it came to rest.
    pub stop_mode: StopMode,
    /// When a stop was requested (or a fault began braking), seconds.
    pub stop_requested_s: Option<f64>,
    /// When the motion was at rest, seconds.
    pub at_rest_s: f64,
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
    simulate_opts(
        plan,
        limits,
        compensator,
        offsets,
        interpolation,
        &TimingOptions::default(),
        &RunOptions::default(),
    )
}

/// [`simulate_with`] with the path rate's ramps and run options (for example a stop requested
/// at a given time).
///
/// # Errors
/// As [`simulate`].
pub fn simulate_opts(
    plan: &Plan,
    limits: &JointLimits,
    compensator: &mut dyn Compensator,
    offsets: &mut dyn FnMut(u32, u64) -> Offset,
    interpolation: Interpolation,
    timing: &TimingOptions,
    options: &RunOptions,
) -> Result<RunResult, Error> {
    let never = AtomicBool::new(false);
    simulate_until(
        plan,
        limits,
        compensator,
        offsets,
        interpolation,
        timing,
        options,
        &never,
    )
}

/// [`simulate_opts`] that stops along the path (as on Ctrl-C) once `stop` is raised (by
/// another thread).
///
/// # Errors
/// As [`simulate`].
#[allow(clippy::too_many_arguments)]
pub fn simulate_until(
    plan: &Plan,
    limits: &JointLimits,
    compensator: &mut dyn Compensator,
    offsets: &mut dyn FnMut(u32, u64) -> Offset,
    interpolation: Interpolation,
    timing: &TimingOptions,
    options: &RunOptions,
    stop: &AtomicBool,
) -> Result<RunResult, Error> {
    let q0 = plan
        .nodes
        .get(plan.start as usize)
        .map_or([0.0; 7], |n| n.q);
    let mut robot = FollowingRobot::new(q0);
    simulate_on(
        plan,
        limits,
        compensator,
        &mut |point, cycle| offsets(point, cycle),
        &mut robot,
        interpolation,
        timing,
        options,
        stop,
    )
}

impl From<RunOutcome> for RunResult {
    fn from(out: RunOutcome) -> Self {
        Self {
            finished: out.stop == StopReason::Finished,
            fault: match out.stop {
                StopReason::Compensator(e) => Some(e),
                _ => None,
            },
            log: out.log,
            clamps: out.clamps,
            holds: out.holds,
            violation_cycles: out.violation_cycles,
            manifold_fallbacks: out.manifold_fallbacks,
            node_deviation_max_rad: out.node_deviation_max_rad,
            stop_reason: out.stop.to_string(),
            stop_mode: out.stop_mode,
            stop_requested_s: out.braking_from_s,
            at_rest_s: out.at_rest_s,
        }
    }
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

/// Runs `plan` to the end (or to a stop) on `robot` with offsets from `offsets`: the loop of
/// [`simulate_until`] against any simulated robot, for example a probe on simulated tissue
/// ([`crate::contact::ContactRobot`]) with a [`crate::force::ForceFollower`], or a fixed
/// preload (the position-only baseline).
///
/// # Errors
/// As [`simulate`].
#[allow(clippy::too_many_arguments)]
pub fn simulate_on<R: control::RobotIo>(
    plan: &Plan,
    limits: &JointLimits,
    compensator: &mut dyn Compensator,
    offsets: &mut dyn control::OffsetSource,
    robot: &mut R,
    interpolation: Interpolation,
    timing: &TimingOptions,
    options: &RunOptions,
    stop: &AtomicBool,
) -> Result<RunResult, Error> {
    let mut exec = Executor::with_options(plan, interpolation, timing)?;
    let out = control::run(
        &mut exec,
        limits,
        compensator,
        robot,
        offsets,
        stop,
        options,
    );
    Ok(RunResult::from(out))
}

/// A fixed offset, metres (the position-only baseline: a preload, no feedback).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedOffset(pub f64);

impl control::OffsetSource for FixedOffset {
    fn poll(&mut self, _point: u32, _cycle: u64) -> Offset {
        Offset::Metres(self.0)
    }
}
