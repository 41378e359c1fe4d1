//! Motion compensation: from the executor's reference to a command stream whose velocity,
//! acceleration and jerk stay inside the robot's limits (DESIGN.md section 6).

use flexpath_core::robot::JointLimits;
use flexpath_core::Joints;
use ruckig::{ControlInterface, InputParameter, OutputParameter, Result as RuckigResult, Ruckig};

use crate::executor::Tick;
use crate::jerk::{accel_window, joint_step, limited_step};
use crate::{Error, CYCLE_S};

/// Fraction of each limit the compensators aim for, so that rounding never crosses the limit.
pub const LIMIT_USE: f64 = 0.995;

/// Fraction of the acceleration and jerk limits Ruckig plans with (see
/// [`RuckigCompensator`]).
pub const RUCKIG_LIMIT_USE: f64 = 0.97;

/// Error time constant of [`PaperCompensator::tracking`] (and of the Ruckig compensator's
/// position correction) that flexpath uses with the manifold interpolation, seconds.
pub const TRACKING_HORIZON_S: f64 = 0.03;

/// The tracking law hands back from its robust form to the linear one once the linear law's
/// goal is feasible and the command is this close to the reference, rad (and rad/s below).
const RELOCK_RAD: f64 = 1e-5;
const RELOCK_RAD_S: f64 = 1e-3;

/// Time constant of the final approach after the last sampling point, seconds.
pub const SETTLE_S: f64 = 0.05;

/// A commanded joint state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    /// Position, rad.
    pub q: Joints,
    /// Velocity, rad/s.
    pub qd: Joints,
    /// Acceleration, rad/s^2.
    pub qdd: Joints,
}

/// Turns the executor's reference into limit-respecting commands, one 1 ms cycle at a time.
pub trait Compensator {
    /// The command for this cycle. Called once per cycle, after [`crate::executor::Executor::step`].
    ///
    /// # Errors
    /// A fault of the underlying generator ([`Error::Ruckig`]).
    fn update(&mut self, tick: &Tick) -> Result<Command, Error>;

    /// The last command (at rest at the start configuration before the first update).
    fn current(&self) -> &Command;

    /// Whether the commanded motion has come to rest at the final target.
    fn at_rest(&self, target: &Joints) -> bool {
        let c = self.current();
        (0..7).all(|j| {
            c.qd[j].abs() < 1e-6 && c.qdd[j].abs() < 1e-3 && (c.q[j] - target[j]).abs() < 1e-7
        })
    }

    /// A short name for logs (`"paper"`, `"ruckig"`).
    fn name(&self) -> &'static str;

    /// The limits it works within: the robot's, with the acceleration and jerk limits scaled
    /// by the run's `--limit-use` ([`crate::setup::working_limits`]). The fallback compensator
    /// and the brake of a [`crate::control::Cycler`] use the same ones.
    fn limits(&self) -> &JointLimits;

    /// Puts the compensator at rest at `q` (where a robot's motion actually starts: its last
    /// commanded position). Allocation-free.
    fn reset_at_rest(&mut self, q: Joints);
}

/// The velocity bounds of joint `c` at `q`: `[-v_max, v_max]`, narrowed by the robot's
/// position-dependent limits (used at [`LIMIT_USE`] of their value).
#[inline]
fn velocity_bounds(limits: &JointLimits, v_max: &Joints, c: usize, q: f64) -> (f64, f64) {
    match &limits.qd_position_based {
        None => (-v_max[c], v_max[c]),
        Some(pb) => (
            pb[c].lower_rad_s(v_max[c], q) * LIMIT_USE,
            pb[c].upper_rad_s(v_max[c], q) * LIMIT_USE,
        ),
    }
}

/// The next command of a clean stop: every joint decelerates to rest as fast as the jerk and
/// acceleration limits allow (used at [`LIMIT_USE`]), without overshooting zero velocity.
/// Pure and allocation-free; call it once per cycle, starting from the last command, until the
/// velocities are zero.
pub fn brake(cmd: &Command, limits: &JointLimits) -> Command {
    let mut next = *cmd;
    for c in 0..7 {
        let am = limits.qdd_max_rad_s2[c] * LIMIT_USE;
        let jm = limits.qddd_max_rad_s3[c] * LIMIT_USE;
        let vm = limits.qd_max_rad_s[c];
        let (v, a) = (cmd.qd[c], cmd.qdd[c]);
        let (mut a_new, mut v_new) = joint_step(v, a, 0.0, (-vm, vm), am, jm);
        // Land exactly at rest once the remaining velocity is below one cycle's change.
        if v_new.abs() < 1e-9 && a.abs() <= jm * CYCLE_S {
            v_new = 0.0;
            a_new = 0.0;
        }
        next.qdd[c] = a_new;
        next.qd[c] = v_new;
        next.q[c] = cmd.q[c] + v_new * CYCLE_S;
    }
    next
}

