//! # flexpath-franka
//!
//! flexpath on a Franka arm (FR3 over FCI v10, Panda / FER over FCI v5), through the pure-Rust
//! FCI client [`franka`] (the `franka-rs` crate). The control loop is flexpath-rt's
//! [`flexpath_rt::control::run`], the same one `flexpath simulate` uses; this crate only
//! implements [`RobotIo`] over an FCI joint-position motion and adds the slow, jerk-limited
//! move to a plan's start.
//!
//! Safety is the robot's and the user's: the robot's own reflexes stay active, flexpath's
//! commands stay inside the robot's limits as libfranka checks them, and every way a run can
//! end (finished, Ctrl-C, lost offsets, a fault) ends at rest or with the robot's own stop.

use std::sync::atomic::{AtomicBool, Ordering};

use flexpath_core::robot::JointLimits;
use flexpath_core::Joints;
use flexpath_rt::compensation::{brake, Command, Compensator, PaperCompensator};
use flexpath_rt::control::{self, OffsetSource, RobotIo, RobotState, RunOptions, RunOutcome};
use flexpath_rt::executor::{Executor, Tick};
use franka::{FciVersion, FrankaError, JointPositions, MoveControllerMode, RealtimeConfig, Robot};

/// What can go wrong talking to the arm.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The robot or the connection reported an error (libfranka's words).
    #[error("robot: {0}")]
    Franka(#[from] FrankaError),
    /// The plan was made for another robot.
    #[error("the plan was made for robot `{planned}`, but the arm at {address} is a `{connected}` (FCI v{version}): plan again with --robot {connected}")]
    WrongRobot {
        /// The plan's robot.
        planned: String,
        /// The connected robot's model name.
        connected: &'static str,
        /// The address.
        address: String,
        /// The FCI version it speaks.
        version: u16,
    },
    /// The move to the start was interrupted (Ctrl-C); the arm was braked to rest.
    #[error("the move to the start was interrupted; the arm is at rest")]
    Interrupted,
}

/// A connected arm.
pub struct Arm {
    robot: Robot,
    address: String,
}

impl std::fmt::Debug for Arm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Arm")
            .field("address", &self.address)
            .field("model", &self.model_name())
            .finish()
    }
}

/// The arm's joint state outside a motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    /// Measured joint positions, rad.
    pub q: Joints,
    /// The last commanded joint positions, rad.
    pub q_d: Joints,
}

/// What a move to the start did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveReport {
    /// Duration, seconds.
    pub duration_s: f64,
    /// Largest joint distance covered, rad.
    pub distance_rad: f64,
}

impl Arm {
    /// Connects to the arm at `address` (a host name or IP; FCI port 1337). `realtime`:
    /// require a real-time scheduling priority for the control thread, as libfranka does by
    /// default (turn it off only for simulators).
    ///
    /// # Errors
    /// [`Error::Franka`] if the connection or the version handshake fails.
    pub fn connect(address: &str, realtime: bool) -> Result<Self, Error> {
        let config = if realtime {
            RealtimeConfig::Enforce
        } else {
            RealtimeConfig::Ignore
        };
        Ok(Self {
            robot: Robot::new(address, config)?,
            address: address.to_string(),
        })
    }

