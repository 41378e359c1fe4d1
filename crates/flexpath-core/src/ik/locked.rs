//! The locked-joint solver: one joint of a 7R arm is the redundancy parameter, and the
//! remaining 6R chain is solved in closed form from its geometry by Paden-Kahan subproblems
//! ([`super::subproblem`]), after IK-Geo (Elias and Wen, Mechanism and Machine Theory 209,
//! 2025; `shared/ARMS-MORE.md` section 2.2).
//!
//! **The chain.** The arm is taken in product-of-exponentials form at `q = 0`: joint `i`
//! turns about the line through the point `o_i` along the unit axis `h_i` (both in the base
//! frame), and the target frame (the tool if the model has one, else the flange) sits at
//! `T_home`. Then `T(q) = G_1(q_1) ... G_7(q_7) T_home`, `G_i` the rotation about joint `i`'s
//! line. Locking joint `L` at `theta` moves `G_L(theta)` to the right: the joints after `L`
//! and `T_home` are carried by `G_L(theta)`, and a 6R chain remains.
//!
//! **The family.** Two shapes of the 6R chain have a closed form here (IK-Geo's "spherical,
//! two intersecting", forward and reversed):
//!
//! - *forward*: its joints 1 and 2 intersect at `P`, joints 4, 5, 6 meet at the wrist point
//!   `W` (the KUKA LBR iiwa / Med with q3 locked; Kinova Gen3 with q1..q4 locked);
//! - *reversed*: joints 1, 2, 3 meet at the shoulder point `S`, joints 5 and 6 intersect at
//!   `W` (Franka Panda / FR3 and UFACTORY xArm7 with q7, or q4..q6, locked).
//!
//! Both pairs and the triple must be consecutive joints of the 7R arm (the locked joint not
//! among them), so that their intersections do not depend on `theta`.
//!
//! **Solution (forward).** The wrist point's target `W_t = M W` (`M = T T_home^-1`) fixes
//! `|W_t - P|`, so joint 3 by subproblem 3 (two roots: the *elbow* sign, `A`); joints 1 and 2
//! turn `W` onto `W_t` by subproblem 2 (two roots: the pair's sign); the wrist rotation
//! `R_456 = (R_1 R_2 R_3)^T R_M` splits into joints 4, 5, 6 by subproblem 4 for joint 5 (two
//! roots: the triple's sign) and subproblem 1 for joints 4 and 6. *Reversed*: the same on
//! `M^-1` with the chain read from the tip (`S' = M^-1 S` by joints 6, 5, 4 turned by minus
//! their angles), then `R_123 = R_M (R_4 R_5 R_6)^T` splits as the wrist did. At most
//! 2 x 2 x 2 = 8 solutions. The [`Branch`] is `A` the elbow sign, `C` (shoulder) the sign of
//! the group at the base and `B` (wrist) that of the group at the tip; each sign is that of
//! `sin(angle - phase)` in its subproblem, so it changes only where its two roots meet
//! (there the matching [`SingularityFactors`] entry, `|sin(angle - phase)|`, is 0).
//!
//! **Cost.** The subproblems hand each other (cos, sin) pairs ([`Turn`]), the spherical
//! group's subproblem 1 for its first angle is taken on terms computed once per solve, and
//! the joint angles of all solutions are taken at the end by one eight-lane `atan2`
//! ([`crate::trig::atan2_8`]); what is left of libm is one `sin_cos` for the locked joint.

use std::f64::consts::TAU;

use arrayvec::ArrayVec;
use nalgebra::Vector3;

use super::subproblem::{
    self, rot, rotate, sp1, sp2_second, sp3_slack, sp4_phase, sp4_slack, Roots, Turn,
};
use super::{
    Branch, IkFlags, IkSolution, IkSolutions, Parameter, RedundantIk, LIMIT_TOLERANCE_RAD,
};
use crate::kinematics::{fk_frames, SingularityFactors};
use crate::pose::{check_pose, Pose};
use crate::robot::RobotModel;
use crate::trig::atan2_8;
use crate::{Error, Joints, Result, DOF};

type V3 = Vector3<f64>;

/// Two axes count as intersecting when their lines pass closer than this, m.
pub const INTERSECT_TOLERANCE_M: f64 = 1e-9;

/// Below this `|sin(y - phi)|` a spherical group's middle angle is found again from the whole
/// rotation (above it the error of `acos` is about 1e-14 rad or less).
const REFINE_BELOW: f64 = 1e-2;

const NAMES: [&str; DOF] = ["q1", "q2", "q3", "q4", "q5", "q6", "q7"];

/// Which end of the 6R chain the intersecting pair is at (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LockedFamily {
    /// Joints 1, 2 of the 6R chain intersect; joints 4, 5, 6 meet at the wrist.
    Forward,
    /// Joints 1, 2, 3 of the 6R chain meet at the shoulder; joints 5, 6 intersect.
    Reversed,
}