/// Where [`brake`], called from `cmd` until the velocities are zero, can take each joint:
/// `(lo, hi)` with `lo <= 0 <= hi`, so that every position of joint `c` while braking lies in
/// `cmd.q[c] + [lo[c], hi[c]]`, rad (an upper bound). The brake is per joint, so every command
/// of it lies in that box, and so does the straight motion between any two of them. Per
/// joint, with `A`, `J` the limits the brake uses: the velocity can first grow while the
/// acceleration is ramped down, by at most `a^2 / 2J`, to `v_peak`; the brake then takes at
/// most `(a + A) / J` to reach full deceleration and `A / J` to ramp it back, during which
/// the joint moves at most `v_peak` per second, and `v_peak^2 / 2A` at full deceleration; a
/// few cycles of the discrete law on top. That is the reach along the velocity; a joint
/// decelerating when the brake begins can cross zero velocity by `a^2 / 2J` and move back,
/// bounded the same way. Allocation-free (the clearance guard evaluates it every cycle).
pub fn brake_interval_rad(cmd: &Command, limits: &JointLimits) -> (Joints, Joints) {
    let (mut lo, mut hi) = ([0.0; 7], [0.0; 7]);
    for c in 0..7 {
        let am = limits.qdd_max_rad_s2[c] * LIMIT_USE;
        let jm = limits.qddd_max_rad_s3[c] * LIMIT_USE;
        let (v, a) = (cmd.qd[c], cmd.qdd[c]);
        if v == 0.0 && a == 0.0 {
            continue;
        }
        let dir = if v == 0.0 { a.signum() } else { v.signum() };
        let reach = |v0: f64, a_up: f64| {
            let v_peak = v0 + a_up * a_up / (2.0 * jm) + a_up * CYCLE_S;
            let ramps = (a_up + am) / jm + am / jm + 3.0 * CYCLE_S;
            v_peak * (ramps + CYCLE_S) + v_peak * v_peak / (2.0 * am)
        };
        let along = dir * a;
        let (ahead, back) = (
            reach(v.abs(), along.max(0.0)),
            reach(0.0, (-along).max(0.0)),
        );
        (lo[c], hi[c]) = if dir > 0.0 {
            (-back, ahead)
        } else {
            (-ahead, back)
        };
    }
    (lo, hi)
}

/// The paper's Algorithm 2 (DESIGN.md section 6), per joint and cycle:
/// 1. desired velocity `qd_d = (q_{i+1} - q_now) / t_r` toward the next sampling point;
/// 2. the acceleration that reaches `qd_d` without overshoot when ramped down at full jerk;
/// 3. that acceleration clipped to what the jerk limit allows this cycle, to the acceleration
///    limit, and to the *cautionary velocity*: the velocity after ramping the acceleration to
///    zero at full jerk must stay within the velocity limit, so braking can always start in
///    time;
/// 4. velocity and position integrated from it.
///
/// After the last point the target is held with `t_r = SETTLE_S` until the motion rests
/// (the smooth stop of eq. 15). The braking margins on the position limits are the
/// planner's (DESIGN.md section 6). Allocation-free.
///
/// With [`PaperCompensator::tracking`] (used with the manifold interpolation), step 1-2 become
/// a linear tracking law that passes a feasible reference through unchanged: the command is
/// the reference plus an error that decays as a critically damped second-order sequence
/// (`e_k = 2 rho e_{k-1} - rho^2 e_{k-2}`, `rho = exp(-1 ms / horizon)`), so when the command is
/// on the reference (`e = 0`) it commands exactly the reference; step 3 still clips every
/// cycle, so the limits hold whatever the reference does, and an error appears only where the
/// reference itself is not feasible.
#[derive(Debug, Clone)]
pub struct PaperCompensator {
    /// `Some((rho, horizon_s))`: track the per-cycle reference (see
    /// [`PaperCompensator::tracking`]); `None`: aim at the next sampling point (Algorithm 2).
    tracking: Option<(f64, f64)>,
    limits: JointLimits,
    v_max: Joints,
    a_max: Joints,
    j_max: Joints,
    cmd: Command,
    /// The reference of the two previous cycles.
    ref_prev: [Joints; 2],
    /// Per joint: the robust law is bringing the command back to the reference.
    recovering: [bool; 7],
}

