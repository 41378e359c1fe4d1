//! The SRS solver: the arm angle psi as the redundancy parameter (`shared/ARMS.md` section 3),
//! for arms with a spherical shoulder and wrist and no offsets (KUKA LBR iiwa / Med).
//!
//! **psi.** With `S` the shoulder, `W = p - d_wf R e_z` the wrist point and `u` the unit
//! vector from `S` to `W`, psi is the angle of the elbow `E` about `u`, measured from a
//! reference direction `r(u)` perpendicular to `u`. `r(u)` is `e_r = -x` carried from the
//! straight-up direction `+z` to `u` by the shortest rotation: the stereographic-style
//! reference of Elias and Wen (arXiv 2307.13122) with its singular direction `e_t = -z`, so
//! psi is undefined only for a wrist point straight below the shoulder, which lies inside
//! the mounting surface for every reachable pose of these arms (`W_z <= d_bs - 0.4 m`). For
//! an arm reaching forward, `psi = 0` puts the elbow above the shoulder-wrist line. psi is
//! physical: the same elbow position has the same psi on every branch.
//!
//! **Solution.** `|S - W|` fixes `|q4|`; psi places `E` on its circle about `u`; the
//! shoulder frame 3 is then `[x3, y3, z3]` with `y3 = (E - S) / d_se`,
//! `x3 = ((d_se + d_ew cos q4) y3 - (W - S)) / (d_ew sin q4)`, `z3 = x3 x y3`; q1..q3 and
//! q5..q7 follow by ARMS.md's `atan2`/`acos` formulas, with the signs GC2, GC4, GC6 as the
//! branch. Every entry of frame 3 and of the wrist rotation is `a sin psi + b cos psi + c`,
//! which [`SrsIk::feasible_psi`] uses to find the feasible arcs exactly.

use std::f64::consts::{PI, TAU};

use nalgebra::{Matrix3, Vector3};

use super::{
    singular_split, Branch, IkFlags, IkSolution, IkSolutions, Parameter, RedundantIk,
    LIMIT_TOLERANCE_RAD, SHOULDER_SINGULAR_EPS, TRIG_TOLERANCE,
};
use crate::kinematics::SingularityFactors;
use crate::pose::{check_pose, Pose};
use crate::robot::RobotModel;
use crate::{Error, Joints, Result};

/// Below this `1 + u_z` (the wrist point straight below the shoulder) psi is undefined.
pub const REFERENCE_SINGULAR_EPS: f64 = 1e-9;

type V3 = Vector3<f64>;

/// The closed-form SRS solver for one robot model; build once, call often.
#[derive(Debug, Clone, PartialEq)]
pub struct SrsIk {
    d_bs: f64,
    d_se: f64,
    d_ew: f64,
    d_wf: f64,
    q_min: Joints,
    q_max: Joints,
    tool_from_flange: Option<Pose>,
    near_singular_threshold: f64,
}

/// What psi does not change at one pose and one elbow sign: the wrist point, the circle of
/// the elbow and the coefficients of frame 3 in `(sin psi, cos psi, 1)`.
struct Circle {
    /// `W - S`.
    x: V3,
    /// `(W - S) / |W - S|`.
    u: V3,
    /// `|q4|`.
    q4_abs: f64,
    /// `y3 = ys sin psi + yc cos psi + y0`.
    ys: V3,
    yc: V3,
    y0: V3,
}

impl SrsIk {
    /// Builds the solver for `model`, which must be an SRS arm: in modified DH all `a = 0`,
    /// alphas `0, -pi/2, pi/2, pi/2, -pi/2, -pi/2, pi/2`, `d2 = d4 = d6 = 0`, no theta
    /// offsets (the KUKA LBR table of ARMS.md), joint limits inside `(-pi, pi)`.
    ///
    /// # Errors
    /// [`Error::UnsupportedGeometry`] naming the row that does not fit.
    pub fn new(model: &RobotModel) -> Result<Self> {
        const H: f64 = std::f64::consts::FRAC_PI_2;
        let dh = model.dh_modified();
        let fail = |reason: String| Err(Error::UnsupportedGeometry { reason });
        if model.base_from_dh0().is_some() {
            return fail("the robot has a base transform (the SRS solver needs none)".into());
        }
        let alphas = [0.0, -H, H, H, -H, -H, H];
        for (i, r) in dh.iter().enumerate() {
            if (r.alpha_rad - alphas[i]).abs() > 1e-12 {
                return fail(format!(
                    "modified dh[{i}].alpha_rad is {} (the SRS arm needs {})",
                    r.alpha_rad, alphas[i]
                ));
            }
            if r.a_m.abs() > 1e-12 {
                return fail(format!("modified dh[{i}].a_m is {} (needs 0)", r.a_m));
            }
            if r.theta_offset_rad.abs() > 1e-12 {
                return fail(format!(
                    "dh[{i}].theta_offset_rad is {} (needs 0)",
                    r.theta_offset_rad
                ));
            }
            if i % 2 == 1 && r.d_m.abs() > 1e-12 {
                return fail(format!("dh[{i}].d_m is {} (needs 0)", r.d_m));
            }
        }
        let (d_se, d_ew) = (dh[2].d_m, dh[4].d_m);
        if d_se <= 0.0 || d_ew <= 0.0 {
            return fail(format!(
                "the upper arm ({d_se} m) and forearm ({d_ew} m) must be positive"
            ));
        }
        let l = model.limits();
        for i in 0..7 {
            if l.q_min_rad[i] <= -PI || l.q_max_rad[i] >= PI {
                return fail(format!("joint {} range must lie inside (-pi, pi)", i + 1));
            }
        }
        Ok(Self {
            d_bs: dh[0].d_m,
            d_se,
            d_ew,
            d_wf: dh[6].d_m + model.flange_d_m(),
            q_min: l.q_min_rad,
            q_max: l.q_max_rad,
            tool_from_flange: model.flange_from_tool().map(|t| t.inverse()),
            near_singular_threshold: 0.05,
        })
    }

