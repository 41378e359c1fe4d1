//! One 1 kHz loop for the simulated and the real robot.
//!
//! [`run`] drives anything that implements [`RobotIo`]: [`FollowingRobot`] (the simulation,
//! a robot that follows the commands exactly) or the Franka arm over FCI (`flexpath-franka`).
//! Each cycle it reads the robot, takes the newest offset from an [`OffsetSource`], steps the
//! executor and the compensator, checks the command as libfranka does and writes it. It stops
//! the motion cleanly, decelerating within the limits ([`crate::compensation::brake`]), when
//! asked to (a flag set by a Ctrl-C handler), when live offsets stop arriving for longer than
//! [`RunOptions::offset_timeout_s`], or when the compensator faults; a fault of the robot
//! ends the run at once (the robot has already stopped itself).
//!
//! Per cycle the loop allocates nothing: the log's capacity is reserved up front for the
//! path, the settling time and a stop.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use flexpath_core::plan::PlanSource;
use flexpath_core::robot::JointLimits;
use flexpath_core::Joints;

use crate::compensation::{
    brake, brake_interval_rad, Command, Compensator, PaperCompensator, TRACKING_HORIZON_S,
};
use crate::executor::{Executor, Offset};
use crate::force::{ForceStatus, ForceStop, Observation};
use crate::monitor::CommandMonitor;
use crate::{Error, CYCLE_S};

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

/// What the robot reports at the start of a cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// Measured joint positions, rad.
    pub q_measured: Joints,
    /// The robot's last commanded joint positions (libfranka's `q_d`), rad: a motion's command
    /// stream continues from here.
    pub q_commanded: Joints,
    /// 1 ms cycles since the previous state: 1 normally, more after lost packets.
    pub period_cycles: u32,
    /// Wall time since the previous state arrived, seconds (0: not measured, as in a
    /// simulation, whose states come when asked for). A robot whose states stall says 1 cycle
    /// but arrives late.
    pub since_last_s: f64,
    /// The estimated external wrench (force N, torque Nm; base frame, acting on the robot at
    /// the stiffness frame: libfranka's `O_F_ext_hat_K`), `None` when the robot gives none.
    pub wrench: Option<[f64; 6]>,
    /// Simulation only: the simulated tissue's own values.
    pub tissue: Option<TissueTruth>,
}

impl RobotState {
    /// A state with joints only (no wrench, no tissue), one cycle after the last.
    pub fn joints(q_measured: Joints, q_commanded: Joints) -> Self {
        Self {
            q_measured,
            q_commanded,
            period_cycles: 1,
            since_last_s: 0.0,
            wrench: None,
            tissue: None,
        }
    }
}

/// What a simulated tissue did in a cycle (simulation only).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TissueTruth {
    /// The tissue law's force, N (without the sensor's noise and bias).
    pub force_n: f64,
    /// Where the undeformed skin lies along the normal, metres (the offsets' axis).
    pub surface_m: f64,
    /// The probe's depth below it, metres.
    pub depth_m: f64,
}

/// A robot driven by joint position commands at 1 kHz.
pub trait RobotIo {
    /// What went wrong on the robot's side, in words when displayed.
    type Error: std::fmt::Display;

    /// Waits for the robot's next state.
    ///
    /// # Errors
    /// The robot faulted or the connection broke; the run ends.
    fn read(&mut self) -> Result<RobotState, Self::Error>;

    /// Answers the last state with the commanded joint positions; `finished` ends the motion
    /// (the command is then at rest).
    ///
    /// # Errors
    /// As [`RobotIo::read`].
    fn write(&mut self, q: &Joints, finished: bool) -> Result<(), Self::Error>;
}

/// A simulated robot that follows every command exactly (the paper's simulated experiment).
#[derive(Debug, Clone)]
pub struct FollowingRobot {
    q: Joints,
}

impl FollowingRobot {
    /// A robot at rest at `q0`.
    pub fn new(q0: Joints) -> Self {
        Self { q: q0 }
    }
}

impl RobotIo for FollowingRobot {
    type Error = std::convert::Infallible;

    fn read(&mut self) -> Result<RobotState, Self::Error> {
        Ok(RobotState::joints(self.q, self.q))
    }

    fn write(&mut self, q: &Joints, _finished: bool) -> Result<(), Self::Error> {
        self.q = *q;
        Ok(())
    }
}

/// Where the offsets come from.
pub trait OffsetSource {
    /// The newest offset for the next segment; called every cycle (the executor uses it when
    /// a segment begins). `point` is the sampling point the current segment started at.
    fn poll(&mut self, point: u32, cycle: u64) -> Offset;

    /// For live sources: cycles since a valid offset last arrived (`None` for precomputed
    /// sources, which never go silent). Called after [`OffsetSource::poll`].
    fn silent_cycles(&self, _cycle: u64) -> Option<u64> {
        None
    }