impl PaperCompensator {
    /// A compensator at rest at `q0` with the robot's `limits`.
    pub fn new(limits: &JointLimits, q0: Joints) -> Self {
        Self {
            tracking: None,
            limits: *limits,
            v_max: limits.qd_max_rad_s.map(|v| v * LIMIT_USE),
            a_max: limits.qdd_max_rad_s2.map(|v| v * LIMIT_USE),
            j_max: limits.qddd_max_rad_s3.map(|v| v * LIMIT_USE),
            cmd: Command {
                q: q0,
                ..Command::default()
            },
            ref_prev: [q0, q0],
            recovering: [false; 7],
        }
    }

    /// Tracks the executor's per-cycle reference instead of aiming at the next sampling point:
    /// the linear law above with an error time constant of `horizon_s`, then the same jerk,
    /// acceleration and cautionary-velocity limiting. Use it with
    /// [`crate::executor::Interpolation::Manifold`].
    #[must_use]
    pub fn tracking(mut self, horizon_s: f64) -> Self {
        let h = horizon_s.max(CYCLE_S);
        self.tracking = Some(((-CYCLE_S / h).exp(), h));
        self
    }
}

impl Compensator for PaperCompensator {
    fn update(&mut self, tick: &Tick) -> Result<Command, Error> {
        let t0 = CYCLE_S;
        let t_r = if tick.at_rest() {
            SETTLE_S
        } else {
            tick.remaining_s + t0
        };
        let mut next = self.cmd;
        for c in 0..7 {
            let (q, v, a) = (self.cmd.q[c], self.cmd.qd[c], self.cmd.qdd[c]);
            let (am, jm) = (self.a_max[c], self.j_max[c]);
            // Velocity bounds here: the constant limit, or the position-dependent one.
            let (v_min, v_max) = velocity_bounds(&self.limits, &self.v_max, c, q);
            let (a_new, v_new) = match self.tracking {
                Some((rho, horizon)) => {
                    // Errors of the last two commands against their references; the command
                    // before the last is q - v t0 (the stream integrates v).
                    let e1 = q - self.ref_prev[0][c];
                    let e2 = q - v * t0 - self.ref_prev[1][c];
                    let e = 2.0 * rho * e1 - rho * rho * e2;
                    let a_lin = (tick.q_ref[c] + e - q - v * t0) / (t0 * t0);
                    let window = accel_window(v, a, (v_min, v_max), am, jm);
                    let linear_ok = window.is_some_and(|(lo, hi)| a_lin >= lo && a_lin <= hi);
                    // Back to the linear law once its goal is feasible and the error small.
                    if self.recovering[c]
                        && linear_ok
                        && e1.abs() < RELOCK_RAD
                        && (e1 - e2).abs() < RELOCK_RAD_S * t0
                    {
                        self.recovering[c] = false;
                    }
                    if linear_ok && !self.recovering[c] {
                        // Inside the window: commanded as it is.
                        (a_lin, v + a_lin * t0)
                    } else {
                        // The reference is not feasible here: the robust law of Algorithm 2
                        // (velocity toward the reference's, without overshoot) until the
                        // command is back on the reference.
                        let v_des =
                            (tick.qd_ref[c] + (tick.q_ref[c] - q) / horizon).clamp(v_min, v_max);
                        self.recovering[c] = true;
                        joint_step(v, a, v_des, (v_min, v_max), am, jm)
                    }
                }
                None => {
                    let v_des = ((tick.target[c] - q) / t_r).clamp(v_min, v_max);
                    joint_step(v, a, v_des, (v_min, v_max), am, jm)
                }
            };
            next.qdd[c] = a_new;
            next.qd[c] = v_new;
            next.q[c] = q + v_new * t0;
        }
        self.ref_prev = [tick.q_ref, self.ref_prev[0]];
        self.cmd = next;
        Ok(next)
    }

    fn current(&self) -> &Command {
        &self.cmd
    }

    fn name(&self) -> &'static str {
        "paper"
    }

    fn limits(&self) -> &JointLimits {
        &self.limits
    }

    fn reset_at_rest(&mut self, q: Joints) {
        self.cmd = Command {
            q,
            ..Command::default()
        };
        self.ref_prev = [q, q];
        self.recovering = [false; 7];
    }
}