/// The locked-joint closed-form solver for one robot model and one locked joint; build once,
/// call often.
#[derive(Debug, Clone, PartialEq)]
pub struct LockedIk {
    lock: usize,
    /// The arm's joints other than the locked one, in chain order.
    six: [usize; 6],
    family: LockedFamily,
    /// Joint axes at `q = 0`, base frame.
    axis: [V3; DOF],
    /// A point of each joint's line at `q = 0`: the intersection points where the family
    /// needs them.
    point: [V3; DOF],
    /// The target frame at `q = 0`.
    home: Pose,
    q_min: Joints,
    q_max: Joints,
    near_singular_threshold: f64,
    /// For a solver built on a snapped copy of an arm ([`LockedIk::new_near`]): the arm as
    /// it is, on which every solution is refined by Newton's method.
    exact: Option<Box<RobotModel>>,
    /// How far past 1 a subproblem's cosine may lie and still count as a double root
    /// (rounding only, or [`SNAP_SLACK`] for a snapped copy).
    slack: f64,
}

/// How far a DH angle (`alpha`, `theta_offset`) may lie from a multiple of pi/2, and a length
/// (`a`, `d`) from 0, for [`LockedIk::new_near`] to snap it there.
pub const SNAP_ANGLE_RAD: f64 = 1e-3;
/// See [`SNAP_ANGLE_RAD`], metres.
pub const SNAP_LENGTH_M: f64 = 1e-3;
/// The subproblems' slack on a snapped copy: its reach differs from the arm's by the
/// snapping, so a target just beyond the copy's reach still seeds a solution.
pub(super) const SNAP_SLACK: f64 = 1e-2;
/// Below this singularity factor a snapped copy's solution also seeds its mirror image.
const REFLECT_BELOW: f64 = 0.05;
/// Newton steps at most per solution of a snapped solver.
const POLISH_ITERATIONS: usize = 12;
/// A refined solution must reproduce the target to this (metres plus radians).
pub const POLISH_TOLERANCE: f64 = 1e-12;

/// The 6R chain at one value of the locked joint.
struct Six {
    h: [V3; 6],
    o: [V3; 6],
    home: Pose,
}

/// The largest joint difference of two configurations.
fn max_abs_gap(a: &Joints, b: &Joints) -> f64 {
    (0..DOF).map(|i| (a[i] - b[i]).abs()).fold(0.0, f64::max)
}

/// A copy of `model` with every DH angle near a multiple of pi/2 and every length near 0
/// put there (`None`: nothing was near enough and not already there).
fn snapped(model: &RobotModel) -> Option<RobotModel> {
    let mut spec = model.spec().clone();
    spec.dh = *model.dh_modified();
    spec.dh_convention = crate::robot::DhConvention::Modified;
    let mut changed = false;
    let half_pi = std::f64::consts::FRAC_PI_2;
    let mut angle = |v: &mut f64| {
        let right = (*v / half_pi).round() * half_pi;
        if *v != right && (*v - right).abs() <= SNAP_ANGLE_RAD {
            *v = right;
            changed = true;
        }
    };
    for row in &mut spec.dh {
        angle(&mut row.alpha_rad);
        angle(&mut row.theta_offset_rad);
    }
    for row in &mut spec.dh {
        for v in [&mut row.a_m, &mut row.d_m] {
            if *v != 0.0 && v.abs() <= SNAP_LENGTH_M {
                *v = 0.0;
                changed = true;
            }
        }
    }
    if !changed {
        return None;
    }
    RobotModel::new(spec).ok()
}

/// The closest points of two lines and their distance; `None` for parallel lines.
fn closest_points(o1: &V3, h1: &V3, o2: &V3, h2: &V3) -> Option<(V3, V3, f64)> {
    let n = h1.cross(h2);
    let nn = n.norm_squared();
    if nn < 1e-12 {
        return None;
    }
    let d = o2 - o1;
    let t1 = d.cross(h2).dot(&n) / nn;
    let t2 = d.cross(h1).dot(&n) / nn;
    let (a, b) = (o1 + h1 * t1, o2 + h2 * t2);
    Some((a, b, (a - b).norm()))
}

