//! The baseline that fails: an online Cartesian pose follower standing in for Franka's
//! built-in Cartesian pose generator (closed firmware, so not reproducible exactly).
//!
//! At 1 kHz, damped-least-squares differential IK on the 6x7 Jacobian from the current joints
//! toward the next pose of the (adjusted) path, with no look-ahead, optionally with a
//! joint-centring null-space term. The command stream is checked as libfranka checks it; the
//! run stops at the first cycle that would break a position, velocity, acceleration or jerk
//! limit, and says when, where along the path, which joint and which limit.

use flexpath_core::kinematics::{tool_jacobian, Jacobian};
use flexpath_core::nalgebra::{Matrix6, SVector, UnitQuaternion, Vector3, Vector6};
use flexpath_core::plan::{Plan, PlanHead, PlanSource};
use flexpath_core::{Joints, RobotModel};

use crate::control::CycleLog;
use crate::executor::Offset;
use crate::monitor::CommandMonitor;
use crate::CYCLE_S;

/// The null-space term of the follower.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NullSpace {
    /// Minimum-norm joint velocities only.
    None,
    /// Pull every joint toward the middle of its range with this gain (1/s).
    Center {
        /// Gain, 1/s.
        gain: f64,
    },
}

/// Settings of the baseline follower.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaselineConfig {
    /// Factor >= 1 that slows the path (2 = half speed).
    pub time_scale: f64,
    /// The path is entered with its speed ramped up smoothly over this time (seconds of
    /// path time; 0 = start at full speed, as the paper's first attempt).
    pub ramp_s: f64,
    /// Damping of the least-squares inverse (metres / radians).
    pub damping: f64,
    /// Gain of the pose-error feedback, 1/s.
    pub gain: f64,
    /// Null-space term.
    pub nullspace: NullSpace,
}

impl Default for BaselineConfig {
    fn default() -> Self {
        Self {
            time_scale: 1.0,
            ramp_s: 0.0,
            damping: 0.01,
            gain: 20.0,
            nullspace: NullSpace::None,
        }
    }
}

/// Which limit stopped the follower.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitKind {
    /// Joint position.
    Position,
    /// Joint velocity.
    Velocity,
    /// Joint acceleration.
    Acceleration,
    /// Joint jerk.
    Jerk,
}

impl std::fmt::Display for LimitKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Position => "position",
            Self::Velocity => "velocity",
            Self::Acceleration => "acceleration",
            Self::Jerk => "jerk",
        })
    }
}

/// Where and why the follower stopped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopReport {
    /// Time since the start, seconds.
    pub t_s: f64,
    /// Fraction of the path's duration reached, `[0, 1]`.
    pub path_fraction: f64,
    /// The joint (1-based).
    pub joint: usize,
    /// The limit broken first (position before velocity before acceleration before jerk).
    pub limit: LimitKind,
}

/// What the baseline did.
#[derive(Debug, Clone, PartialEq)]
pub struct BaselineResult {
    /// Every cycle up to the stop (the breaking command is not included).
    pub log: Vec<CycleLog>,
    /// The target position of each logged cycle (the adjusted path at the follower's path
    /// time), metres.
    pub target_m: Vec<Vector3<f64>>,
    /// The first limit it would have broken, or `None` if it reached the end.
    pub stop: Option<StopReport>,
}

impl BaselineResult {
    /// The run as a [`crate::sim::RunResult`], for the same CSV, summary and figures as a plan
    /// execution (no offsets clamped or held; a stop is the first limit it would break).
    pub fn to_run(&self) -> crate::sim::RunResult {
        crate::sim::RunResult {
            log: self.log.clone(),
            finished: self.stop.is_none(),
            clamps: 0,
            holds: 0,
            violation_cycles: 0,
            fault: None,
            manifold_fallbacks: 0,
            node_deviation_max_rad: 0.0,
            stop_reason: match &self.stop {
                None => "reached the end of the path".into(),
                Some(s) => format!(
                    "stopped at t = {:.3} s: joint {} would break its {} limit",
                    s.t_s, s.joint, s.limit
                ),
            },
            stop_mode: crate::control::StopMode::End,
            stop_requested_s: None,
            at_rest_s: self.log.last().map_or(0.0, |c| c.t_s),
            guard_margin_m: None,
        }
    }
}