    /// Sets the threshold below which a singularity factor raises a `near_*` flag
    /// (default 0.05).
    #[must_use]
    pub fn with_near_singular_threshold(mut self, threshold: f64) -> Self {
        self.near_singular_threshold = threshold;
        self
    }

    fn flange(&self, target: &Pose) -> Pose {
        match &self.tool_from_flange {
            Some(t) => target * t,
            None => *target,
        }
    }

    #[inline]
    fn within(&self, i: usize, q: f64) -> bool {
        q >= self.q_min[i] - LIMIT_TOLERANCE_RAD && q <= self.q_max[i] + LIMIT_TOLERANCE_RAD
    }

    /// The reference direction `r(u)` and `t = u x r(u)`; `None` at the singular direction.
    #[inline]
    fn reference(u: &V3) -> Option<(V3, V3)> {
        let den = 1.0 + u.z;
        if den < REFERENCE_SINGULAR_EPS {
            return None;
        }
        let k = 1.0 / den;
        // -x rotated by the shortest rotation from +z to u.
        let r = V3::new(u.x * u.x * k - 1.0, u.x * u.y * k, u.x);
        Some((r, u.cross(&r)))
    }

    /// The elbow circle of a flange pose; `None` if the pose is out of reach (or psi is
    /// undefined there).
    fn circle(&self, flange: &Pose) -> Option<Circle> {
        let rot = flange.rotation.matrix();
        let w = flange.translation.vector - rot.column(2) * self.d_wf;
        let x = w - V3::new(0.0, 0.0, self.d_bs);
        let l2 = x.norm_squared();
        let l = l2.sqrt();
        let (a, b) = (self.d_se, self.d_ew);
        let c4 = (l2 - a * a - b * b) / (2.0 * a * b);
        if c4.is_nan() || c4.abs() > 1.0 + TRIG_TOLERANCE || l < 1e-12 {
            return None;
        }
        let u = x / l;
        let (r, t) = Self::reference(&u)?;
        let cb = ((a * a + l2 - b * b) / (2.0 * a * l)).clamp(-1.0, 1.0);
        let sb = (1.0 - cb * cb).max(0.0).sqrt();
        Some(Circle {
            x,
            u,
            q4_abs: c4.clamp(-1.0, 1.0).acos(),
            ys: t * sb,
            yc: r * sb,
            y0: u * cb,
        })
    }

    /// The frame `[u, r(u), u x r(u)]` of the elbow circle and the shoulder angle `beta`
    /// between `u` and the upper arm, for a target pose (`None` out of reach). The planner
    /// bounds psi's change per step with it.
    pub(crate) fn circle_frame(&self, target: &Pose) -> Option<(Matrix3<f64>, f64)> {
        let c = self.circle(&self.flange(target))?;
        let u = c.u;
        let (r, t) = Self::reference(&u)?;
        let beta = c.ys.norm().atan2(c.y0.dot(&u));
        Some((Matrix3::from_columns(&[u, r, t]), beta))
    }

    /// All in-limit solutions; `q1_ref_rad` picks `q1` when the shoulder is singular
    /// (`q2 = 0`), `q5` stays near 0 when the wrist is (`q6 = 0`). psi may be any finite
    /// angle (it wraps). An unreachable pose gives an empty list.
    ///
    /// # Errors
    /// [`Error::NonFinite`] for NaN or infinite input, [`Error::NotARotation`] when the
    /// rotation is not orthonormal or has `det R < 0`.
    pub fn solve_near(&self, target: &Pose, psi_rad: f64, q1_ref_rad: f64) -> Result<IkSolutions> {
        check_pose(target, "pose")?;
        if !psi_rad.is_finite() {
            return Err(Error::NonFinite { what: "psi" });
        }
        if !q1_ref_rad.is_finite() {
            return Err(Error::NonFinite { what: "q1_ref" });
        }
        Ok(self.solve_unchecked(target, psi_rad, q1_ref_rad))
    }