    /// Shows the source this cycle's measurement (called before [`OffsetSource::poll`]); a
    /// force-following source reads the wrench here.
    fn observe(&mut self, _observation: &Observation) {}

    /// A stop the source asks for (a force loop's ceiling, the surface out of range), checked
    /// after [`OffsetSource::poll`].
    fn stop_request(&self) -> Option<StopReason> {
        None
    }

    /// A force loop's state for the log.
    fn force_status(&self) -> Option<ForceStatus> {
        None
    }
}

impl<F: FnMut(u32, u64) -> Offset> OffsetSource for F {
    fn poll(&mut self, point: u32, cycle: u64) -> Offset {
        self(point, cycle)
    }
}

/// Options of [`run`].
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Stop when a live offset source has been silent for longer than this, seconds.
    pub offset_timeout_s: f64,
    /// Longest time allowed to come to rest after the last sampling point, or after a stop
    /// along the path was requested, seconds (then every joint is braked).
    pub max_settle_s: f64,
    /// Request a stop at this time, seconds (as if the stop flag were raised then): for tests
    /// and for `simulate --stop-at`.
    pub stop_at_s: Option<f64>,
    /// The clearance guard: every command is checked against the plan's scene and its
    /// self-collision pairs (exact distances, no allocation), and so is the straight joint
    /// motion to it from the previous command (the certified bound of COLLISION.md section 5);
    /// the first command whose certified margin is negative requests a stop along the path
    /// ([`StopReason::Clearance`]). The commands of that stop are not certified; see
    /// [`RunOptions::guard_strict`].
    pub guard: Option<std::sync::Arc<flexpath_core::collision::Checker>>,
    /// The strict clearance guard: every command sent, those of any stop included, keeps a
    /// certified way to rest. Besides the motion to it, the box around it that the joint
    /// brake from it cannot leave ([`crate::compensation::brake_interval_rad`]) must keep the
    /// clearance (the bound of COLLISION.md section 5 over the box); a command that fails is
    /// not sent and every joint brakes from the last command, whose box was certified. A stop
    /// along the path is requested once less than two brakes' room is left. Stops sooner than
    /// the default guard: the bound is conservative (see README, "Collision-aware planning").
    pub guard_strict: bool,
    /// Stop along the path when the robot's own cycle count says more than this passed
    /// between two states, seconds ([`StopReason::RobotLink`]; [`RobotState::period_cycles`]):
    /// lost state packets. The robot's rules tolerate a few lost cycles; many in a row mean
    /// the commands are not reaching it either.
    pub max_link_gap_s: f64,
    /// Stop along the path when a state arrives later than this after the previous one by
    /// the wall clock, seconds ([`RobotState::since_last_s`]): a robot, or a simulator, that
    /// stalls while its count goes on by one. Longer than [`RunOptions::max_link_gap_s`]: a
    /// control PC's scheduling adds its own delays to the clock.
    pub max_state_interval_s: f64,
    /// Every cycle's log row is also handed here as it is made ([`LogTap`]): for a log that a
    /// writer thread keeps on disk as the run goes, so that a killed process leaves it.
    pub tap: Option<LogTap>,
}

/// The sending end of a lock-free ring (`rtrb`) from the 1 kHz loop to a log writer: a row
/// is pushed without waiting; when the ring is full the row is dropped and counted (the
/// writer fell behind), never waited for.
#[derive(Clone)]
pub struct LogTap {
    producer: std::sync::Arc<std::sync::Mutex<rtrb::Producer<CycleLog>>>,
    dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl std::fmt::Debug for LogTap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogTap")
            .field("dropped", &self.dropped())
            .finish_non_exhaustive()
    }
}

impl LogTap {
    /// A tap and the receiving end of its ring of `capacity` rows.
    pub fn new(capacity: usize) -> (Self, rtrb::Consumer<CycleLog>) {
        let (producer, consumer) = rtrb::RingBuffer::new(capacity);
        (
            Self {
                producer: std::sync::Arc::new(std::sync::Mutex::new(producer)),
                dropped: std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0)),
            },
            consumer,
        )
    }

    /// Hands a row on without waiting (the lock is the loop's alone: `try_lock` never finds
    /// it held by anyone else). Allocation-free.
    pub fn push(&self, row: CycleLog) {
        let pushed = self
            .producer
            .try_lock()
            .is_ok_and(|mut p| p.push(row).is_ok());
        if !pushed {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Rows dropped because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// The default of [`RunOptions::max_link_gap_s`], seconds: 20 cycles.
pub const MAX_LINK_GAP_S: f64 = 0.02;
/// The default of [`RunOptions::max_state_interval_s`], seconds.
pub const MAX_STATE_INTERVAL_S: f64 = 0.075;

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            offset_timeout_s: 0.1,
            max_settle_s: MAX_SETTLE_S,
            stop_at_s: None,
            guard: None,
            guard_strict: false,
            max_link_gap_s: MAX_LINK_GAP_S,
            max_state_interval_s: MAX_STATE_INTERVAL_S,
            tap: None,
        }
    }
}