impl LockedIk {
    /// Builds the solver for `model` with joint `lock` (0-based: 6 is q7) as the parameter.
    ///
    /// # Errors
    /// [`Error::UnsupportedGeometry`] when the remaining 6R chain is neither family, naming
    /// the axes that do not meet.
    pub fn new(model: &RobotModel, lock: usize) -> Result<Self> {
        if lock >= DOF {
            return Err(Error::UnsupportedGeometry {
                reason: format!("joint index {lock} is not one of the 7 joints"),
            });
        }
        let l = model.limits();
        for j in (0..DOF).filter(|&j| j != lock) {
            let span = l.q_max_rad[j] - l.q_min_rad[j];
            if span > TAU + LIMIT_TOLERANCE_RAD {
                return Err(Error::UnsupportedGeometry {
                    reason: format!(
                        "joint {}'s range is {span:.4} rad, more than 2 pi: the locked-joint \
                         solver returns one representative of each angle (narrow the range)",
                        j + 1
                    ),
                });
            }
        }
        let frames = fk_frames(model, &[0.0; DOF]);
        let mut axis = [V3::zeros(); DOF];
        let mut point = [V3::zeros(); DOF];
        for (i, f) in frames.base_from_link.iter().enumerate() {
            axis[i] = f.rotation.matrix().column(2).into_owned();
            point[i] = f.translation.vector;
        }
        let flange = frames.base_from_flange;
        let home = match model.flange_from_tool() {
            Some(t) => flange * t,
            None => flange,
        };
        let mut six = [0; 6];
        for (k, j) in (0..DOF).filter(|&j| j != lock).enumerate() {
            six[k] = j;
        }
        // Where the pair of 7R joints (a, a + 1) meets, if it does.
        let meet = |a: usize, b: usize| -> std::result::Result<V3, String> {
            if b != a + 1 {
                return Err(format!(
                    "joints {} and {} are not neighbours once q{} is locked",
                    a + 1,
                    b + 1,
                    lock + 1
                ));
            }
            match closest_points(&point[a], &axis[a], &point[b], &axis[b]) {
                Some((x, y, dist)) if dist < INTERSECT_TOLERANCE_M => Ok((x + y) * 0.5),
                Some((_, _, dist)) => Err(format!(
                    "axes {} and {} pass {dist:.3e} m apart",
                    a + 1,
                    b + 1
                )),
                None => Err(format!("axes {} and {} are parallel", a + 1, b + 1)),
            }
        };
        let triple = |a: usize, b: usize, c: usize| -> std::result::Result<V3, String> {
            let x = meet(a, b)?;
            let y = meet(b, c)?;
            if (x - y).norm() < INTERSECT_TOLERANCE_M {
                Ok((x + y) * 0.5)
            } else {
                Err(format!(
                    "axes {}, {}, {} do not meet in one point ({:.3e} m apart)",
                    a + 1,
                    b + 1,
                    c + 1,
                    (x - y).norm()
                ))
            }
        };
        let forward = meet(six[0], six[1]).and_then(|p| Ok((p, triple(six[3], six[4], six[5])?)));
        let reversed = triple(six[0], six[1], six[2]).and_then(|s| Ok((s, meet(six[4], six[5])?)));
        let (family, base, tip) = match (forward, reversed) {
            (Ok((p, w)), _) => (LockedFamily::Forward, p, w),
            (Err(_), Ok((s, w))) => (LockedFamily::Reversed, s, w),
            (Err(f), Err(r)) => {
                return Err(Error::UnsupportedGeometry {
                    reason: format!(
                        "with q{} locked, the other six joints are neither 1-2 intersecting with \
                         a spherical wrist ({f}) nor a spherical shoulder with 5-6 intersecting \
                         ({r})",
                        lock + 1
                    ),
                })
            }
        };
        let (base_joints, tip_joints): (&[usize], &[usize]) = match family {
            LockedFamily::Forward => (&six[0..2], &six[3..6]),
            LockedFamily::Reversed => (&six[0..3], &six[4..6]),
        };
        for &j in base_joints {
            point[j] = base;
        }
        for &j in tip_joints {
            point[j] = tip;
        }
        Ok(Self {
            lock,
            six,
            family,
            axis,
            point,
            home,
            q_min: l.q_min_rad,
            q_max: l.q_max_rad,
            near_singular_threshold: 0.05,
            exact: None,
            slack: super::TRIG_TOLERANCE,
        })
    }

    /// The solver for an arm that is a closed-form family only up to rounding (a URDF's
    /// 1.5708 for pi/2, a wrist 0.2 mm off spherical): the family's closed form on a copy of
    /// the arm with every DH angle within [`SNAP_ANGLE_RAD`] of a multiple of pi/2 and every
    /// length within [`SNAP_LENGTH_M`] of 0 snapped there, each of its solutions then refined
    /// by Newton's method on the arm as it is (the six free joints, at most 12 steps, kept when
    /// the pose holds to [`POLISH_TOLERANCE`] inside the limits; duplicates dropped).
    ///
    /// What that finds: every solution of the arm that lies in the Newton basin of a solution
    /// of the snapped copy, which is all of them away from the copy's singularities (where two
    /// of its solutions meet, the arm's may be missing or fewer). Labels and singularity
    /// factors are the copy's.
    ///
    /// # Errors
    /// [`Error::UnsupportedGeometry`] when snapping changes nothing or the snapped copy fits
    /// neither family with joint `lock` locked.
    pub fn new_near(model: &RobotModel, lock: usize) -> Result<Self> {
        let Some(snapped) = snapped(model) else {
            return Err(Error::UnsupportedGeometry {
                reason: "no DH value lies near enough to a right angle or zero to snap".into(),
            });
        };
        let mut ik = Self::new(&snapped, lock)?;
        ik.exact = Some(Box::new(model.clone()));
        ik.slack = SNAP_SLACK;
        Ok(ik)
    }