    /// [`SrsIk::solve_near`] without the input checks. Never panics, never allocates.
    ///
    /// The eight branches come from one: y3 (so q1, q2) does not depend on the elbow's sign,
    /// and flipping a sign is a representation flip (ARMS.md section 3 step 6): GC2 takes
    /// `(q1, q2, q3)` to `(q1 + pi, -q2, q3 + pi)`, GC4 `(q3, q4, q5)` to `(q3 + pi, -q4,
    /// q5 + pi)`, GC6 `(q5, q6, q7)` to `(q5 + pi, -q6, q7 + pi)`; so six `atan2` serve all.
    pub fn solve_unchecked(&self, target: &Pose, psi_rad: f64, q1_ref_rad: f64) -> IkSolutions {
        let mut out = IkSolutions::new();
        let flange = self.flange(target);
        let Some(c) = self.circle(&flange) else {
            return out;
        };
        let (sp, cp) = psi_rad.sin_cos();
        let y3 = c.ys * sp + c.yc * cp + c.y0;
        let rot = flange.rotation.matrix();
        // Elbow A+ (q4 > 0) first; A- mirrors it.
        let q4 = c.q4_abs;
        let (s4, c4) = q4.sin_cos();
        if s4.abs() < 1e-12 {
            // Stretched arm: the elbow plane (and psi) is undefined.
            return out;
        }
        let x3 = (y3 * (self.d_se + self.d_ew * c4) - c.x) / (self.d_ew * s4);
        let z3 = x3.cross(&y3);
        // Shoulder of A+ on C+ (q2 >= 0).
        let h2 = (y3.x * y3.x + y3.y * y3.y).sqrt();
        let shoulder_singular = h2 <= SHOULDER_SINGULAR_EPS;
        let (q1, q2, q3) = if !shoulder_singular {
            (y3.y.atan2(y3.x), h2.atan2(y3.z), (-z3.z).atan2(-x3.z))
        } else if y3.z > 0.0 {
            // q2 = 0: frame 3 is Rz(q1 + q3) Rx(pi/2).
            let sum = x3.y.atan2(x3.x);
            let r1 = (self.q_min[0], self.q_max[0]);
            let r3 = (self.q_min[2], self.q_max[2]);
            let Some(q1) = singular_split(sum, q1_ref_rad, r1, r3) else {
                return out;
            };
            (q1, 0.0, wrap(sum - q1))
        } else {
            return out;
        };
        // Wrist of A+ on B+ (q6 >= 0): R47 = R04^T R, R04 = [x3 c4 + y3 s4, -z3, y3 c4 - x3 s4].
        let col0 = x3 * c4 + y3 * s4;
        let col1 = -z3;
        let col2 = y3 * c4 - x3 * s4;
        let (r0, r1, r2) = (rot.column(0), rot.column(1), rot.column(2));
        let (a02, a12, a22) = (col0.dot(&r2), col1.dot(&r2), col2.dot(&r2));
        let h6 = (a02 * a02 + a12 * a12).sqrt();
        let wrist_singular = h6 <= SHOULDER_SINGULAR_EPS;
        let (q5, q6, q7) = if !wrist_singular {
            let (a20, a21) = (col2.dot(&r0), col2.dot(&r1));
            (a12.atan2(a02), h6.atan2(a22), a21.atan2(-a20))
        } else if a22 > 0.0 {
            // q6 = 0: the wrist rotation is Rz(q5 + q7).
            let sum = col1.dot(&r0).atan2(col0.dot(&r0));
            let r5 = (self.q_min[4], self.q_max[4]);
            let r7 = (self.q_min[6], self.q_max[6]);
            let Some(q5) = singular_split(sum, 0.0, r5, r7) else {
                return out;
            };
            (q5, 0.0, wrap(sum - q5))
        } else {
            return out;
        };
        let factors = SingularityFactors {
            shoulder: h2,
            wrist: h6,
            elbow: s4.abs(),
        };
        let t = self.near_singular_threshold;
        let flags = IkFlags {
            clamped: false,
            shoulder_singular,
            near_shoulder: factors.shoulder < t,
            near_wrist: factors.wrist < t,
            near_elbow: factors.elbow < t,
        };
        // Branch order: A- before A+, then C+ before C-, then B+ before B-.
        for elbow_up in [false, true] {
            // A-: (q3 + pi, -q4, q5 + pi).
            let (e3, e4, e5) = if elbow_up {
                (q3, q4, q5)
            } else {
                (flip(q3), -q4, flip(q5))
            };
            if !self.within(3, e4) {
                continue;
            }
            for shoulder_pos in [true, false] {
                if shoulder_singular && !shoulder_pos {
                    continue;
                }
                let (s1, s2, s3) = if shoulder_pos {
                    (q1, q2, e3)
                } else {
                    (flip(q1), -q2, flip(e3))
                };
                if !(self.within(0, s1) && self.within(1, s2) && self.within(2, s3)) {
                    continue;
                }
                for wrist_pos in [true, false] {
                    if wrist_singular && !wrist_pos {
                        continue;
                    }
                    let (w5, w6, w7) = if wrist_pos {
                        (e5, q6, q7)
                    } else {
                        (flip(e5), -q6, flip(q7))
                    };
                    if !(self.within(4, w5) && self.within(5, w6) && self.within(6, w7)) {
                        continue;
                    }
                    let mut q = [s1, s2, s3, e4, w5, w6, w7];
                    let mut clamped = false;
                    for (i, qi) in q.iter_mut().enumerate() {
                        let c = qi.clamp(self.q_min[i], self.q_max[i]);
                        clamped |= c != *qi;
                        *qi = c;
                    }
                    // At most 2 x 2 x 2 solutions: never overflows.
                    let _ = out.try_push(IkSolution {
                        q,
                        branch: Branch {
                            elbow_up,
                            wrist_pos,
                            shoulder_pos,
                        },
                        factors,
                        flags: IkFlags { clamped, ..flags },
                    });
                }
            }
        }
        out
    }