/// How a run came to rest.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopMode {
    /// At the path's end, by the end ramp of the path rate (no stop was requested).
    End,
    /// A requested stop decelerated the path rate to rest: the arm stayed on the path (at the
    /// current offset, held).
    Path,
    /// Every joint braked on its own (a compensator fault, or a stop along the path that did
    /// not come to rest in time): the arm may leave the path while braking.
    Joints,
    /// The robot stopped by itself (a robot fault).
    Robot,
}

impl StopMode {
    /// `"end"`, `"path"`, `"joints"` or `"robot"`.
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::End => "end",
            Self::Path => "path",
            Self::Joints => "joints",
            Self::Robot => "robot",
        }
    }
}

/// Why a run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum StopReason {
    /// The path's last point was reached and the motion came to rest.
    Finished,
    /// The motion did not come to rest within [`RunOptions::max_settle_s`] after the end.
    NotSettled,
    /// The stop flag was raised (Ctrl-C, or `stop_at_s`); the motion came to rest.
    Interrupted,
    /// Live offsets stopped arriving; the motion came to rest.
    OffsetsLost {
        /// Silence when the stop began, seconds.
        silent_s: f64,
    },
    /// The compensator faulted; the paper compensator took over and the motion came to rest
    /// along the path.
    Compensator(Error),
    /// The robot reported an error (in words); it stops by itself.
    Robot(String),
    /// The force loop asked for a stop (the ceiling, the surface out of range, force samples
    /// lost); the motion came to rest along the path.
    Force(ForceStop),
    /// The clearance guard stopped the motion ([`RunOptions::guard`]): a negative margin
    /// without `braked`, the motion to a command could not be certified to keep the clearance
    /// (or the self-collision margin) and the motion came to rest along the path; with
    /// `braked` (the strict guard, [`RunOptions::guard_strict`]), a command (the motion to it,
    /// or the brake box around it) could not be certified, so it was not sent and every joint
    /// braked from the last certified command; a margin >= 0 without `braked` (strict guard),
    /// less than two brakes' room was left and the motion came to rest along the path.
    Clearance {
        /// When, seconds.
        at_s: f64,
        /// The certified margin then, metres (negative when `braked`).
        margin_m: f64,
        /// Every joint braked (the stop left the path).
        braked: bool,
    },
    /// A plan read through a window of layers
    /// ([`flexpath_core::plan::StreamedPlan`]) did not have enough of the path ahead read in
    /// time, or its file could not be read again unchanged (the plan source says why: its
    /// `window_fault`); the motion came to rest along the path on the layers it had.
    PlanWindow {
        /// When, seconds.
        at_s: f64,
    },
    /// The robot link went silent for longer than [`RunOptions::max_link_gap_s`] by the
    /// robot's count (lost state packets) or [`RunOptions::max_state_interval_s`] by the clock
    /// (a stall); the motion came to rest along the path.
    RobotLink {
        /// When the late state arrived, seconds.
        at_s: f64,
        /// The gap, seconds.
        gap_s: f64,
        /// Measured by the wall clock (the robot's count said less).
        by_clock: bool,
    },
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Finished => write!(f, "finished the path and came to rest"),
            Self::NotSettled => write!(f, "did not come to rest after the path's end"),
            Self::Interrupted => write!(f, "stop requested (Ctrl-C): came to rest"),
            Self::OffsetsLost { silent_s } => write!(
                f,
                "offsets stopped arriving ({:.0} ms without one): came to rest",
                silent_s * 1e3
            ),
            Self::Compensator(e) => write!(f, "compensator fault ({e}): came to rest"),
            Self::Robot(e) => write!(f, "robot error: {e}"),
            Self::Force(e) => write!(f, "{e}: came to rest along the path"),
            Self::Clearance {
                at_s,
                margin_m,
                braked: true,
            } => write!(
                f,
                "the command at {at_s:.3} s could not be certified to keep the clearance (short by {:.1} mm, or a self-collision): not sent, every joint braked from the last certified command",
                -margin_m * 1e3
            ),
            Self::Clearance {
                at_s,
                margin_m,
                braked: false,
            } if *margin_m < 0.0 => write!(
                f,
                "the motion to the command at {at_s:.3} s could not be certified to keep the clearance (short by {:.1} mm, or a self-collision): came to rest along the path",
                -margin_m * 1e3
            ),
            Self::Clearance {
                at_s,
                margin_m,
                braked: false,
            } => write!(
                f,
                "at {at_s:.3} s the certified clearance margin ({:.1} mm) was less than two joint brakes need (strict guard): came to rest along the path",
                margin_m * 1e3
            ),
            Self::PlanWindow { at_s } => write!(
                f,
                "the plan's window of layers was not read ahead in time, or its file changed or \
                 could not be read again (at {at_s:.3} s): came to rest along the path"
            ),
            Self::RobotLink {
                at_s,
                gap_s,
                by_clock,
            } => write!(
                f,
                "the robot link was silent for {:.0} ms (at {at_s:.3} s; {}): came to rest along the path",
                gap_s * 1e3,
                if *by_clock {
                    "a state came late, by the clock"
                } else {
                    "states lost, by the robot's count"
                }
            ),
        }
    }
}

