//! The 1 kHz loop against a simulated robot that follows the commanded positions exactly
//! (the paper's simulated experiment), with the command stream checked as libfranka would.

use std::sync::atomic::AtomicBool;

use flexpath_core::plan::PlanSource;
use flexpath_core::robot::JointLimits;

use crate::compensation::Compensator;
use crate::control::{self, FollowingRobot, RunOptions, RunOutcome, StopMode, StopReason};
use crate::executor::{Executor, Interpolation, Offset, TimingOptions};
use crate::Error;

// The loop's log and its settling time live with the loop (`control`), which this module
// drives; they are named here too, where the simulation's users have always found them.
pub use crate::control::{CycleLog, MAX_SETTLE_S};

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
    /// With the clearance guard: the smallest margin it certified for the commands it let
    /// through (see [`RunOutcome::guard_margin_m`]), metres.
    pub guard_margin_m: Option<f64>,
}

/// Runs `plan` to the end against a robot that follows the commands. Every cycle,
/// `offsets(point, cycle)` gives the offset read for the sampling point after `point` (the
/// executor uses it when a segment begins).
///
/// # Errors
/// [`Error`] if the plan cannot be executed at all (see [`Executor::new`]).
pub fn simulate<S: PlanSource + ?Sized>(
    plan: &S,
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
pub fn simulate_with<S: PlanSource + ?Sized>(
    plan: &S,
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
pub fn simulate_opts<S: PlanSource + ?Sized>(
    plan: &S,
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
pub fn simulate_until<S: PlanSource + ?Sized>(
    plan: &S,
    limits: &JointLimits,
    compensator: &mut dyn Compensator,
    offsets: &mut dyn FnMut(u32, u64) -> Offset,
    interpolation: Interpolation,
    timing: &TimingOptions,
    options: &RunOptions,
    stop: &AtomicBool,
) -> Result<RunResult, Error> {
    let q0 = plan.node(plan.head().start).map_or([0.0; 7], |n| n.q);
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
            guard_margin_m: out.guard_margin_m,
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
pub fn simulate_on<R: control::RobotIo, S: PlanSource + ?Sized>(
    plan: &S,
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

/// [`simulate_on`] that hands every cycle's row to `sink` as it is made and keeps none (the
/// result's `log` is empty): for long runs whose log is written out as it goes
/// ([`control::run_logged`]). `stop` raised stops the run along the path.
///
/// # Errors
/// As [`simulate`].
#[allow(clippy::too_many_arguments)]
pub fn simulate_on_logged<R: control::RobotIo, S: PlanSource + ?Sized>(
    plan: &S,
    limits: &JointLimits,
    compensator: &mut dyn Compensator,
    offsets: &mut dyn control::OffsetSource,
    robot: &mut R,
    interpolation: Interpolation,
    timing: &TimingOptions,
    options: &RunOptions,
    stop: &AtomicBool,
    sink: &mut dyn FnMut(&CycleLog),
) -> Result<RunResult, Error> {
    let mut exec = Executor::with_options(plan, interpolation, timing)?;
    let out = control::run_logged(
        &mut exec,
        limits,
        compensator,
        robot,
        offsets,
        stop,
        options,
        sink,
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