    /// The branches (a mask over [`Branch::id`]) that a configuration within `step` of `q`
    /// (per joint, `|q'_i - q_i| <= step_i`) can be on, where `q` is on `own`. A branch's
    /// sign fixes the sign of a joint (A: `q4`, B: `q6`, C: `q2`; [`SrsIk::solve_near`]), so
    /// a successor with the other sign is more than `|q_i|` away: the sign can change only
    /// where `|q_i| <= step_i` (plus a margin for the limits' tolerance in the clamp).
    #[inline]
    pub(crate) fn successor_branches(q: &Joints, own: u8, step: &Joints) -> u8 {
        const MARGIN: f64 = 1e-6;
        // Bit 2: elbow (q4), bit 1: wrist (q6), bit 0: shoulder (q2).
        let free = (u8::from(q[3].abs() <= step[3] + MARGIN) << 2)
            | (u8::from(q[5].abs() <= step[5] + MARGIN) << 1)
            | u8::from(q[1].abs() <= step[1] + MARGIN);
        let mut mask = 0u8;
        for id in 0..8u8 {
            if (id ^ own) & !free == 0 {
                mask |= 1 << id;
            }
        }
        mask
    }

    /// The feasible arcs of psi for a target pose on one branch: sorted, disjoint
    /// `(lo, hi)` with `-pi <= lo < hi`, where an arc through psi = +-pi is one arc with
    /// `hi > pi`; `[(-pi, pi)]` is the whole circle. Empty when the pose is out of reach.
    ///
    /// Exact up to rounding: every joint is `atan2(N, D)` or `acos(C)` with `N`, `D`, `C` of
    /// the form `a sin psi + b cos psi + c`; the arcs' ends are among the roots of
    /// `joint(psi) = limit` (and the singular points, which are roots of every such equation
    /// of their joint), and every piece between two roots is tested at its midpoint.
    ///
    /// # Errors
    /// As [`SrsIk::solve_near`].
    pub fn feasible_psi(&self, target: &Pose, branch: Branch) -> Result<Vec<(f64, f64)>> {
        check_pose(target, "pose")?;
        let flange = self.flange(target);
        let Some(c) = self.circle(&flange) else {
            return Ok(Vec::new());
        };
        let rot = flange.rotation.matrix();
        let q4 = if branch.elbow_up { c.q4_abs } else { -c.q4_abs };
        let (s4, c4) = q4.sin_cos();
        if !self.within(3, q4) || s4.abs() < 1e-12 {
            return Ok(Vec::new());
        }
        // Coefficients (sin, cos, 1) of frame 3's columns and of R47.
        let k = (self.d_se + self.d_ew * c4) / (self.d_ew * s4);
        let y = [c.ys, c.yc, c.y0];
        let x = [y[0] * k, y[1] * k, y[2] * k - c.x / (self.d_ew * s4)];
        let z = y.map(|yi| -(c.x.cross(&yi)) / (self.d_ew * s4));
        let col = |i: usize, n: usize| match i {
            0 => x[n] * c4 + y[n] * s4,
            1 => -z[n],
            _ => y[n] * c4 - x[n] * s4,
        };
        let r47 = |i: usize, j: usize| -> [f64; 3] {
            std::array::from_fn(|n| col(i, n).dot(&rot.column(j)))
        };
        let comp = |v: &[V3; 3], e: usize| -> [f64; 3] { [v[0][e], v[1][e], v[2][e]] };
        // (numerator, denominator) for tangent joints, the cosine for q2 and q6.
        let tangent = [
            (0, comp(&y, 1), comp(&y, 0)),
            (2, comp(&z, 2), comp(&x, 2)),
            (4, r47(1, 2), r47(0, 2)),
            (6, r47(2, 1), r47(2, 0).map(|v| -v)),
        ];
        let cosine = [(1, comp(&y, 2)), (5, r47(2, 2))];
        let mut roots: Vec<f64> = vec![-PI, PI];
        let mut add = |a: f64, b: f64, g: f64| {
            // a sin + b cos + g = 0.
            let rr = a.hypot(b);
            if rr < 1e-300 || g.abs() > rr {
                return;
            }
            let phi = a.atan2(b);
            let dlt = (-g / rr).clamp(-1.0, 1.0).acos();
            for v in [phi + dlt, phi - dlt] {
                roots.push((v + PI).rem_euclid(TAU) - PI);
            }
        };
        for (i, n, d) in tangent {
            for lim in [self.q_min[i], self.q_max[i]] {
                let (sl, cl) = lim.sin_cos();
                add(
                    sl * d[0] - cl * n[0],
                    sl * d[1] - cl * n[1],
                    sl * d[2] - cl * n[2],
                );
            }
        }
        for (i, cc) in cosine {
            for lim in [self.q_min[i], self.q_max[i]] {
                add(cc[0], cc[1], cc[2] - lim.cos());
            }
            add(cc[0], cc[1], cc[2] - 1.0);
        }
        roots.sort_by(f64::total_cmp);
        roots.dedup_by(|a, b| (*a - *b).abs() < 1e-15);
        let feasible = |psi: f64| {
            self.solve_unchecked(target, psi, 0.0)
                .iter()
                .any(|s| s.branch == branch)
        };
        let mut arcs: Vec<(f64, f64)> = Vec::new();
        for w in roots.windows(2) {
            let (a, b) = (w[0], w[1]);
            if b - a < 1e-12 || !feasible(0.5 * (a + b)) {
                continue;
            }
            match arcs.last_mut() {
                Some(last) if (last.1 - a).abs() < 1e-12 => last.1 = b,
                _ => arcs.push((a, b)),
            }
        }
        // One arc through +-pi.
        if arcs.len() > 1 {
            let (first, last) = (arcs[0], arcs[arcs.len() - 1]);
            if first.0 <= -PI + 1e-12 && last.1 >= PI - 1e-12 {
                arcs.remove(0);
                let n = arcs.len();
                arcs[n - 1].1 = first.1 + TAU;
            }
        }
        Ok(arcs)
    }
}