/// Path time for wall time `t` with speed ramped in over `ramp` (smoothstep of the speed).
fn path_time(t: f64, ramp: f64) -> f64 {
    if ramp <= 0.0 {
        return t;
    }
    if t >= ramp {
        // Distance covered during the ramp is ramp / 2 (average speed one half).
        return t - 0.5 * ramp;
    }
    // Speed s(u) = 3u^2 - 2u^3 with u = t / ramp; its integral is ramp (u^3 - u^4 / 2).
    let u = t / ramp;
    ramp * (u * u * u - 0.5 * u * u * u * u)
}

/// The target pose at path time `tau`: nominal path interpolated plus the offset (one per
/// sampling point, metres) interpolated along the interpolated normal.
fn target(plan: &PlanHead, offsets_m: &[f64], tau: f64) -> (Vector3<f64>, UnitQuaternion<f64>) {
    let n = plan.n();
    let dt = plan.grid.dt_s;
    let x = (tau / dt).clamp(0.0, n as f64);
    let i = (x.floor() as usize).min(n.saturating_sub(1));
    let u = x - i as f64;
    let (a, b) = (&plan.path[i], &plan.path[i + 1]);
    let (p, nrm) = a.lerp_position_normal(b, u);
    let y = offsets_m[i] * (1.0 - u) + offsets_m[i + 1] * u;
    let qa = UnitQuaternion::from_rotation_matrix(&a.base_from_target.rotation);
    let qb = UnitQuaternion::from_rotation_matrix(&b.base_from_target.rotation);
    (p + nrm * y, qa.slerp(&qb, u))
}

/// Offsets per sampling point in metres (index 0 is the start, at offset 0); missing or
/// non-finite ones hold the previous value.
fn offsets_in_metres(plan: &PlanHead, offsets: &[Offset]) -> Vec<f64> {
    let mut out = Vec::with_capacity(plan.path.len());
    let mut y = plan.grid.offset_m(0);
    out.push(y);
    for i in 0..plan.n() {
        match offsets.get(i).copied().unwrap_or(Offset::Missing) {
            Offset::Index(k) => y = plan.grid.offset_m(k.clamp(-plan.o(), plan.o())),
            Offset::Metres(v) if v.is_finite() => {
                y = v.clamp(plan.grid.offset_min_m, plan.grid.offset_max_m)
            }
            _ => {}
        }
        out.push(y);
    }
    out
}

/// Runs the follower along `plan`'s path (and offsets) from the plan's start configuration.
pub fn run_baseline(
    model: &RobotModel,
    plan: &Plan,
    offsets: &[Offset],
    cfg: &BaselineConfig,
) -> BaselineResult {
    run_baseline_from(
        model,
        plan.head(),
        plan.nodes[plan.start as usize].q,
        offsets,
        cfg,
    )
}