/// What a run did.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOutcome {
    /// Every cycle, in order.
    pub log: Vec<CycleLog>,
    /// Why it ended.
    pub stop: StopReason,
    /// Offsets clamped.
    pub clamps: u64,
    /// Offsets held.
    pub holds: u64,
    /// Cycles whose command broke any limit.
    pub violation_cycles: u64,
    /// Cycles whose manifold interpolation fell back.
    pub manifold_fallbacks: u64,
    /// How far the reference went from the joint interpolation between the nodes, largest over
    /// the joints (see [`Executor::node_deviation_max_rad`]), rad.
    pub node_deviation_max_rad: f64,
    /// Time the stop began (the request), seconds, for runs that did not finish the path.
    pub braking_from_s: Option<f64>,
    /// How the motion came to rest.
    pub stop_mode: StopMode,
    /// Time the motion was at rest, seconds (the last cycle).
    pub at_rest_s: f64,
    /// The longest gap between two states by the robot's count, seconds (0.001 when nothing
    /// was lost).
    pub longest_gap_s: f64,
    /// The longest time between two states by the wall clock, seconds (0 where not measured:
    /// a simulation).
    pub longest_state_interval_s: f64,
    /// Cycles the robot reported as lost (a state arriving more than 1 ms after the last):
    /// the loop steps through them and sends the newest command.
    pub lost_cycles: u64,
    /// With the clearance guard: the smallest certified margin of the commands it let
    /// through (of the motion to each, and of the joint brake's box around it), metres.
    /// A brake it started is certified by the box of the last of them.
    pub guard_margin_m: Option<f64>,
}

/// The state of the command stream as the robot sees it (backward differences), which is
/// where braking must start from: a generator's internal acceleration (Ruckig's, say) can
/// differ from the differenced one.
fn stream_state(monitor: &CommandMonitor) -> Command {
    let d = monitor.last();
    Command {
        q: d.q,
        qd: d.qd,
        qdd: d.qdd,
    }
}

/// States a motion answers with the start position before the plan begins (at rest).
pub const START_HOLD_CYCLES: u32 = 5;

/// Cycles reserved in the log for braking to rest.
const BRAKE_RESERVE: u64 = 3000;

/// The 1 kHz loop's state between cycles: [`run`] drives it against a [`RobotIo`], and it can
/// be driven one cycle at a time by code that talks to its own robot or simulator (the
/// Python package's executor does). Built once; a cycle allocates nothing.
#[derive(Debug, Clone)]
pub struct Cycler {
    /// The robot's full limits: what the command monitor checks.
    limits: JointLimits,
    /// The compensator's working limits: what the fallback and the brake keep.
    working: JointLimits,
    monitor: CommandMonitor,
    settle_cycles: u64,
    timeout_cycles: u64,
    stop_at_cycle: Option<u64>,
    violation_cycles: u64,
    cycle: u64,
    after_end: u64,
    /// Some(reason) once a stop has been requested (along the path or braking every joint).
    stopping: Option<StopReason>,
    mode: StopMode,
    stopping_cycles: u64,
    braking_from_s: Option<f64>,
    brake_cmd: Command,
    /// Takes over if the compensator faults (built here, before the loop: nothing is allocated
    /// per cycle).
    fallback: PaperCompensator,
    fallback_active: bool,
    /// The clearance guard, its last command and that command's margin.
    guard: Option<std::sync::Arc<flexpath_core::collision::Checker>>,
    guard_prev: Option<(Joints, f64)>,
    guard_strict: bool,
    /// The smallest certified margin of the commands the guard let through (the motion to
    /// each and the brake box around it), metres.
    guard_margin_m: f64,
    /// The offset commanded in the last cycle, metres (shown to the offset source).
    last_offset_m: f64,
}

/// What one cycle of a [`Cycler`] commanded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleOutput {
    /// The cycle as [`run`] logs it (the command is `log.q`).
    pub log: CycleLog,
    /// The motion is at rest for good: the last command (the robot may end the motion).
    pub done: bool,
}