/// How joints 1-3 must move for psi to move, at one configuration: the planner's per-node
/// psi window (`plan/grid.rs`), [`PsiStep::bound_of`].
///
/// With `J = [a1 a2 a3]` the shoulder's joint axes at `q` and `u` the unit shoulder-wrist
/// vector, a turn of the elbow by `dpsi` about `u` at a fixed pose needs `dq = J^-1 u dpsi`.
/// Row `j` of `adj J` gives `det J * dq_j = adj_j . u * dpsi`, so `g[j] = |det J|` (scaled
/// so that `|adj_j| = 1`) and `n[j] = |adj_j . u|`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ShoulderTurn {
    g: [f64; 3],
    n: [f64; 3],
}

impl ShoulderTurn {
    /// For configuration `q` and the unit vector `u` from the shoulder to the wrist point
    /// (the DH base frame). For the SRS geometry `a1 = z`, `a2 = (-s1, c1, 0)`,
    /// `a3 = (c1 s2, s1 s2, c2)`, `det J = -s2`; `adj_1 = a2 x a3` and `adj_3 = a1 x a2` are
    /// unit vectors, `adj_2 = a3 x a1` has length `|s2|` and is taken divided by it.
    #[inline]
    pub(crate) fn new(q: &Joints, u: &V3) -> Self {
        let (s1, c1) = q[0].sin_cos();
        let (s2, c2) = q[1].sin_cos();
        let n1 = c1 * c2 * u.x + s1 * c2 * u.y - s2 * u.z;
        let n2 = c1 * u.y - s1 * u.x;
        let n3 = c1 * u.x + s1 * u.y;
        Self {
            g: [s2.abs(), 1.0, s2.abs()],
            n: [n1.abs(), n2.abs(), n3.abs()],
        }
    }
}

/// The bound on `|dpsi|` of an edge for one offset-row difference, from the shoulder's
/// velocity steps `h_j` (joints 1-3), the circle frame's motion `e` (the largest
/// `angle(F' F^T) + |d beta|` over the path for that difference) and the bound `w` that
/// holds for every node, `h_1 + h_2 + h_3 + e` (see `plan/grid.rs` `srs_param_steps`).
///
/// **Why it holds.** Write frame 3 as `R03 = F Rx(psi) G` (the circle frame `F`, the shoulder
/// angle's rotation `G`). For an edge from `q` (psi) to `q'` (psi'),
/// `R03' = Rot(u', dpsi) E R03` with `E = F' Rx(psi) G' G^T Rx(-psi) F^T`, whose angle is at
/// most `e`; and `R03' = Rot(a1, dq1) Rot(a2, dq2) Rot(a3, dq3) R03` exactly (the axes at
/// `q`). Take the sine vector `s(R) = vee((R - R^T) / 2)`, which is `sin(angle) axis`: with
/// `R = I + S + Q` (Rodrigues; `Q` symmetric), the product of rotations `A B C` has
/// `s(ABC) = s(A) + s(B) + s(C) + vee(skew(cross terms))`, and every cross term is bounded
/// by the product of the factors' `|R - I| = 2 sin(angle / 2) <= angle`. So
/// `J sin(dq) = sin(dpsi) u' + s(E) + r` with `|s(E)| <= e` and
/// `|r| <= |dpsi| e + h1 h2 + h1 h3 + h2 h3 + h1 h2 h3`. Row `j` of `adj J`, with
/// `|u' - u| <= e` and `|sin dq_j| <= sin h_j`, gives
/// `|sin dpsi| (n_j - e) <= g_j sin h_j + e (1 + w) + sigma`, and `|dpsi| <= w` gives
/// `|dpsi| <= |sin dpsi| w / sin w`. The bound is the smallest over the joints with
/// `n_j > e`, and never more than `w`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PsiStep {
    sin_h: [f64; 3],
    /// `e (1 + w) + sigma`.
    rest: f64,
    e: f64,
    /// `w / sin w`.
    gain: f64,
    w: f64,
}

impl PsiStep {
    /// `h`: the velocity steps of joints 1-3; `e`, `w` as above (`w` below pi/2, or the
    /// bound is `w` itself).
    pub(crate) fn new(h: [f64; 3], e: f64, w: f64) -> Self {
        let sigma = h[0] * h[1] + h[0] * h[2] + h[1] * h[2] + h[0] * h[1] * h[2];
        let gain = if w > 0.0 && w < std::f64::consts::FRAC_PI_2 {
            w / w.sin()
        } else {
            f64::INFINITY
        };
        Self {
            sin_h: h.map(f64::sin),
            rest: e * (1.0 + w) + sigma,
            e,
            gain,
            w,
        }
    }

    /// The largest `|dpsi|` an edge from a node with shoulder `turn` can have: the smallest
    /// of the three joints' bounds.
    #[cfg(test)]
    pub(crate) fn bound(&self, turn: &ShoulderTurn) -> f64 {
        (0..3)
            .map(|j| self.bound_of(&PsiPick::of(turn, j, &self.sin_h)))
            .fold(self.w, f64::min)
    }

    /// The joint whose bound is the smallest for this row difference; its bound is valid for
    /// every other row difference too ([`PsiStep::bound_of`]), if not always the smallest.
    #[inline]
    pub(crate) fn pick(&self, turn: &ShoulderTurn) -> PsiPick {
        let mut best = (self.w, PsiPick::of(turn, 0, &self.sin_h));
        for j in 0..3 {
            let p = PsiPick::of(turn, j, &self.sin_h);
            let b = self.bound_of(&p);
            if b < best.0 {
                best = (b, p);
            }
        }
        best.1
    }