    /// The input checks of [`RedundantIk::solve`]: a valid pose, a finite locked value
    /// inside its range.
    pub(super) fn check_input(&self, target: &Pose, param_rad: f64) -> Result<()> {
        check_locked_input(target, param_rad, self.lock, &self.q_min, &self.q_max)
    }

    /// Whether the solver refines a snapped copy's solutions ([`LockedIk::new_near`]).
    pub fn is_snapped(&self) -> bool {
        self.exact.is_some()
    }

    /// Sets the threshold below which a singularity factor raises a `near_*` flag
    /// (default 0.05).
    #[must_use]
    pub fn with_near_singular_threshold(mut self, threshold: f64) -> Self {
        self.near_singular_threshold = threshold;
        self
    }

    /// The locked joint, 0-based (6 is q7).
    pub fn locked_joint(&self) -> usize {
        self.lock
    }

    /// The family of the 6R chain.
    pub fn family(&self) -> LockedFamily {
        self.family
    }

    /// The 6R chain with the locked joint at `theta`.
    #[inline]
    fn six(&self, theta: f64) -> Six {
        let (hl, ol) = (self.axis[self.lock], self.point[self.lock]);
        let r = rot(&hl, theta);
        let mut h = [V3::zeros(); 6];
        let mut o = [V3::zeros(); 6];
        for (k, &j) in self.six.iter().enumerate() {
            if j > self.lock {
                h[k] = r * self.axis[j];
                o[k] = ol + r * (self.point[j] - ol);
            } else {
                h[k] = self.axis[j];
                o[k] = self.point[j];
            }
        }
        let g = Pose::from_parts(
            nalgebra::Translation3::from(ol - r * ol),
            nalgebra::Rotation3::from_matrix_unchecked(r),
        );
        Six {
            h,
            o,
            home: g * self.home,
        }
    }

    /// Every in-limit solution at `theta` (clamped into the joint's range), with `q1_ref_rad`
    /// for joint 1 where only a sum of two angles is defined. Never panics, never allocates.
    pub fn solve_unchecked(&self, target: &Pose, theta: f64, q1_ref_rad: f64) -> IkSolutions {
        let mut out = self.solve_closed_form(target, theta, q1_ref_rad);
        if let Some(exact) = &self.exact {
            let mut kept = IkSolutions::new();
            let keep = |s: IkSolution, kept: &mut IkSolutions| {
                let fresh = !kept
                    .iter()
                    .any(|k| k.branch == s.branch || max_abs_gap(&k.q, &s.q) < 1e-9);
                if fresh && !kept.is_full() {
                    kept.push(s);
                }
            };
            for mut s in out.drain(..) {
                let seed = s.q;
                let near_double = s.factors.min() < REFLECT_BELOW;
                let polished = self.polish(exact, target, &mut s.q);
                if polished {
                    keep(s, &mut kept);
                }
                // Near the copy's double root the arm may have two solutions where the copy
                // has one (or none): the seed's mirror image across the one Newton found
                // seeds the other, labelled by its own side.
                if near_double && polished {
                    let mut mirror = s;
                    for c in 0..DOF {
                        mirror.q[c] = 2.0 * seed[c] - s.q[c];
                    }
                    if self.polish(exact, target, &mut mirror.q) {
                        mirror.branch = self.branch_of(&mirror.q);
                        keep(mirror, &mut kept);
                    }
                }
            }
            out = kept;
        }
        out
    }