impl Cycler {
    /// The loop's state before the first cycle, with the stream at the compensator's current
    /// position. `limits` are the robot's full limits, which the command monitor checks; the
    /// fallback compensator and the brake keep the compensator's own working limits
    /// ([`Compensator::limits`]), so one margin setting covers every stage that shapes the
    /// motion.
    pub fn new(limits: &JointLimits, compensator: &dyn Compensator, options: &RunOptions) -> Self {
        let q0 = compensator.current().q;
        let working = *compensator.limits();
        Self {
            limits: *limits,
            working,
            monitor: CommandMonitor::new(*limits, q0),
            settle_cycles: (options.max_settle_s / CYCLE_S) as u64,
            timeout_cycles: (options.offset_timeout_s / CYCLE_S).ceil() as u64,
            stop_at_cycle: options
                .stop_at_s
                .filter(|t| t.is_finite())
                .map(|t| (t.max(0.0) / CYCLE_S).round() as u64),
            violation_cycles: 0,
            cycle: 0,
            after_end: 0,
            stopping: None,
            mode: StopMode::End,
            stopping_cycles: 0,
            braking_from_s: None,
            brake_cmd: Command::default(),
            fallback: PaperCompensator::new(&working, q0).tracking(TRACKING_HORIZON_S),
            fallback_active: false,
            guard: options.guard.clone(),
            guard_prev: None,
            guard_strict: options.guard_strict,
            guard_margin_m: f64::INFINITY,
            last_offset_m: f64::NAN,
        }
    }

    /// Starts the command stream at rest at `q_commanded` (where the robot's stream stands:
    /// a robot holding still between motions may have moved its `q_d` a little since the
    /// compensator was made).
    pub fn begin(&mut self, compensator: &mut dyn Compensator, q_commanded: Joints) {
        compensator.reset_at_rest(q_commanded);
        self.monitor = CommandMonitor::new(self.limits, q_commanded);
    }

    /// The last commanded position, rad.
    pub fn last_q(&self) -> Joints {
        self.monitor.last().q
    }

    /// Time of the cycles run so far, seconds.
    pub fn time_s(&self) -> f64 {
        self.cycle as f64 * CYCLE_S
    }

    /// Cycles run so far.
    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// How the motion is coming (or came) to rest.
    pub fn stop_mode(&self) -> StopMode {
        self.mode
    }

    /// Cycles reserved for a run's log: the path, settling and braking.
    pub fn log_capacity<P: PlanSource>(&self, exec: &Executor<P>) -> usize {
        log_capacity(exec, self.settle_cycles)
    }