    /// The largest `|dpsi|` an edge from a node can have, by the bound of one of its
    /// shoulder's joints (`w` where that bound says nothing). Without a division (the
    /// planner asks for it for every successor scan): `1 / (n - e) = (1 / n) / (1 - x)` with
    /// `x = e / n`, and `1 / (1 - x) <= 1 + x + 2 x^2` for `x <= 1/2`.
    #[inline]
    pub(crate) fn bound_of(&self, p: &PsiPick) -> f64 {
        let x = self.e * p.inv_n;
        if x <= 0.5 && self.gain.is_finite() {
            let inv_den = p.inv_n * (1.0 + x * (1.0 + 2.0 * x));
            self.w.min(self.gain * (p.gs + self.rest) * inv_den)
        } else {
            self.w
        }
    }
}

/// One joint's share of a [`ShoulderTurn`]: `g_j sin h_j` and `1 / n_j`
/// ([`PsiStep::pick`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PsiPick {
    gs: f64,
    /// `1 / n_j` (infinite for `n_j = 0`, where the joint bounds nothing).
    inv_n: f64,
}

impl PsiPick {
    #[inline]
    fn of(turn: &ShoulderTurn, j: usize, sin_h: &[f64; 3]) -> Self {
        Self {
            gs: turn.g[j] * sin_h[j],
            inv_n: 1.0 / turn.n[j],
        }
    }
}

/// `x + pi` taken back into `(-pi, pi]`.
#[inline(always)]
fn flip(x: f64) -> f64 {
    if x > 0.0 {
        x - PI
    } else {
        x + PI
    }
}

/// `x` taken into `[-pi, pi)`.
#[inline]
fn wrap(x: f64) -> f64 {
    (x + PI).rem_euclid(TAU) - PI
}

fn factors(q: &Joints) -> SingularityFactors {
    SingularityFactors {
        shoulder: q[1].sin().abs(),
        wrist: q[5].sin().abs(),
        elbow: q[3].sin().abs(),
    }
}

impl RedundantIk for SrsIk {
    fn parameter(&self) -> Parameter {
        Parameter {
            name: "psi",
            min_rad: -PI,
            max_rad: PI,
            wraps: true,
        }
    }

    fn solve(&self, target: &Pose, param_rad: f64) -> Result<IkSolutions> {
        self.solve_near(target, param_rad, 0.0)
    }

    #[inline]
    fn solve_unchecked(&self, target: &Pose, param_rad: f64, q1_ref_rad: f64) -> IkSolutions {
        SrsIk::solve_unchecked(self, target, param_rad, q1_ref_rad)
    }

    /// psi of a configuration: the elbow's angle about `u` from `r(u)` (0 where psi is
    /// undefined: stretched arm or the wrist straight below the shoulder).
    fn param_of(&self, q: &Joints) -> f64 {
        // The joint angles alone fix S, E, W (the frames at the origins of joints 3 and 5 of
        // the modified-DH chain), so the flange and tool do not matter.
        let (s1, c1) = q[0].sin_cos();
        let (s2, c2) = q[1].sin_cos();
        let (s3, c3) = q[2].sin_cos();
        let (s4, c4) = q[3].sin_cos();
        let y3 = V3::new(c1 * s2, s1 * s2, c2);
        let x3 = V3::new(c1 * c2 * c3 - s1 * s3, s1 * c2 * c3 + c1 * s3, -s2 * c3);
        let e = y3 * self.d_se;
        let x = e + (y3 * c4 - x3 * s4) * self.d_ew;
        let n = x.norm();
        if n < 1e-12 {
            return 0.0;
        }
        let u = x / n;
        match Self::reference(&u) {
            Some((r, t)) => {
                let (a, b) = (t.dot(&e), r.dot(&e));
                if a.hypot(b) < 1e-12 {
                    0.0
                } else {
                    a.atan2(b)
                }
            }
            None => 0.0,
        }
    }

    fn branch_of(&self, q: &Joints) -> Branch {
        Branch {
            elbow_up: q[3] > 0.0,
            wrist_pos: q[5] >= 0.0,
            shoulder_pos: q[1] >= 0.0,
        }
    }