    /// Newton's method on the six free joints of `q` towards `target` on the arm `exact`;
    /// whether it got there inside the limits.
    fn polish(&self, exact: &RobotModel, target: &Pose, q: &mut Joints) -> bool {
        for _ in 0..=POLISH_ITERATIONS {
            let (pose, j) = crate::kinematics::tool_jacobian(exact, q);
            let ep = target.translation.vector - pose.translation.vector;
            let dr = target.rotation * pose.rotation.inverse();
            let er = nalgebra::UnitQuaternion::from_rotation_matrix(&dr).scaled_axis();
            if ep.norm() + er.norm() <= 0.01 * POLISH_TOLERANCE {
                break;
            }
            let mut a = nalgebra::Matrix6::zeros();
            for (k, &c) in self.six.iter().enumerate() {
                a.set_column(k, &j.column(c));
            }
            let rhs = nalgebra::Vector6::new(ep.x, ep.y, ep.z, er.x, er.y, er.z);
            let Some(dq) = a.lu().solve(&rhs) else {
                return false;
            };
            if !dq.iter().all(|v| v.is_finite()) {
                return false;
            }
            for (k, &c) in self.six.iter().enumerate() {
                q[c] += dq[k];
            }
        }
        let pose = crate::kinematics::fk_tool(exact, q);
        let ep = (target.translation.vector - pose.translation.vector).norm();
        let dr = target.rotation * pose.rotation.inverse();
        let er = nalgebra::UnitQuaternion::from_rotation_matrix(&dr).angle();
        if (ep + er).is_nan() || ep + er > POLISH_TOLERANCE {
            return false;
        }
        for c in 0..DOF {
            if q[c] < self.q_min[c] - LIMIT_TOLERANCE_RAD
                || q[c] > self.q_max[c] + LIMIT_TOLERANCE_RAD
            {
                return false;
            }
            q[c] = q[c].clamp(self.q_min[c], self.q_max[c]);
        }
        true
    }

    /// The closed form's solutions (of the snapped copy, for [`LockedIk::new_near`]).
    fn solve_closed_form(&self, target: &Pose, theta: f64, q1_ref_rad: f64) -> IkSolutions {
        let theta = theta.clamp(self.q_min[self.lock], self.q_max[self.lock]);
        let six = self.six(theta);
        let motion = target * six.home.inverse();
        let mut found = Found::new();
        match self.family {
            LockedFamily::Forward => {
                let w_t = motion * nalgebra::Point3::from(six.o[5]);
                let r_m = *motion.rotation.matrix();
                let group = Group::new(six.h[3], six.h[4], six.h[5]);
                let (mc, muc) = (r_m * group.c, r_m * group.uc);
                self.position(
                    &six,
                    [0, 1, 2],
                    six.o[0],
                    six.o[5],
                    w_t.coords,
                    q1_ref_rad,
                    |pos| {
                        // The wrist's rotation (R_1 R_2 R_3)^T R_M, applied to a vector.
                        let [t1, t2, t3] = pos.turns;
                        let back = |v: &V3| {
                            let v = t1.inverse().apply(&six.h[0], v);
                            let v = t2.inverse().apply(&six.h[1], &v);
                            t3.inverse().apply(&six.h[2], &v)
                        };
                        spherical(
                            &group,
                            back(&mc),
                            back(&muc),
                            |v| back(&(r_m * v)),
                            0.0,
                            self.slack,
                            |sph| {
                                let [a, b, c] = pos.turns;
                                let [d, e, f] = sph.turns;
                                found.push([a, b, c, d, e, f], pos.meta, sph.meta);
                            },
                        );
                    },
                );
            }
            LockedFamily::Reversed => {
                let inv = motion.inverse();
                let s_t = inv * nalgebra::Point3::from(six.o[0]);
                let r_m = *motion.rotation.matrix();
                let group = Group::new(six.h[0], six.h[1], six.h[2]);
                self.position(
                    &six,
                    [5, 4, 3],
                    six.o[5],
                    six.o[0],
                    s_t.coords,
                    0.0,
                    |pos| {
                        // Joints 6, 5, 4 turned by minus their angles, so the shoulder's
                        // rotation R_M (R_4 R_5 R_6)^T is
                        // R_M R(h_6, alpha) R(h_5, beta) R(h_4, gamma).
                        let [t6, t5, t4] = pos.turns;
                        let rs = |v: &V3| {
                            let v = t4.apply(&six.h[3], v);
                            let v = t5.apply(&six.h[4], &v);
                            r_m * t6.apply(&six.h[5], &v)
                        };
                        spherical(
                            &group,
                            rs(&group.c),
                            rs(&group.uc),
                            rs,
                            q1_ref_rad,
                            self.slack,
                            |sph| {
                                let [a, b, c] = sph.turns;
                                let q6 = [a, b, c, t4.inverse(), t5.inverse(), t6.inverse()];
                                found.push(q6, pos.meta, sph.meta);
                            },
                        );
                    },
                );
            }
        }
        // The angles of every solution at once.
        let angles: [[f64; 8]; 6] = std::array::from_fn(|k| atan2_8(&found.sin[k], &found.cos[k]));
        let mut out = IkSolutions::new();
        for (n, (pos, sph)) in found.meta.iter().enumerate() {
            let q6 = std::array::from_fn(|k| angles[k][n]);
            self.emit(theta, q6, pos, sph, &mut out);
        }
        out
    }