    /// One 1 ms cycle: takes the newest offset from `offsets`, steps the executor and the
    /// compensator (or the fallback, or the brake), checks the clearance and the command stream
    /// and returns the command. `stop` raised requests a stop along the path; the robot's
    /// `state` is shown to the offset source (its wrench) and logged. Never allocates.
    pub fn cycle<P: PlanSource>(
        &mut self,
        exec: &mut Executor<P>,
        compensator: &mut dyn Compensator,
        offsets: &mut dyn OffsetSource,
        stop: &AtomicBool,
        state: &RobotState,
    ) -> CycleOutput {
        let limits = &self.working;
        let t = Instant::now();
        let cycle = self.cycle;
        if self.last_offset_m.is_nan() {
            self.last_offset_m = exec.plan().grid.offset_m(0);
        }
        offsets.observe(&Observation {
            cycle,
            normal: exec.normal(),
            offset_m: self.last_offset_m,
            wrench: state.wrench,
            normal_force_n: None,
        });
        let offset = offsets.poll(exec.point(), cycle);
        if self.stopping.is_none() {
            let asked = stop.load(Ordering::Relaxed) || self.stop_at_cycle == Some(cycle);
            if asked {
                self.stopping = Some(StopReason::Interrupted);
            } else if let Some(s) = offsets.silent_cycles(cycle) {
                if s > self.timeout_cycles {
                    self.stopping = Some(StopReason::OffsetsLost {
                        silent_s: s as f64 * CYCLE_S,
                    });
                }
            }
            if self.stopping.is_none() {
                self.stopping = offsets.stop_request();
            }
            if self.stopping.is_some() {
                // Along the path: the path rate decelerates to rest (or the end ramp, already
                // under way, finishes), the offset is held.
                exec.request_stop();
                self.mode = StopMode::Path;
                self.braking_from_s = Some(cycle as f64 * CYCLE_S);
            }
        }
        let tick = exec.step(if self.stopping.is_some() {
            Offset::Missing
        } else {
            offset
        });
        if exec.window_lost() && self.stopping.is_none() {
            // A streamed plan's window fell behind or its file failed: the executor has begun
            // a stop along the path on the layers it still holds.
            self.stopping = Some(StopReason::PlanWindow {
                at_s: cycle as f64 * CYCLE_S,
            });
            self.mode = StopMode::Path;
            self.braking_from_s = Some(cycle as f64 * CYCLE_S);
        }
        let cmd = if self.mode == StopMode::Joints {
            self.brake_cmd = brake(&self.brake_cmd, limits);
            self.brake_cmd
        } else {
            let active: &mut dyn Compensator = if self.fallback_active {
                &mut self.fallback
            } else {
                &mut *compensator
            };
            match active.update(&tick) {
                Ok(c) => c,
                Err(e) if !self.fallback_active => {
                    // The compensator faulted: the paper compensator (which cannot fault)
                    // takes over from the stream as the robot sees it, and the path rate
                    // comes to rest along the path.
                    self.stopping.get_or_insert(StopReason::Compensator(e));
                    self.braking_from_s.get_or_insert(cycle as f64 * CYCLE_S);
                    exec.request_stop();
                    self.mode = StopMode::Path;
                    self.fallback.take_over(&stream_state(&self.monitor));
                    self.fallback_active = true;
                    match self.fallback.update(&tick) {
                        Ok(c) => c,
                        Err(_) => {
                            self.mode = StopMode::Joints;
                            self.brake_cmd = brake(&stream_state(&self.monitor), limits);
                            self.brake_cmd
                        }
                    }
                }
                Err(e) => {
                    // Without a compensator the path cannot be followed: brake every joint.
                    self.stopping.get_or_insert(StopReason::Compensator(e));
                    self.mode = StopMode::Joints;
                    self.braking_from_s.get_or_insert(cycle as f64 * CYCLE_S);
                    self.brake_cmd = brake(&stream_state(&self.monitor), limits);
                    self.brake_cmd
                }
            }
        };
        let mut cmd = cmd;
        if let (Some(g), false, None) = (&self.guard, self.guard_strict, &self.stopping) {
            // The command and the straight motion to it from the last one: certified with the
            // bound of COLLISION.md section 5 (the robot interpolates between commands; at
            // most 1 ms of joint travel).
            let margin = g.margin(&g.record(&cmd.q));
            let certified = match self.guard_prev {
                Some((pq, pm)) => g.segment_margin(&pq, pm, &cmd.q, margin),
                None => margin,
            };
            self.guard_prev = Some((cmd.q, margin));
            self.guard_margin_m = self.guard_margin_m.min(certified);
            if certified < 0.0 {
                self.stopping = Some(StopReason::Clearance {
                    at_s: cycle as f64 * CYCLE_S,
                    margin_m: certified,
                    braked: false,
                });
                exec.request_stop();
                if self.mode != StopMode::Joints {
                    self.mode = StopMode::Path;
                }
                self.braking_from_s = Some(cycle as f64 * CYCLE_S);
            }
        } else if let (Some(g), true) = (
            &self.guard,
            self.guard_strict && matches!(self.mode, StopMode::End | StopMode::Path),
        ) {
            // Every command sent keeps a certified way to rest: the straight motion to it from
            // the last one (at most 1 ms of joint travel) is certified with the bound of
            // COLLISION.md section 5, and so is the box around it that the joint brake from it
            // cannot leave (`brake_interval_rad`, from the stream state it would leave). A command
            // that fails either is not sent: every joint brakes from the last command instead,
            // whose box was certified, so the brake keeps the clearance too. Long before that,
            // when less than a second brake's room is left, a stop along the path is requested
            // (its commands are checked the same way).
            let rec = g.record(&cmd.q);
            let margin = g.margin(&rec);
            let certified = match self.guard_prev {
                Some((pq, pm)) => g.segment_margin(&pq, pm, &cmd.q, margin),
                None => margin,
            };
            let last = self.monitor.last();
            let mut next = Command {
                q: cmd.q,
                ..Command::default()
            };
            for c in 0..7 {
                next.qd[c] = (cmd.q[c] - last.q[c]) / CYCLE_S;
                next.qdd[c] = (next.qd[c] - last.qd[c]) / CYCLE_S;
            }
            // The box's centre has its own record (the brake moves each joint one way,
            // mostly: the box is half as wide about its centre as about the command).
            let (lo, hi) = brake_interval_rad(&next, limits);
            let centre: Joints = std::array::from_fn(|c| cmd.q[c] + 0.5 * (lo[c] + hi[c]));
            let half: Joints = std::array::from_fn(|c| 0.5 * (hi[c] - lo[c]));
            let moving = half.iter().any(|h| *h > 0.0);
            let rec_centre = if moving { g.record(&centre) } else { rec };
            let box_margin = g.box_margin(&rec_centre, &half);
            let at_s = cycle as f64 * CYCLE_S;
            if certified < 0.0 || box_margin < 0.0 {
                // A stop along the path under way for another reason becomes this brake.
                if !matches!(
                    self.stopping,
                    Some(StopReason::Clearance { braked: true, .. })
                ) {
                    self.stopping = Some(StopReason::Clearance {
                        at_s,
                        margin_m: certified.min(box_margin),
                        braked: true,
                    });
                }
                exec.request_stop();
                self.mode = StopMode::Joints;
                self.braking_from_s.get_or_insert(at_s);
                self.brake_cmd = brake(&stream_state(&self.monitor), limits);
                cmd = self.brake_cmd;
            } else {
                self.guard_prev = Some((cmd.q, margin));
                self.guard_margin_m = self.guard_margin_m.min(certified.min(box_margin));
                // Two brakes' room: the box twice as wide about the same centre.
                let twice: Joints = std::array::from_fn(|c| 2.0 * half[c]);
                if self.stopping.is_none() && g.box_margin(&rec_centre, &twice) < 0.0 {
                    self.stopping = Some(StopReason::Clearance {
                        at_s,
                        margin_m: box_margin,
                        braked: false,
                    });
                    exec.request_stop();
                    self.mode = StopMode::Path;
                    self.braking_from_s = Some(at_s);
                }
            }
        }
        let d = self.monitor.push(&cmd.q);
        let compute_ns = t.elapsed().as_nanos().min(u128::from(u32::MAX)) as u32;
        self.cycle += 1;
        self.violation_cycles += u64::from(d.any_violation());
        self.last_offset_m = tick.offset_m;
        let force = offsets.force_status();
        let log = CycleLog {
            t_s: self.cycle as f64 * CYCLE_S,
            q: cmd.q,
            q_measured: state.q_measured,
            force_n: force.map_or(f64::NAN, |f| f.force_n),
            force_target_n: force.map_or(f64::NAN, |f| f.target_n),
            contact: force.is_some_and(|f| f.contact),
            force_true_n: state.tissue.map_or(f64::NAN, |t| t.force_n),
            surface_m: state.tissue.map_or(f64::NAN, |t| t.surface_m),
            qd: d.qd,
            qdd: d.qdd,
            qddd: d.qddd,
            q_ref: tick.q_ref,
            s_s: tick.s_s,
            rate: tick.rate,
            point: tick.point,
            offset_index: tick.offset_index,
            offset_m: tick.offset_m,
            clamped: tick.clamped,
            held: tick.held,
            violation: d.any_violation(),
            compute_ns,
        };
        let stream_rest =
            d.qd.iter().all(|v| v.abs() < 1e-6) && d.qdd.iter().all(|v| v.abs() < 1e-3);
        if self.mode == StopMode::Joints {
            let done = stream_rest && self.brake_cmd.qd.iter().all(|v| v.abs() < 1e-9);
            return CycleOutput { log, done };
        }
        let active_rest = if self.fallback_active {
            self.fallback.at_rest(&tick.target)
        } else {
            compensator.at_rest(&tick.target)
        };
        if tick.at_rest() && active_rest && stream_rest {
            return CycleOutput { log, done: true };
        }
        // Bounded waits: after the end, or after a stop request, the motion must come to rest
        // in time; otherwise every joint is braked.
        let waited = if self.stopping.is_some() {
            self.stopping_cycles += 1;
            self.stopping_cycles
        } else if tick.finished {
            self.after_end += 1;
            self.after_end
        } else {
            0
        };
        if waited > self.settle_cycles {
            if self.stopping.is_none() {
                self.stopping = Some(StopReason::NotSettled);
            }
            self.mode = StopMode::Joints;
            self.brake_cmd = stream_state(&self.monitor);
        }
        CycleOutput { log, done: false }
    }