    /// flexpath's name of the connected model: `fr3` (FCI v10) or `panda` (FCI v5).
    pub fn model_name(&self) -> &'static str {
        match self.robot.fci_version() {
            FciVersion::V5 => "panda",
            _ => "fr3",
        }
    }

    /// Refuses a plan made for another robot than the connected one.
    ///
    /// # Errors
    /// [`Error::WrongRobot`].
    pub fn check_plan_robot(&self, planned: &str) -> Result<(), Error> {
        let connected = self.model_name();
        let same = planned == connected || (planned == "fer" && connected == "panda");
        if same {
            Ok(())
        } else {
            Err(Error::WrongRobot {
                planned: planned.to_string(),
                connected,
                address: self.address.clone(),
                version: self.robot.server_version(),
            })
        }
    }

    /// The current joint state.
    ///
    /// # Errors
    /// [`Error::Franka`].
    pub fn state(&self) -> Result<ArmState, Error> {
        let s = self.robot.read_once()?;
        Ok(ArmState { q: s.q, q_d: s.q_d })
    }

    /// The mean of `samples` readings of the estimated external force (`O_F_ext_hat_K`, base
    /// frame, N), read outside a motion: the tare of force following, taken with the probe in
    /// free air.
    ///
    /// # Errors
    /// [`Error::Franka`]; [`Error::Interrupted`] if `stop` is raised.
    pub fn mean_external_force(&self, samples: u32, stop: &AtomicBool) -> Result<[f64; 3], Error> {
        let mut sum = [0.0; 3];
        let n = samples.max(1);
        for _ in 0..n {
            if stop.load(Ordering::Relaxed) {
                return Err(Error::Interrupted);
            }
            let s = self.robot.read_once()?;
            for c in 0..3 {
                sum[c] += s.O_F_ext_hat_K[c];
            }
        }
        Ok(sum.map(|v| v / f64::from(n)))
    }

    /// Sets the robot's collision reflex above force following's ceiling `max_n`, so that the
    /// loop's own ceiling acts first and the reflex is the outer layer: Cartesian forces shown
    /// as contact above `max_n + 5` N and stopping the robot above `max(2 max_n, max_n + 25)`
    /// N; joint torques likewise above `max_n + 20` / `2 max_n + 40` Nm (a probe force acts on
    /// the joints with a lever below 1 m). Returns the two force thresholds.
    ///
    /// # Errors
    /// [`Error::Franka`] if the robot refuses the command.
    pub fn set_force_reflex(&self, max_n: f64) -> Result<(f64, f64), Error> {
        let (lower, upper) = (max_n + 5.0, (2.0 * max_n).max(max_n + 25.0));
        self.robot.set_collision_behavior_simple(
            [max_n + 20.0; 7],
            [2.0 * max_n + 40.0; 7],
            [lower; 6],
            [upper; 6],
        )?;
        Ok((lower, upper))
    }

    /// Moves to `goal` slowly: jerk-limited, with the velocity, acceleration and jerk limits
    /// of `limits` scaled by `speed_fraction` (the paper compensator's law, allocation-free),
    /// starting from the last commanded position. Brakes to rest and returns
    /// [`Error::Interrupted`] if `stop` is raised.
    ///
    /// # Errors
    /// [`Error::Franka`] on a robot fault, [`Error::Interrupted`].
    pub fn move_to(
        &self,
        goal: Joints,
        limits: &JointLimits,
        speed_fraction: f64,
        stop: &AtomicBool,
    ) -> Result<MoveReport, Error> {
        let slow = scaled_limits(limits, speed_fraction.clamp(1e-3, 1.0));
        let tick = Tick::rest_at(goal);
        let mut motion = self
            .robot
            .start_joint_position_control(MoveControllerMode::JointImpedance)?;
        // Start from the robot's commanded position as the motion sees it.
        let start = motion.read_once()?.0.q_d;
        let distance_rad = (0..7)
            .map(|c| (goal[c] - start[c]).abs())
            .fold(0.0, f64::max);
        let mut comp = PaperCompensator::new(&slow, start);
        // The first commands are the start itself (the robot takes the first as the motion's
        // start at rest).
        motion.write_once(&JointPositions::new(start), None)?;
        for _ in 1..flexpath_rt::control::START_HOLD_CYCLES {
            motion.read_once()?;
            motion.write_once(&JointPositions::new(start), None)?;
        }
        let mut cycles = 0u64;
        let mut braking: Option<Command> = None;
        loop {
            let (_state, period) = motion.read_once()?;
            let steps = (period.as_secs_f64() * 1e3).round().max(1.0) as u64;
            let mut cmd = *comp.current();
            let mut done = false;
            for _ in 0..steps {
                cycles += 1;
                if braking.is_none() && stop.load(Ordering::Relaxed) {
                    braking = Some(cmd);
                }
                match &mut braking {
                    Some(b) => {
                        *b = brake(b, &slow);
                        cmd = *b;
                        done = b.qd.iter().all(|v| *v == 0.0);
                    }
                    None => {
                        // The paper compensator has no failure mode.
                        cmd = comp.update(&tick).unwrap_or(cmd);
                        done = comp.at_rest(&goal);
                    }
                }
                if done {
                    break;
                }
            }
            let mut out = JointPositions::new(cmd.q);
            out.motion_finished = done;
            motion.write_once(&out, None)?;
            if done {
                break;
            }
        }
        if braking.is_some() {
            return Err(Error::Interrupted);
        }
        Ok(MoveReport {
            duration_s: cycles as f64 * 1e-3,
            distance_rad,
        })
    }

    /// Runs a plan (its executor and compensator built by the caller, at the plan's start)
    /// in one FCI joint-position motion: [`flexpath_rt::control::run_logged`] with this arm as
    /// the robot. A fault of the robot ends the run with its error in words
    /// ([`flexpath_rt::control::StopReason::Robot`]).
    ///
    /// The outcome keeps no log ([`RunOutcome::log`] is empty), so that memory does not grow
    /// with the scan: every cycle's row goes to [`RunOptions::tap`], without waiting, for a
    /// writer thread to keep.
    ///
    /// # Errors
    /// [`Error::Franka`] if the motion cannot be started.
    pub fn run<P: flexpath_core::plan::PlanSource>(
        &self,
        exec: &mut Executor<P>,
        limits: &JointLimits,
        compensator: &mut dyn Compensator,
        offsets: &mut dyn OffsetSource,
        stop: &AtomicBool,
        options: &RunOptions,
    ) -> Result<RunOutcome, Error> {
        let motion = self
            .robot
            .start_joint_position_control(MoveControllerMode::JointImpedance)?;
        let mut io = FciIo {
            motion,
            last_read: None,
        };
        Ok(control::run_logged(
            exec,
            limits,
            compensator,
            &mut io,
            offsets,
            stop,
            options,
            &mut |_| {},
        ))
    }
}