    fn factors_of(&self, q: &Joints) -> SingularityFactors {
        factors(q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::fk;

    /// psi of a configuration computed from the model's forward kinematics (the elbow and wrist
    /// points of [`fk_frames`]); the same value as [`RedundantIk::param_of`], used by the tests.
    fn psi_from_frames(model: &RobotModel, q: &Joints) -> Option<f64> {
        let f = crate::kinematics::fk_frames(model, q);
        let s = V3::new(0.0, 0.0, model.dh_modified()[0].d_m);
        let e = f.base_from_link[2].translation.vector - s;
        let x = f.base_from_link[4].translation.vector - s;
        let u = x.normalize();
        let (r, t) = SrsIk::reference(&u)?;
        Some(t.dot(&e).atan2(r.dot(&e)))
    }

    #[test]
    fn recovers_a_configuration_at_its_own_psi() {
        let m = RobotModel::iiwa14();
        let ik = SrsIk::new(&m).unwrap();
        let q = [0.4, 0.7, -0.3, -1.2, 0.5, 0.9, -0.6];
        let psi = ik.param_of(&q);
        assert!((psi - psi_from_frames(&m, &q).unwrap()).abs() < 1e-12);
        let sols = ik.solve_near(&fk(&m, &q), psi, 0.0).unwrap();
        assert_eq!(sols.len(), 8, "{sols:?}");
        let own = sols.iter().find(|s| s.branch == ik.branch_of(&q)).unwrap();
        assert!(own.distance_to(&q) < 1e-10, "{:?} vs {q:?}", own.q);
    }

    /// A xorshift generator of uniform numbers in `[0, 1)`.
    fn uniform_source(mut seed: u64) -> impl FnMut() -> f64 {
        move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// A configuration uniform in the limits.
    fn random_q(lim: &crate::robot::JointLimits, uniform: &mut impl FnMut() -> f64) -> Joints {
        std::array::from_fn(|i| {
            lim.q_min_rad[i] + uniform() * (lim.q_max_rad[i] - lim.q_min_rad[i])
        })
    }

    /// The iiwa 14, its solver, its limits and its velocity steps at 10 ms (the shoulder's
    /// three, and all seven).
    struct Iiwa {
        m: RobotModel,
        ik: SrsIk,
        lim: crate::robot::JointLimits,
        h: [f64; 3],
        step: Joints,
    }

    fn iiwa14() -> Iiwa {
        let m = RobotModel::iiwa14();
        let ik = SrsIk::new(&m).unwrap();
        let lim = *m.limits();
        let step: Joints = std::array::from_fn(|i| lim.qd_max_rad_s[i] * 0.01);
        Iiwa {
            m,
            ik,
            lim,
            h: [step[0], step[1], step[2]],
            step,
        }
    }

    #[test]
    fn psi_moves_at_most_the_shoulder_rotation_plus_the_circle_frame_motion() {
        // The bound the planner's psi window rests on (plan/grid.rs `srs_param_steps`):
        // |dpsi| <= |dq1| + |dq2| + |dq3| + angle(F' F^T) + |d beta|, over random motions.
        let Iiwa { m, ik, lim, .. } = iiwa14();
        let mut uniform = uniform_source(0x2545_f491_4f6c_dd1d);
        let (mut checked, mut tightest) = (0, f64::INFINITY);
        for _ in 0..50_000 {
            let q = random_q(&lim, &mut uniform);
            let size = [0.001, 0.01, 0.05][checked % 3];
            let dq: Joints = std::array::from_fn(|_| size * (2.0 * uniform() - 1.0));
            let q2: Joints = std::array::from_fn(|i| q[i] + dq[i]);
            if factors(&q).min() < 0.05 || factors(&q2).min() < 0.05 {
                continue;
            }
            let (a, b) = (fk(&m, &q), fk(&m, &q2));
            let (Some(fa), Some(fb)) = (ik.circle_frame(&a), ik.circle_frame(&b)) else {
                continue;
            };
            let rel = fa.0.transpose() * fb.0;
            let turn = ((rel.trace() - 1.0) * 0.5).clamp(-1.0, 1.0).acos();
            let bound = dq[0].abs() + dq[1].abs() + dq[2].abs() + turn + (fa.1 - fb.1).abs();
            let dpsi = ik.parameter().diff(ik.param_of(&q), ik.param_of(&q2)).abs();
            assert!(dpsi <= bound + 1e-9, "{q:?} + {dq:?}: {dpsi} > {bound}");
            tightest = tightest.min(bound - dpsi);
            checked += 1;
        }
        assert!(checked > 30_000, "{checked}");
        // The bound is not vacuous: some motions come close to it.
        assert!(tightest < 1e-3, "{tightest}");
    }

    #[test]
    fn the_per_node_psi_bound_holds_for_every_motion_within_the_velocity_steps() {
        // `PsiStep::bound`, which narrows the planner's psi window per node (plan/grid.rs),
        // against random motions that change the pose, near the shoulder singularity too.
        let Iiwa {
            m,
            ik,
            lim,
            h,
            step,
        } = iiwa14();
        let mut uniform = uniform_source(0x9e37_79b9_7f4a_7c15);
        let (mut checked, mut tightest, mut sum_new, mut sum_old) = (0, 0.0f64, 0.0, 0.0);
        for n in 0..60_000 {
            let mut q = random_q(&lim, &mut uniform);
            if n % 4 == 0 {
                // Next to q2 = 0, where J is nearly singular.
                q[1] = 0.1 * (2.0 * uniform() - 1.0);
            }
            let scale = [1.0, 0.5, 0.1][n % 3];
            let dq: Joints = std::array::from_fn(|i| scale * step[i] * (2.0 * uniform() - 1.0));
            let q2: Joints = std::array::from_fn(|i| q[i] + dq[i]);
            if factors(&q).elbow < 0.05 || factors(&q2).elbow < 0.05 {
                continue;
            }
            let (a, b) = (fk(&m, &q), fk(&m, &q2));
            let (Some(fa), Some(fb)) = (ik.circle_frame(&a), ik.circle_frame(&b)) else {
                continue;
            };
            let rel = fa.0.transpose() * fb.0;
            let turn = ((rel.trace() - 1.0) * 0.5).clamp(-1.0, 1.0).acos();
            let e = turn + (fa.1 - fb.1).abs();
            let w = h.iter().sum::<f64>() + e;
            let u = fa.0.column(0).into_owned();
            let bound = PsiStep::new(h, e, w).bound(&ShoulderTurn::new(&q, &u));
            let dpsi = ik.parameter().diff(ik.param_of(&q), ik.param_of(&q2)).abs();
            assert!(dpsi <= bound + 1e-12, "{q:?} + {dq:?}: {dpsi} > {bound}");
            assert!(bound <= w);
            tightest = tightest.max(dpsi / bound);
            sum_new += bound;
            sum_old += w;
            checked += 1;
        }
        assert!(checked > 40_000, "{checked}");
        // Not vacuous: some motions come near it, and it is much tighter than the old one.
        assert!(tightest > 0.7, "{tightest}");
        assert!(sum_new < 0.7 * sum_old, "{sum_new} vs {sum_old}");
    }

    #[test]
    fn no_self_motion_within_the_velocity_steps_turns_psi_further_than_the_bound() {
        // At a fixed pose (the circle frame does not move: e = 0) the solution on the same
        // branch just beyond the bound must move some joint by more than its step; and the
        // bound is near the largest turn that stays within the steps.
        let Iiwa {
            m,
            ik,
            lim,
            h,
            step,
        } = iiwa14();
        let mut uniform = uniform_source(0x2545_f491_4f6c_dd1d);
        let within = |a: &Joints, b: &Joints| (0..7).all(|i| (a[i] - b[i]).abs() <= step[i]);
        let (mut checked, mut reached) = (0, 0);
        for n in 0..20_000 {
            let mut q = random_q(&lim, &mut uniform);
            if n % 4 == 0 {
                q[1] = 0.1 * (2.0 * uniform() - 1.0);
            }
            if factors(&q).min() < 0.02 {
                continue;
            }
            let pose = fk(&m, &q);
            let Some(f) = ik.circle_frame(&pose) else {
                continue;
            };
            let psi = ik.param_of(&q);
            let branch = ik.branch_of(&q);
            let w = h.iter().sum::<f64>();
            let bound =
                PsiStep::new(h, 0.0, w).bound(&ShoulderTurn::new(&q, &f.0.column(0).into_owned()));
            let own_at = |p: f64| {
                ik.solve_unchecked(&pose, p, q[0])
                    .iter()
                    .find(|s| s.branch == branch)
                    .map(|s| s.q)
            };
            for sign in [-1.0, 1.0] {
                if let Some(q2) = own_at(psi + sign * bound * (1.0 + 1e-6)) {
                    assert!(
                        !within(&q, &q2),
                        "{q:?}: psi + {} within the steps",
                        sign * bound
                    );
                }
                if let Some(q2) = own_at(psi + sign * bound * 0.5) {
                    reached += usize::from(within(&q, &q2));
                }
            }
            checked += 2;
        }
        assert!(checked > 20_000, "{checked}");
        // Half the bound is within the steps for most nodes: the bound is at most about
        // twice the largest turn.
        assert!(reached * 10 > checked * 7, "{reached} of {checked}");
    }

    #[test]
    fn every_branch_of_a_cell_shares_its_shoulder_turn() {
        // The planner computes the shoulder's turn once per cell (plan/dp.rs).
        let Iiwa { m, ik, lim, .. } = iiwa14();
        let mut uniform = uniform_source(0x1234_5678_9abc_def1);
        let mut cells = 0;
        for _ in 0..5_000 {
            let q = random_q(&lim, &mut uniform);
            let pose = fk(&m, &q);
            let Some(f) = ik.circle_frame(&pose) else {
                continue;
            };
            let u = f.0.column(0).into_owned();
            let sols = ik.solve_unchecked(&pose, ik.param_of(&q), q[0]);
            let first = ShoulderTurn::new(&sols[0].q, &u);
            for s in sols.iter().skip(1) {
                let t = ShoulderTurn::new(&s.q, &u);
                for j in 0..3 {
                    assert!(
                        (t.g[j] - first.g[j]).abs() < 1e-12,
                        "{:?} vs {:?}",
                        t,
                        first
                    );
                    assert!(
                        (t.n[j] - first.n[j]).abs() < 1e-12,
                        "{:?} vs {:?}",
                        t,
                        first
                    );
                }
            }
            cells += usize::from(sols.len() > 1);
        }
        assert!(cells > 1_000, "{cells}");
    }

    #[test]
    fn a_successor_within_the_steps_is_on_a_branch_the_mask_allows() {
        let Iiwa { ik, lim, step, .. } = iiwa14();
        let mut uniform = uniform_source(0x0bad_cafe_f00d_1234);
        let (mut crossings, mut pruned) = (0, 0);
        for n in 0..200_000 {
            let mut q = random_q(&lim, &mut uniform);
            // Often next to a sign change of q2, q4 or q6.
            let near = [1, 3, 5][n % 3];
            if n % 2 == 0 {
                q[near] = 3.0 * step[near] * (2.0 * uniform() - 1.0);
            }
            let dq: Joints = std::array::from_fn(|i| step[i] * (2.0 * uniform() - 1.0));
            let q2: Joints = std::array::from_fn(|i| q[i] + dq[i]);
            let (own, next) = (ik.branch_of(&q).id(), ik.branch_of(&q2).id());
            let mask = SrsIk::successor_branches(&q, own, &step);
            assert!(mask & (1 << own) != 0);
            assert!(
                mask & (1 << next) != 0,
                "{q:?} -> {q2:?}: {next} not in {mask:#010b}"
            );
            crossings += usize::from(own != next);
            pruned += usize::from(mask.count_ones() == 1);
        }
        assert!(crossings > 5_000, "{crossings}");
        assert!(pruned > 50_000, "{pruned}");
    }

    #[test]
    fn rejects_franka_geometry() {
        let e = SrsIk::new(&RobotModel::panda()).unwrap_err();
        assert!(e.to_string().contains("modified dh[3].a_m"), "{e}");
    }
}