    /// The position part: joints `j = [a, b, c]` of the 6R chain (`a`, `b` intersecting at
    /// `p`, `c` the elbow) turn the far point `x` so that it lands on `y`:
    /// `R(h_a, alpha) R(h_b, beta) (o_c - p + R(h_c, gamma)(x - o_c)) = y - p`.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn position(
        &self,
        six: &Six,
        j: [usize; 3],
        p: V3,
        x: V3,
        y: V3,
        alpha_ref: f64,
        mut each: impl FnMut(Part),
    ) {
        let (ka, kb, kc, oc) = (six.h[j[0]], six.h[j[1]], six.h[j[2]], six.o[j[2]]);
        let yp = y - p;
        let elbow = sp3_slack(&kc, &(x - oc), &(p - oc), yp.norm(), self.slack);
        let elbow_factor = elbow.sin_half();
        for (g, elbow_sign) in elbow.each() {
            let v = oc - p + g.apply(&kc, &(x - oc));
            // R(-ka, alpha) (y - p) = R(kb, beta) v.
            let nka = -ka;
            let pair = sp4_slack(&kb, &nka, &yp, kb.dot(&v), self.slack);
            let pair_factor = pair.sin_half();
            let mut emit = |a: Turn, pair_sign: bool, free: bool| {
                if let Some(b) = sp2_second(&nka, &yp, &kb, &v, a) {
                    each(Part {
                        turns: [a, b, g],
                        meta: Meta {
                            signs: [pair_sign, elbow_sign],
                            factors: [pair_factor, elbow_factor],
                            free,
                        },
                    });
                }
            };
            match pair {
                Roots::Any => emit(Turn::of(alpha_ref), true, true),
                roots => {
                    for (a, s) in roots.each() {
                        emit(a, s, false);
                    }
                }
            }
        }
    }

    #[inline]
    fn emit(&self, theta: f64, q6: [f64; 6], pos: &Meta, sph: &Meta, out: &mut IkSolutions) {
        let mut q = [0.0; DOF];
        q[self.lock] = theta;
        let mut clamped = false;
        for (k, &j) in self.six.iter().enumerate() {
            // The representative in [lo, lo + 2 pi) (the angles come from atan2 and sums of
            // two: a few turns at most; a non-finite angle fails the check below).
            let lo = self.q_min[j] - LIMIT_TOLERANCE_RAD;
            let mut v = q6[k];
            let mut turns = 0;
            while v < lo && turns < 4 {
                v += TAU;
                turns += 1;
            }
            while v >= lo + TAU && turns < 8 {
                v -= TAU;
                turns += 1;
            }
            if !(v >= lo && v <= self.q_max[j] + LIMIT_TOLERANCE_RAD) {
                return;
            }
            let c = v.clamp(self.q_min[j], self.q_max[j]);
            clamped |= c != v;
            q[j] = c;
        }
        // The base group, the tip group.
        let (base, tip) = match self.family {
            LockedFamily::Forward => (
                (pos.signs[0], pos.factors[0]),
                (sph.signs[0], sph.factors[0]),
            ),
            LockedFamily::Reversed => (
                (sph.signs[0], sph.factors[0]),
                (pos.signs[0], pos.factors[0]),
            ),
        };
        let factors = SingularityFactors {
            shoulder: base.1,
            wrist: tip.1,
            elbow: pos.factors[1],
        };
        let t = self.near_singular_threshold;
        let flags = IkFlags {
            clamped,
            shoulder_singular: pos.free || sph.free,
            near_shoulder: factors.shoulder < t,
            near_wrist: factors.wrist < t,
            near_elbow: factors.elbow < t,
        };
        let _ = out.try_push(IkSolution {
            q,
            branch: Branch {
                elbow_up: pos.signs[1],
                wrist_pos: tip.0,
                shoulder_pos: base.0,
            },
            factors,
            flags,
        });
    }

    /// The three signs and factors of a configuration, as [`LockedIk::solve_unchecked`]
    /// labels it.
    fn signs_of(&self, q: &Joints) -> (Branch, SingularityFactors) {
        let six = self.six(q[self.lock]);
        let q6: [f64; 6] = std::array::from_fn(|k| q[self.six[k]]);
        let sign = |x: f64| x.sin() >= 0.0;
        // Position part: (a, b, c), angles, the pair point p and the far point x.
        let (j, angles, p, x, sph) = match self.family {
            LockedFamily::Forward => ([0, 1, 2], [q6[0], q6[1], q6[2]], six.o[0], six.o[5], [3, 4]),
            LockedFamily::Reversed => (
                [5, 4, 3],
                [-q6[5], -q6[4], -q6[3]],
                six.o[5],
                six.o[0],
                [0, 1],
            ),
        };
        let (ka, kb, kc, oc) = (six.h[j[0]], six.h[j[1]], six.h[j[2]], six.o[j[2]]);
        let (elbow_phi, _) = sp4_phase(&(p - oc), &kc, &(x - oc));
        let v = oc - p + rotate(&kc, angles[2], &(x - oc));
        let yp = rotate(&ka, angles[0], &rotate(&kb, angles[1], &v));
        let (pair_phi, _) = sp4_phase(&kb, &(-ka), &yp);
        let (a, b, c) = (six.h[sph[0]], six.h[sph[1]], six.h[sph[1] + 1]);
        let (sph_phi, _) = sp4_phase(&a, &b, &c);
        let y = q6[sph[1]];
        let pair = (angles[0] - pair_phi, (angles[0] - pair_phi).sin().abs());
        let triple = (y - sph_phi, (y - sph_phi).sin().abs());
        let elbow = angles[2] - elbow_phi;
        let (base, tip) = match self.family {
            LockedFamily::Forward => (pair, triple),
            LockedFamily::Reversed => (triple, pair),
        };
        (
            Branch {
                elbow_up: sign(elbow),
                wrist_pos: sign(tip.0),
                shoulder_pos: sign(base.0),
            },
            SingularityFactors {
                shoulder: base.1,
                wrist: tip.1,
                elbow: elbow.sin().abs(),
            },
        )
    }
}