impl PaperCompensator {
    /// Takes over a command stream in motion (another compensator faulted): continues from
    /// `stream`, the state the robot sees (position, backward-difference velocity and
    /// acceleration), with the robust law until the command is back on the reference.
    /// Allocation-free.
    pub fn take_over(&mut self, stream: &Command) {
        self.cmd = *stream;
        let before: Joints = std::array::from_fn(|c| stream.q[c] - stream.qd[c] * CYCLE_S);
        self.ref_prev = [stream.q, before];
        self.recovering = [true; 7];
    }
}

/// Jerk-limited online trajectory generation with the official `ruckig` crate, on top of a
/// pass-through of the reference.
///
/// Each cycle, if commanding the executor's reference itself keeps the stream (as the robot
/// differences it at 1 ms) within the jerk, acceleration and cautionary velocity limits, the
/// reference is commanded unchanged. Otherwise Ruckig gets the stream's state (position,
/// velocity, acceleration) as its current state and the reference's state for this cycle
/// (position, velocity and acceleration, by backward differences of the reference) as its
/// target, and the first 1 ms of the time-optimal jerk-limited motion toward it is commanded;
/// once that motion has reached the reference, the pass-through resumes. (Giving Ruckig only
/// the reference position and velocity, or only the next node, makes it trail the path: a
/// time-optimal motion to where the reference is now arrives after it has moved on.) At rest
/// the target is the reference at rest.
///
/// Allocation: the `ruckig` crate's Rust wrapper copies its outputs into three new `Vec`s on
/// every `update` that calls it; flexpath adds none (`tests/no_alloc.rs` counts them).
pub struct RuckigCompensator {
    limits: JointLimits,
    v_max: Joints,
    a_max: Joints,
    j_max: Joints,
    otg: Ruckig,
    input: InputParameter,
    output: OutputParameter,
    cmd: Command,
    /// The stream's last two positions before the last command.
    q_prev: [Joints; 2],
    /// Ruckig made the last command: its own (continuous) velocity and acceleration continue.
    continuing: bool,
    cycle: u64,
    ruckig_cycles: u64,
}

impl std::fmt::Debug for RuckigCompensator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RuckigCompensator")
            .field("cmd", &self.cmd)
            .field("ruckig_cycles", &self.ruckig_cycles)
            .finish()
    }
}

impl RuckigCompensator {
    /// A compensator at rest at `q0` with the robot's `limits`.
    pub fn new(limits: &JointLimits, q0: Joints) -> Self {
        let mut input = InputParameter::new(7);
        // Ruckig plans in continuous time; the robot differences the samples. A little margin
        // keeps the differenced stream inside the limits across re-plans.
        input.max_velocity = limits.qd_max_rad_s.map(|v| v * LIMIT_USE).to_vec();
        input.max_acceleration = limits.qdd_max_rad_s2.map(|v| v * RUCKIG_LIMIT_USE).to_vec();
        input.max_jerk = limits
            .qddd_max_rad_s3
            .map(|v| v * RUCKIG_LIMIT_USE)
            .to_vec();
        input.current_position = q0.to_vec();
        input.target_position = q0.to_vec();
        Self {
            limits: *limits,
            v_max: limits.qd_max_rad_s.map(|v| v * LIMIT_USE),
            a_max: limits.qdd_max_rad_s2.map(|v| v * LIMIT_USE),
            j_max: limits.qddd_max_rad_s3.map(|v| v * LIMIT_USE),
            otg: Ruckig::new_direct(7, CYCLE_S),
            input,
            output: OutputParameter::new_direct(7),
            cmd: Command {
                q: q0,
                ..Command::default()
            },
            q_prev: [q0, q0],
            continuing: false,
            cycle: 0,
            ruckig_cycles: 0,
        }
    }

    /// Cycles in which Ruckig, not the pass-through, made the command.
    pub fn ruckig_cycles(&self) -> u64 {
        self.ruckig_cycles
    }

    /// The stream's state as the robot differences it.
    fn stream_state(&self, c: usize) -> (f64, f64, f64) {
        let t0 = CYCLE_S;
        let q = self.cmd.q[c];
        let v = (q - self.q_prev[0][c]) / t0;
        let v_before = (self.q_prev[0][c] - self.q_prev[1][c]) / t0;
        (q, v, (v - v_before) / t0)
    }