/// `limits` with velocity, acceleration and jerk scaled by `f` (position-dependent velocity
/// limits too).
pub fn scaled_limits(limits: &JointLimits, f: f64) -> JointLimits {
    JointLimits {
        qd_max_rad_s: limits.qd_max_rad_s.map(|v| v * f),
        qdd_max_rad_s2: limits.qdd_max_rad_s2.map(|v| v * f),
        qddd_max_rad_s3: limits.qddd_max_rad_s3.map(|v| v * f),
        qd_position_based: limits.qd_position_based.map(|pb| pb.map(|p| p.scaled(f))),
        ..*limits
    }
}

/// An FCI joint-position motion as a [`RobotIo`].
struct FciIo<'a> {
    motion: franka::ActiveMotionGenerator<'a, JointPositions>,
    /// When the previous state arrived (the wall-clock gap of [`RobotState::since_last_s`]).
    last_read: Option<std::time::Instant>,
}

impl RobotIo for FciIo<'_> {
    type Error = FrankaError;

    fn read(&mut self) -> Result<RobotState, FrankaError> {
        let (state, period) = self.motion.read_once()?;
        let now = std::time::Instant::now();
        let since_last_s = self
            .last_read
            .replace(now)
            .map_or(0.0, |t| now.duration_since(t).as_secs_f64());
        Ok(RobotState {
            q_measured: state.q,
            q_commanded: state.q_d,
            // Zero on the first read; more than one after lost packets.
            period_cycles: (period.as_secs_f64() * 1e3).round().max(1.0) as u32,
            since_last_s,
            // The estimated external wrench at the stiffness frame K, base frame.
            wrench: Some(state.O_F_ext_hat_K),
            tissue: None,
        })
    }

    fn write(&mut self, q: &Joints, finished: bool) -> Result<(), FrankaError> {
        let mut out = JointPositions::new(*q);
        out.motion_finished = finished;
        self.motion.write_once(&out, None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexpath_core::RobotModel;

    /// flexpath's FR3 curves against franka-rs's port of libfranka's hard-coded
    /// `computeUpperLimitsJointVelocity` / `computeLowerLimitsJointVelocity` (which subtract a
    /// 1e-3 rad/s tolerance): a reference nobody here wrote.
    #[test]
    fn fr3_velocity_limits_match_libfranka() {
        let l = *RobotModel::fr3().limits();
        let pb = l
            .qd_position_based
            .expect("the FR3 has position-based limits");
        for i in 0..=1000 {
            let u = i as f64 / 1000.0;
            let q: Joints = std::array::from_fn(|c| {
                pb[c].q_lower_rad + u * (pb[c].q_upper_rad - pb[c].q_lower_rad)
            });
            let up = franka::compute_upper_limits_joint_velocity(&q);
            let lo = franka::compute_lower_limits_joint_velocity(&q);
            for c in 0..7 {
                let tol = franka::JOINT_VELOCITY_LIMITS_TOLERANCE[c];
                assert!(
                    (l.qd_upper_rad_s(c, q[c]) - tol - up[c]).abs() < 1e-12,
                    "joint {} at {}: {} vs {}",
                    c + 1,
                    q[c],
                    l.qd_upper_rad_s(c, q[c]),
                    up[c]
                );
                assert!(
                    (l.qd_lower_rad_s(c, q[c]) + tol - lo[c]).abs() < 1e-12,
                    "joint {} at {}",
                    c + 1,
                    q[c]
                );
            }
        }
        // The FR3's acceleration and jerk limits as libfranka checks them.
        for c in 0..7 {
            assert!((l.qdd_max_rad_s2[c] - franka::MAX_JOINT_ACCELERATION[c]).abs() < 2e-3);
            assert!((l.qddd_max_rad_s3[c] - franka::MAX_JOINT_JERK[c]).abs() < 2e-3);
        }
    }
}