/// One root of a group: its three angles (as pairs) and what labels it.
struct Part {
    turns: [Turn; 3],
    meta: Meta,
}

/// The signs of a group's subproblem roots (the pair or triple first, then the elbow's),
/// their factors, and whether an angle was free.
#[derive(Clone, Copy)]
struct Meta {
    signs: [bool; 2],
    factors: [f64; 2],
    free: bool,
}

/// The solutions of the 6R chain before their angles are taken: the pairs of their six
/// angles, joint by joint (lane `n` is solution `n`; unused lanes hold angle 0), and the
/// labels of their two groups.
struct Found {
    sin: [[f64; 8]; 6],
    cos: [[f64; 8]; 6],
    meta: ArrayVec<(Meta, Meta), 8>,
}

impl Found {
    #[inline]
    fn new() -> Self {
        Self {
            sin: [[0.0; 8]; 6],
            cos: [[1.0; 8]; 6],
            meta: ArrayVec::new(),
        }
    }

    /// Adds a solution (none beyond the eighth, which the family cannot have).
    #[inline]
    fn push(&mut self, q6: [Turn; 6], pos: Meta, sph: Meta) {
        let n = self.meta.len();
        if n == 8 {
            return;
        }
        for k in 0..6 {
            self.sin[k][n] = q6[k].sin;
            self.cos[k][n] = q6[k].cos;
        }
        self.meta.push((pos, sph));
    }
}

/// The axes `a`, `b`, `c` of a spherical group and what its solution needs of them alone
/// (built once per solve).
struct Group {
    a: V3,
    b: V3,
    c: V3,
    /// Unit vectors across `b` and across `c`.
    ub: V3,
    uc: V3,
    /// `c x uc`: with `uc` and `c` an orthonormal frame.
    c_uc: V3,
    /// `R(b, y) c = c cos y + (b x c) sin y + b (b . c)(1 - cos y)`: the three terms with
    /// their parts along `a` removed, and `a x` each of them.
    terms: [V3; 3],
    a_terms: [V3; 3],
}

impl Group {
    #[inline]
    fn new(a: V3, b: V3, c: V3) -> Self {
        let across = |k: &V3| {
            if k.x.abs() < 0.9 {
                k.cross(&V3::x()).normalize()
            } else {
                k.cross(&V3::y()).normalize()
            }
        };
        let uc = across(&c);
        let off_a = |v: V3| v - a * a.dot(&v);
        let terms = [off_a(c), off_a(b.cross(&c)), off_a(b * b.dot(&c))];
        Self {
            ub: across(&b),
            c_uc: c.cross(&uc),
            a_terms: terms.map(|t| a.cross(&t)),
            terms,
            uc,
            a,
            b,
            c,
        }
    }
}