    /// Commands `q` (the stream's next position), keeping the differenced state.
    fn command(&mut self, q: &Joints) {
        let t0 = CYCLE_S;
        let mut next = Command::default();
        for c in 0..7 {
            let v = (q[c] - self.cmd.q[c]) / t0;
            let v_before = (self.cmd.q[c] - self.q_prev[0][c]) / t0;
            next.q[c] = q[c];
            next.qd[c] = v;
            next.qdd[c] = (v - v_before) / t0;
        }
        self.q_prev = [self.cmd.q, self.q_prev[0]];
        self.cmd = next;
    }
}

impl Compensator for RuckigCompensator {
    fn update(&mut self, tick: &Tick) -> Result<Command, Error> {
        self.cycle += 1;
        let t0 = CYCLE_S;
        let target = if tick.at_rest() {
            tick.target
        } else {
            tick.q_ref
        };
        // Pass-through when the reference itself is feasible from the stream's state.
        let feasible = (0..7).all(|c| {
            let (q, v, a) = self.stream_state(c);
            let (lo, hi) = velocity_bounds(&self.limits, &self.v_max, c, q);
            let a_ref = ((target[c] - q) / t0 - v) / t0;
            accel_window(v, a, (lo, hi), self.a_max[c], self.j_max[c])
                .is_some_and(|(l, h)| a_ref >= l && a_ref <= h)
        });
        let feasible = feasible && !(tick.at_rest() && self.continuing);
        if feasible {
            self.command(&target);
            self.continuing = false;
            return Ok(self.cmd);
        }
        self.ruckig_cycles += 1;
        if self.continuing {
            // Ruckig's own state of its last output (what it planned from).
            self.input.current_position.copy_from_slice(&self.cmd.q);
            self.input
                .current_velocity
                .copy_from_slice(&self.output.new_velocity[..7]);
            self.input
                .current_acceleration
                .copy_from_slice(&self.output.new_acceleration[..7]);
        } else {
            // Entering from the pass-through: a continuous state consistent with the stream's
            // samples (backward differences lag the continuous velocity by half a cycle).
            for c in 0..7 {
                let (q, v, a) = self.stream_state(c);
                let a = a.clamp(-self.a_max[c], self.a_max[c]);
                self.input.current_position[c] = q;
                self.input.current_velocity[c] = v + 0.5 * a * CYCLE_S;
                self.input.current_acceleration[c] = a;
            }
        }
        self.input.target_position.copy_from_slice(&target);
        // Ruckig's velocity interface: reach the reference's velocity corrected by the position
        // error over the tracking horizon (and the reference's acceleration), time-synchronized
        // over the joints, jerk-limited; at rest, the position interface to the rest target.
        self.input.control_interface = if tick.at_rest() {
            ControlInterface::Position
        } else {
            ControlInterface::Velocity
        };
        if tick.at_rest() {
            self.input.target_velocity.fill(0.0);
            self.input.target_acceleration.fill(0.0);
        } else {
            for c in 0..7 {
                let q = self.input.current_position[c];
                let v_des = tick.qd_ref[c] + (target[c] - q) / TRACKING_HORIZON_S;
                // The DP may use the full velocity limit; Ruckig refuses targets above its own.
                let vm = self.input.max_velocity[c] * (1.0 - 1e-9);
                let v = v_des.clamp(-vm, vm);
                self.input.target_velocity[c] = v;
                // A target state Ruckig accepts: its acceleration can be ramped to zero within
                // the jerk limit before the velocity limit is reached.
                let am = self.input.max_acceleration[c] * (1.0 - 1e-9);
                let room = (0.98 * vm - v.abs()).max(0.0);
                let a_ok = (2.0 * self.input.max_jerk[c] * room).sqrt().min(am);
                self.input.target_acceleration[c] = tick.qdd_ref[c].clamp(-a_ok, a_ok);
            }
        }
        if self.limits.qd_position_based.is_some() {
            // The crate's Rust API has one symmetric velocity limit per joint: use the
            // position-dependent bound in the direction the joint is asked to move.
            for c in 0..7 {
                let (lo, hi) = velocity_bounds(&self.limits, &self.v_max, c, self.cmd.q[c]);
                let toward = self.input.target_position[c] - self.cmd.q[c];
                let bound = if toward >= 0.0 { hi } else { -lo };
                self.input.max_velocity[c] = bound.max(1e-6);
                let vm = self.input.max_velocity[c] * (1.0 - 1e-9);
                self.input.target_velocity[c] = self.input.target_velocity[c].clamp(-vm, vm);
                let cur = self.input.current_velocity[c];
                self.input.current_velocity[c] = cur.clamp(-vm, vm);
            }
        }
        match self.otg.update(&mut self.input, &mut self.output) {
            RuckigResult::Working | RuckigResult::Finished => {}
            other => {
                let code = other as i32;
                return Err(Error::Ruckig {
                    code,
                    cycle: self.cycle,
                });
            }
        }
        // The robot differences the samples: keep them inside the limits whatever the
        // continuous plan's sampling does (the same window as the pass-through); where this
        // changes Ruckig's output, the next cycle starts Ruckig again from the stream.
        let t0 = CYCLE_S;
        let mut q = [0.0; 7];
        let mut clipped = false;
        for c in 0..7 {
            let (q0, v, a) = self.stream_state(c);
            let (lo, hi) = velocity_bounds(&self.limits, &self.v_max, c, q0);
            let a_out = ((self.output.new_position[c] - q0) / t0 - v) / t0;
            let (a_new, v_new) = limited_step(v, a, a_out, (lo, hi), self.a_max[c], self.j_max[c]);
            clipped |= a_new != a_out;
            q[c] = if a_new == a_out {
                self.output.new_position[c]
            } else {
                q0 + v_new * t0
            };
        }
        self.command(&q);
        self.continuing = !clipped;
        Ok(self.cmd)
    }