    /// Why the motion ended, once a cycle returned `done`.
    pub fn finish_reason(&mut self) -> StopReason {
        self.stopping.take().unwrap_or(StopReason::Finished)
    }

    /// The robot faulted: the run ends at once with `message`.
    pub fn robot_fault(&mut self, message: String) -> StopReason {
        self.mode = StopMode::Robot;
        StopReason::Robot(message)
    }

    /// The run's outcome after it ended with `stop`.
    pub fn outcome<P: PlanSource>(
        &self,
        exec: &Executor<P>,
        log: Vec<CycleLog>,
        stop: StopReason,
        lost_cycles: u64,
        (longest_gap_s, longest_state_interval_s): (f64, f64),
    ) -> RunOutcome {
        RunOutcome {
            log,
            stop,
            clamps: exec.clamp_count(),
            holds: exec.hold_count(),
            violation_cycles: self.violation_cycles,
            manifold_fallbacks: exec.manifold_fallbacks(),
            node_deviation_max_rad: exec.node_deviation_max_rad(),
            braking_from_s: self.braking_from_s,
            stop_mode: self.mode,
            at_rest_s: self.cycle as f64 * CYCLE_S,
            lost_cycles,
            longest_gap_s,
            longest_state_interval_s,
            guard_margin_m: (self.guard.is_some() && self.guard_margin_m.is_finite())
                .then_some(self.guard_margin_m),
        }
    }

