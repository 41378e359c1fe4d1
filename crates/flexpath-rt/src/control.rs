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

use flexpath_core::robot::JointLimits;
use flexpath_core::Joints;

use crate::compensation::{brake, Command, Compensator, PaperCompensator, TRACKING_HORIZON_S};
use crate::executor::{Executor, Offset};
use crate::monitor::CommandMonitor;
use crate::sim::{CycleLog, MAX_SETTLE_S};
use crate::{Error, CYCLE_S};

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
        Ok(RobotState {
            q_measured: self.q,
            q_commanded: self.q,
            period_cycles: 1,
        })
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
    /// ([`StopReason::Clearance`]).
    pub guard: Option<std::sync::Arc<flexpath_core::collision::Checker>>,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            offset_timeout_s: 0.1,
            max_settle_s: MAX_SETTLE_S,
            stop_at_s: None,
            guard: None,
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
    /// A command, or the motion to it from the last one, could not be certified to keep the
    /// clearance (or the self-collision margin); the motion came to rest along the path.
    Clearance {
        /// When, seconds.
        at_s: f64,
        /// The smallest margin over the required distances then (negative), metres.
        margin_m: f64,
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
            Self::Clearance { at_s, margin_m } => write!(
                f,
                "the motion to the command at {at_s:.3} s could not be certified to keep the clearance (short by {:.1} mm, or a self-collision): came to rest along the path",
                -margin_m * 1e3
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
    /// Cycles the robot reported as lost (a state arriving more than 1 ms after the last):
    /// the loop steps through them and sends the newest command.
    pub lost_cycles: u64,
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

/// Runs the plan behind `exec` on `robot`; see the module documentation.
pub fn run<R: RobotIo>(
    exec: &mut Executor<'_>,
    limits: &JointLimits,
    compensator: &mut dyn Compensator,
    robot: &mut R,
    offsets: &mut dyn OffsetSource,
    stop: &AtomicBool,
    options: &RunOptions,
) -> RunOutcome {
    // The stream continues from the compensator's state (on a robot: its last commanded
    // position, which can differ a little from the plan's start).
    let mut monitor = CommandMonitor::new(*limits, compensator.current().q);
    let settle_cycles = (options.max_settle_s / CYCLE_S) as u64;
    let timeout_cycles = (options.offset_timeout_s / CYCLE_S).ceil() as u64;
    let stop_at_cycle = options
        .stop_at_s
        .filter(|t| t.is_finite())
        .map(|t| (t.max(0.0) / CYCLE_S).round() as u64);
    let mut log =
        Vec::with_capacity((exec.path_cycles() + 2 * settle_cycles + BRAKE_RESERVE) as usize);
    let mut violation_cycles = 0u64;
    let mut cycle = 0u64;
    let mut after_end = 0u64;
    // Some(reason) once a stop has been requested (along the path or braking every joint).
    let mut stopping: Option<StopReason> = None;
    let mut mode = StopMode::End;
    let mut stopping_cycles = 0u64;
    let mut braking_from_s = None;
    let mut brake_cmd = Command::default();
    let mut lost_cycles = 0u64;
    let mut hold = START_HOLD_CYCLES;
    // Takes over if the compensator faults (built here, before the loop: nothing is allocated
    // per cycle).
    let mut fallback =
        PaperCompensator::new(limits, compensator.current().q).tracking(TRACKING_HORIZON_S);
    let mut fallback_active = false;
    // The clearance guard's last command and its margin.
    let mut guard_prev: Option<(Joints, f64)> = None;
    let outcome_stop: StopReason = 'run: loop {
        let state = match robot.read() {
            Ok(s) => s,
            Err(e) => {
                mode = StopMode::Robot;
                break 'run StopReason::Robot(e.to_string());
            }
        };
        if hold > 0 {
            // Continue exactly from where the robot's stream stands (a robot holding still
            // between motions may have moved its q_d a little since the compensator was made),
            // and answer the motion's first states with that position itself: a motion starts
            // at rest where the robot is (the robot takes its first command as the start).
            if hold == START_HOLD_CYCLES {
                compensator.reset_at_rest(state.q_commanded);
                monitor = CommandMonitor::new(*limits, state.q_commanded);
            }
            hold -= 1;
            let q = monitor.last().q;
            if let Err(e) = robot.write(&q, false) {
                mode = StopMode::Robot;
                break 'run StopReason::Robot(e.to_string());
            }
            continue;
        }
        let mut done = false;
        lost_cycles += u64::from(state.period_cycles.max(1) - 1);
        let mut last_q = monitor.last().q;
        for _ in 0..state.period_cycles.max(1) {
            let t = Instant::now();
            let offset = offsets.poll(exec.point(), cycle);
            if stopping.is_none() {
                let asked = stop.load(Ordering::Relaxed) || stop_at_cycle == Some(cycle);
                if asked {
                    stopping = Some(StopReason::Interrupted);
                } else if let Some(s) = offsets.silent_cycles(cycle) {
                    if s > timeout_cycles {
                        stopping = Some(StopReason::OffsetsLost {
                            silent_s: s as f64 * CYCLE_S,
                        });
                    }
                }
                if stopping.is_some() {
                    // Along the path: the path rate decelerates to rest (or the end ramp,
                    // already under way, finishes), the offset is held.
                    exec.request_stop();
                    mode = StopMode::Path;
                    braking_from_s = Some(cycle as f64 * CYCLE_S);
                }
            }
            let tick = exec.step(if stopping.is_some() {
                Offset::Missing
            } else {
                offset
            });
            let cmd = if mode == StopMode::Joints {
                brake_cmd = brake(&brake_cmd, limits);
                brake_cmd
            } else {
                let active: &mut dyn Compensator = if fallback_active {
                    &mut fallback
                } else {
                    &mut *compensator
                };
                match active.update(&tick) {
                    Ok(c) => c,
                    Err(e) if !fallback_active => {
                        // The compensator faulted: the paper compensator (which cannot fault)
                        // takes over from the stream as the robot sees it, and the path rate
                        // comes to rest along the path.
                        stopping.get_or_insert(StopReason::Compensator(e));
                        braking_from_s.get_or_insert(cycle as f64 * CYCLE_S);
                        exec.request_stop();
                        mode = StopMode::Path;
                        fallback.take_over(&stream_state(&monitor));
                        fallback_active = true;
                        match fallback.update(&tick) {
                            Ok(c) => c,
                            Err(_) => {
                                mode = StopMode::Joints;
                                brake_cmd = brake(&stream_state(&monitor), limits);
                                brake_cmd
                            }
                        }
                    }
                    Err(e) => {
                        // Without a compensator the path cannot be followed: brake every joint.
                        stopping.get_or_insert(StopReason::Compensator(e));
                        mode = StopMode::Joints;
                        braking_from_s.get_or_insert(cycle as f64 * CYCLE_S);
                        brake_cmd = brake(&stream_state(&monitor), limits);
                        brake_cmd
                    }
                }
            };
            if let (Some(g), None) = (&options.guard, &stopping) {
                // The command and the straight motion to it from the last one: certified
                // with the bound of COLLISION.md section 5 (the robot interpolates between
                // commands; at most 1 ms of joint travel).
                let margin = g.margin(&g.record(&cmd.q));
                let certified = match guard_prev {
                    Some((pq, pm)) => g.segment_margin(&pq, pm, &cmd.q, margin),
                    None => margin,
                };
                guard_prev = Some((cmd.q, margin));
                if certified < 0.0 {
                    stopping = Some(StopReason::Clearance {
                        at_s: cycle as f64 * CYCLE_S,
                        margin_m: certified,
                    });
                    exec.request_stop();
                    if mode != StopMode::Joints {
                        mode = StopMode::Path;
                    }
                    braking_from_s = Some(cycle as f64 * CYCLE_S);
                }
            }
            let d = monitor.push(&cmd.q);
            let compute_ns = t.elapsed().as_nanos().min(u128::from(u32::MAX)) as u32;
            cycle += 1;
            violation_cycles += u64::from(d.any_violation());
            if log.len() < log.capacity() {
                log.push(CycleLog {
                    t_s: cycle as f64 * CYCLE_S,
                    q: cmd.q,
                    q_measured: state.q_measured,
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
                });
            }
            last_q = cmd.q;
            let stream_rest =
                d.qd.iter().all(|v| v.abs() < 1e-6) && d.qdd.iter().all(|v| v.abs() < 1e-3);
            if mode == StopMode::Joints {
                if stream_rest && brake_cmd.qd.iter().all(|v| v.abs() < 1e-9) {
                    done = true;
                    break;
                }
                continue;
            }
            let active_rest = if fallback_active {
                fallback.at_rest(&tick.target)
            } else {
                compensator.at_rest(&tick.target)
            };
            if tick.at_rest() && active_rest && stream_rest {
                done = true;
                break;
            }
            // Bounded waits: after the end, or after a stop request, the motion must come to
            // rest in time; otherwise every joint is braked.
            let waited = if stopping.is_some() {
                stopping_cycles += 1;
                stopping_cycles
            } else if tick.finished {
                after_end += 1;
                after_end
            } else {
                0
            };
            if waited > settle_cycles {
                if stopping.is_none() {
                    stopping = Some(StopReason::NotSettled);
                }
                mode = StopMode::Joints;
                brake_cmd = stream_state(&monitor);
            }
        }
        if let Err(e) = robot.write(&last_q, done) {
            mode = StopMode::Robot;
            break 'run StopReason::Robot(e.to_string());
        }
        if done {
            break 'run stopping.take().unwrap_or(StopReason::Finished);
        }
    };
    RunOutcome {
        log,
        stop: outcome_stop,
        clamps: exec.clamp_count(),
        holds: exec.hold_count(),
        violation_cycles,
        manifold_fallbacks: exec.manifold_fallbacks(),
        node_deviation_max_rad: exec.node_deviation_max_rad(),
        braking_from_s,
        stop_mode: mode,
        at_rest_s: cycle as f64 * CYCLE_S,
        lost_cycles,
    }
}