/// [`run_baseline`] from `q0` (the plan's start configuration) with only the plan's head:
/// the follower needs the path and the offset grid, not the nodes (a plan file read through a
/// window needs only its start node).
pub fn run_baseline_from(
    model: &RobotModel,
    plan: &PlanHead,
    q0: flexpath_core::Joints,
    offsets: &[Offset],
    cfg: &BaselineConfig,
) -> BaselineResult {
    let limits = model.limits();
    let ys = offsets_in_metres(plan, offsets);
    let duration = plan.path[plan.n()].t_s;
    let scale = cfg.time_scale.max(1.0);
    let wall_end = scale * (duration + 0.5 * cfg.ramp_s.max(0.0));
    let cycles = (wall_end / CYCLE_S).round() as u64;
    let mut monitor = CommandMonitor::new(*limits, q0);
    let mut q = q0;
    let mut log = Vec::with_capacity(cycles as usize);
    let mut target_m = Vec::with_capacity(cycles as usize);
    let mid: Joints = std::array::from_fn(|c| 0.5 * (limits.q_min_rad[c] + limits.q_max_rad[c]));
    for cycle in 1..=cycles {
        let t = cycle as f64 * CYCLE_S;
        let tau = path_time(t / scale, cfg.ramp_s);
        let tau_prev = path_time((t - CYCLE_S) / scale, cfg.ramp_s);
        let (p_goal, r_goal) = target(plan, &ys, tau);
        let (p_prev, r_prev) = target(plan, &ys, tau_prev);
        let (pose, j): (_, Jacobian) = tool_jacobian(model, &q);
        let r_now = UnitQuaternion::from_rotation_matrix(&pose.rotation);
        // Feedforward twist of the target plus feedback on the pose error.
        let v_ff = (p_goal - p_prev) / CYCLE_S;
        let w_ff = (r_goal * r_prev.inverse()).scaled_axis() / CYCLE_S;
        let e_p = p_goal - pose.translation.vector;
        let e_r = (r_goal * r_now.inverse()).scaled_axis();
        let twist = Vector6::new(
            v_ff.x + cfg.gain * e_p.x,
            v_ff.y + cfg.gain * e_p.y,
            v_ff.z + cfg.gain * e_p.z,
            w_ff.x + cfg.gain * e_r.x,
            w_ff.y + cfg.gain * e_r.y,
            w_ff.z + cfg.gain * e_r.z,
        );
        let jjt: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * cfg.damping * cfg.damping;
        let Some(chol) = jjt.cholesky() else {
            break;
        };
        let qd_task: SVector<f64, 7> = j.transpose() * chol.solve(&twist);
        let mut qd: SVector<f64, 7> = qd_task;
        if let NullSpace::Center { gain } = cfg.nullspace {
            // Ramped in with the path speed, so that it does not jump at the start either.
            let ramp = (tau - tau_prev) / (CYCLE_S / scale);
            let z: SVector<f64, 7> = SVector::from_fn(|c, _| -gain * ramp * (q[c] - mid[c]));
            // Projector I - J^T (J J^T + l^2)^-1 J.
            let jz = chol.solve(&(j * z));
            let proj: SVector<f64, 7> = z - j.transpose() * jz;
            qd += proj;
        }
        let mut q_new = q;
        for c in 0..7 {
            q_new[c] += qd[c] * CYCLE_S;
        }
        let d = monitor.push(&q_new);
        if d.any_violation() {
            let (mask, limit) = if d.q_violation != 0 {
                (d.q_violation, LimitKind::Position)
            } else if d.qd_violation != 0 {
                (d.qd_violation, LimitKind::Velocity)
            } else if d.qdd_violation != 0 {
                (d.qdd_violation, LimitKind::Acceleration)
            } else {
                (d.qddd_violation, LimitKind::Jerk)
            };
            return BaselineResult {
                log,
                target_m,
                stop: Some(StopReport {
                    t_s: t,
                    path_fraction: (tau / duration).clamp(0.0, 1.0),
                    joint: mask.trailing_zeros() as usize + 1,
                    limit,
                }),
            };
        }
        q = q_new;
        target_m.push(p_goal);
        log.push(CycleLog {
            t_s: t,
            q,
            q_measured: q,
            qd: d.qd,
            qdd: d.qdd,
            qddd: d.qddd,
            q_ref: q,
            s_s: tau,
            rate: (tau - tau_prev) / CYCLE_S,
            point: ((tau / plan.grid.dt_s).floor() as u32).min(plan.n() as u32),
            offset_index: 0,
            offset_m: 0.0,
            clamped: false,
            held: false,
            violation: false,
            compute_ns: 0,
            force_n: f64::NAN,
            force_target_n: f64::NAN,
            contact: false,
            force_true_n: f64::NAN,
            surface_m: f64::NAN,
        });
    }
    BaselineResult {
        log,
        target_m,
        stop: None,
    }
}

/// The Cartesian error of every logged cycle of a baseline run (against its own target).
pub fn baseline_errors(
    model: &RobotModel,
    result: &BaselineResult,
) -> Vec<(Vector3<f64>, Vector3<f64>)> {
    result
        .log
        .iter()
        .zip(&result.target_m)
        .map(|(c, t)| {
            (
                flexpath_core::kinematics::fk_tool(model, &c.q)
                    .translation
                    .vector,
                *t,
            )
        })
        .collect()
}