/// `r = R(a, x) R(b, y) R(c, z)` for three axes through one point: `y` by subproblem 4
/// (`a . r c = a . R(b, y) c`), `x` and `z` by subproblem 1 (`x = x_ref` where axes `a` and
/// `R(b, y) c` line up and only `x +- z` is defined). `r` is given as what it does to a
/// vector, with `rc = r c` and `ruc = r uc` already applied.
#[inline]
fn spherical(
    g: &Group,
    rc: V3,
    ruc: V3,
    r: impl Fn(&V3) -> V3,
    x_ref: f64,
    slack: f64,
    mut each: impl FnMut(Part),
) {
    let Group {
        a, b, c, ub, uc, ..
    } = g;
    let roots = sp4_slack(a, b, c, a.dot(&rc), slack);
    let factor = roots.sin_half();
    // Subproblem 1 for x (R(a, x) R(b, y) c = r c) on the terms of R(b, y) c: the dot and
    // cross products with r c across a, for every y at once.
    let rc_off = rc - a * a.dot(&rc);
    let rc_sq = rc_off.norm_squared();
    let dots = g.terms.map(|t| t.dot(&rc_off));
    let crosses = g.a_terms.map(|t| t.dot(&rc_off));
    let tiny = subproblem::DEGENERATE * subproblem::DEGENERATE;
    // x from y, then z from what is left: R(c, z) uc = R(b, -y) R(a, -x) r uc.
    let split = |y: Turn| -> Option<(Turn, Turn, bool)> {
        let w = [y.cos, y.sin, 1.0 - y.cos];
        let cos_x = dots[0] * w[0] + dots[1] * w[1] + dots[2] * w[2];
        let sin_x = crosses[0] * w[0] + crosses[1] * w[1] + crosses[2] * w[2];
        // (cos_x, sin_x) is |R(b, y) c across a| |r c across a| (cos x, sin x).
        let (x, free) = if rc_sq < tiny || cos_x * cos_x + sin_x * sin_x < tiny * rc_sq {
            (Turn::of(x_ref), true)
        } else {
            (Turn::from_scaled(cos_x, sin_x), false)
        };
        let w = y.inverse().apply(b, &x.inverse().apply(a, &ruc));
        // uc is across c and of unit length: z from w's parts along uc and c x uc.
        let (cos_z, sin_z) = (uc.dot(&w), g.c_uc.dot(&w));
        if cos_z * cos_z + sin_z * sin_z < tiny {
            return None;
        }
        Some((x, Turn::from_scaled(cos_z, sin_z), free))
    };
    for (y0, s) in roots.each() {
        let Some((x0, z0, free0)) = split(y0) else {
            continue;
        };
        // `a . r c` fixes y only to second order where its two roots meet (an error of
        // 1e-16 / |sin(y - phi)|); the whole rotation fixes it to first order: there y again
        // from R(b, y) ub = R(a, -x) r R(c, -z) ub, then x and z from it.
        let (x, y, z, free) = if factor < REFINE_BELOW {
            let t = x0.inverse().apply(a, &r(&z0.inverse().apply(c, ub)));
            let y = sp1(b, ub, &t).unwrap_or(y0);
            let Some((x, z, free)) = split(y) else {
                continue;
            };
            (x, y, z, free)
        } else {
            (x0, y0, z0, free0)
        };
        each(Part {
            turns: [x, y, z],
            meta: Meta {
                signs: [s, true],
                factors: [factor, 1.0],
                free,
            },
        });
    }
}

/// The parameter of a solver that locks joint `lock` (0-based) within `q_min..q_max`.
pub(super) fn locked_parameter(lock: usize, q_min: &Joints, q_max: &Joints) -> Parameter {
    Parameter {
        name: NAMES[lock],
        min_rad: q_min[lock],
        max_rad: q_max[lock],
        wraps: false,
    }
}

/// The input checks of a locked-joint solve: a valid pose, a finite locked value inside its
/// range (within the limit tolerance).
pub(super) fn check_locked_input(
    target: &Pose,
    param_rad: f64,
    lock: usize,
    q_min: &Joints,
    q_max: &Joints,
) -> Result<()> {
    check_pose(target, "pose")?;
    if !param_rad.is_finite() {
        return Err(Error::NonFinite { what: NAMES[lock] });
    }
    let (lo, hi) = (q_min[lock], q_max[lock]);
    if param_rad < lo - LIMIT_TOLERANCE_RAD || param_rad > hi + LIMIT_TOLERANCE_RAD {
        return Err(Error::ParameterOutOfRange {
            name: NAMES[lock],
            value_rad: param_rad,
            min_rad: lo,
            max_rad: hi,
        });
    }
    Ok(())
}

impl RedundantIk for LockedIk {
    fn parameter(&self) -> Parameter {
        locked_parameter(self.lock, &self.q_min, &self.q_max)
    }

    fn solve(&self, target: &Pose, param_rad: f64) -> Result<IkSolutions> {
        self.check_input(target, param_rad)?;
        Ok(self.solve_unchecked(target, param_rad, 0.0))
    }

    #[inline]
    fn solve_unchecked(&self, target: &Pose, param_rad: f64, q1_ref_rad: f64) -> IkSolutions {
        LockedIk::solve_unchecked(self, target, param_rad, q1_ref_rad)
    }

    fn param_of(&self, q: &Joints) -> f64 {
        q[self.lock]
    }

    fn branch_of(&self, q: &Joints) -> Branch {
        self.signs_of(q).0
    }

    fn factors_of(&self, q: &Joints) -> SingularityFactors {
        self.signs_of(q).1
    }
}