    /// Requests a stop along the path for `reason` (unless a stop is already under way): the
    /// path rate decelerates to rest, the offset is held.
    pub fn stop_along_path<P: PlanSource>(&mut self, exec: &mut Executor<P>, reason: StopReason) {
        if self.stopping.is_some() {
            return;
        }
        self.stopping = Some(reason);
        exec.request_stop();
        if self.mode != StopMode::Joints {
            self.mode = StopMode::Path;
        }
        self.braking_from_s = Some(self.cycle as f64 * CYCLE_S);
    }
}

/// Cycles reserved for a run's log: the path, settling (`settle_cycles`, twice) and braking.
fn log_capacity<P: PlanSource>(exec: &Executor<P>, settle_cycles: u64) -> usize {
    (exec.path_cycles() + 2 * settle_cycles + BRAKE_RESERVE) as usize
}

/// Runs the plan behind `exec` on `robot`; see the module documentation. The outcome holds
/// every cycle's row ([`RunOutcome::log`], reserved up front); [`run_logged`] hands them on
/// instead.
pub fn run<R: RobotIo, P: PlanSource>(
    exec: &mut Executor<P>,
    limits: &JointLimits,
    compensator: &mut dyn Compensator,
    robot: &mut R,
    offsets: &mut dyn OffsetSource,
    stop: &AtomicBool,
    options: &RunOptions,
) -> RunOutcome {
    let settle_cycles = (options.max_settle_s / CYCLE_S) as u64;
    let mut log = Vec::with_capacity(log_capacity(exec, settle_cycles));
    let mut out = run_logged(
        exec,
        limits,
        compensator,
        robot,
        offsets,
        stop,
        options,
        &mut |row| {
            if log.len() < log.capacity() {
                log.push(*row);
            }
        },
    );
    out.log = log;
    out
}

/// [`run`] that hands every cycle's row to `sink` as it is made and keeps none
/// ([`RunOutcome::log`] is empty): a simulation whose log goes to a file as it runs, so that
/// its memory does not grow with the path. The loop allocates nothing itself; what `sink`
/// does is its own (on a real robot it must not wait: use a [`LogTap`] for that).
#[allow(clippy::too_many_arguments)]
pub fn run_logged<R: RobotIo, P: PlanSource>(
    exec: &mut Executor<P>,
    limits: &JointLimits,
    compensator: &mut dyn Compensator,
    robot: &mut R,
    offsets: &mut dyn OffsetSource,
    stop: &AtomicBool,
    options: &RunOptions,
    sink: &mut dyn FnMut(&CycleLog),
) -> RunOutcome {
    // The stream continues from the compensator's state (on a robot: its last commanded
    // position, which can differ a little from the plan's start).
    let mut cycler = Cycler::new(limits, compensator, options);
    let mut lost_cycles = 0u64;
    let mut longest = (0.0f64, 0.0f64);
    let mut hold = START_HOLD_CYCLES;
    let stop_reason: StopReason = 'run: loop {
        let state = match robot.read() {
            Ok(s) => s,
            Err(e) => break 'run cycler.robot_fault(e.to_string()),
        };
        if hold > 0 {
            // Answer the motion's first states with the position the robot's stream stands
            // at: a motion starts at rest where the robot is (the robot takes its first
            // command as the start).
            if hold == START_HOLD_CYCLES {
                cycler.begin(compensator, state.q_commanded);
            }
            hold -= 1;
            if let Err(e) = robot.write(&cycler.last_q(), false) {
                break 'run cycler.robot_fault(e.to_string());
            }
            continue;
        }
        let mut done = false;
        lost_cycles += u64::from(state.period_cycles.max(1) - 1);
        let gap_s = f64::from(state.period_cycles.max(1)) * CYCLE_S;
        longest.0 = longest.0.max(gap_s);
        longest.1 = longest.1.max(state.since_last_s);
        if gap_s > options.max_link_gap_s || state.since_last_s > options.max_state_interval_s {
            let by_clock = gap_s <= options.max_link_gap_s;
            cycler.stop_along_path(
                exec,
                StopReason::RobotLink {
                    at_s: cycler.time_s(),
                    gap_s: if by_clock { state.since_last_s } else { gap_s },
                    by_clock,
                },
            );
        }
        let mut last_q = cycler.last_q();
        for _ in 0..state.period_cycles.max(1) {
            let out = cycler.cycle(exec, compensator, offsets, stop, &state);
            sink(&out.log);
            if let Some(tap) = &options.tap {
                tap.push(out.log);
            }
            last_q = out.log.q;
            if out.done {
                done = true;
                break;
            }
        }
        if let Err(e) = robot.write(&last_q, done) {
            break 'run cycler.robot_fault(e.to_string());
        }
        if done {
            break 'run cycler.finish_reason();
        }
    };
    cycler.outcome(exec, Vec::new(), stop_reason, lost_cycles, longest)
}