    fn current(&self) -> &Command {
        &self.cmd
    }

    fn name(&self) -> &'static str {
        "ruckig"
    }

    fn limits(&self) -> &JointLimits {
        &self.limits
    }

    fn reset_at_rest(&mut self, q: Joints) {
        self.cmd = Command {
            q,
            ..Command::default()
        };
        self.q_prev = [q, q];
        self.continuing = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexpath_core::RobotModel;
    use rand::{Rng, SeedableRng};

    #[test]
    fn the_brake_stays_within_its_interval_and_the_interval_is_not_far_beyond_it() {
        let limits = *RobotModel::panda().limits();
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let (mut ratio_sum, mut counted) = (0.0, 0u32);
        let runs = 3000;
        for run in 0..runs {
            // Every kind of state: at full speed, accelerating, decelerating, at rest.
            let cmd = Command {
                q: [0.0; 7],
                qd: std::array::from_fn(|c| {
                    let v = limits.qd_max_rad_s[c];
                    match run % 4 {
                        0 => rng.random_range(-v..=v),
                        1 => rng.random_range(-0.01..=0.01),
                        2 => v * if rng.random_bool(0.5) { 1.0 } else { -1.0 },
                        _ => 0.0,
                    }
                }),
                qdd: std::array::from_fn(|c| {
                    let a = limits.qdd_max_rad_s2[c] * LIMIT_USE;
                    rng.random_range(-a..=a)
                }),
            };
            let (lo, hi) = brake_interval_rad(&cmd, &limits);
            let (mut low, mut high) = ([0.0f64; 7], [0.0f64; 7]);
            let mut b = cmd;
            for _ in 0..5000 {
                b = brake(&b, &limits);
                for c in 0..7 {
                    low[c] = low[c].min(b.q[c] - cmd.q[c]);
                    high[c] = high[c].max(b.q[c] - cmd.q[c]);
                }
                if b.qd.iter().all(|v| *v == 0.0) {
                    break;
                }
            }
            assert!(b.qd.iter().all(|v| *v == 0.0), "the brake did not end");
            for c in 0..7 {
                assert!(
                    low[c] >= lo[c] - 1e-12 && high[c] <= hi[c] + 1e-12,
                    "joint {c}: moved over [{}, {}], outside [{}, {}], from v {} a {}",
                    low[c],
                    high[c],
                    lo[c],
                    hi[c],
                    cmd.qd[c],
                    cmd.qdd[c]
                );
                let (moved, bound) = (high[c] - low[c], hi[c] - lo[c]);
                if moved > 1e-3 {
                    ratio_sum += bound / moved;
                    counted += 1;
                }
            }
        }
        // A bound much wider than the brake would make the guard stop for nothing.
        let mean = ratio_sum / f64::from(counted);
        assert!(
            counted > 10_000 && mean < 1.4,
            "bound / actual {mean} on average"
        );
    }
}
