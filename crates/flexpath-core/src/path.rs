//! Prescribed Cartesian paths: timed target poses with a unit normal per point.
//!
//! A [`Path`] is a list of [`PathPoint`]s with strictly increasing times that are multiples
//! of the 1 ms communication period. The target frame is the flange, or the tool when the
//! robot model has one. The normal is the direction along which the path is shifted online;
//! by default it is the target frame's z axis.
//!
//! File formats (both readable and writable from numpy):
//! - CSV with a header line `t,x,y,z,qw,qx,qy,qz` or `t,x,y,z,qw,qx,qy,qz,nx,ny,nz`
//!   (seconds, metres, unit quaternion `w,x,y,z`, optional normal);
//! - JSON `{"t_s":[..], "position_m":[[x,y,z],..], "quaternion_wxyz":[[w,x,y,z],..],
//!   "normal":[[nx,ny,nz],..]}` (`normal` optional).

use std::f64::consts::PI;

use nalgebra::{Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::pose::Pose;

/// The robot's communication period: path times must be multiples of it.
pub const COMM_PERIOD_S: f64 = 0.001;
/// Allowed deviation of a quaternion's norm from 1 in path files.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-6;

/// One sampling point of a path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPoint {
    /// Time from the start of the path, seconds.
    pub t_s: f64,
    /// Nominal target pose (flange, or tool if configured) in the robot base frame.
    pub base_from_target: Pose,
    /// Unit normal, in base coordinates, along which the offset shifts the target.
    pub normal: Vector3<f64>,
}

impl PathPoint {
    /// Position (linear) and unit normal (linear, renormalized) a fraction `u` of the way from
    /// this point to `next`: how the executor, the analysis and the baseline interpolate the
    /// nominal path between sampling points.
    pub fn lerp_position_normal(&self, next: &PathPoint, u: f64) -> (Vector3<f64>, Vector3<f64>) {
        let p = self
            .base_from_target
            .translation
            .vector
            .lerp(&next.base_from_target.translation.vector, u);
        let n = self.normal.lerp(&next.normal, u);
        let len = n.norm();
        (p, if len > 1e-12 { n / len } else { self.normal })
    }

    /// The target pose shifted by `offset_m` along the normal: `(R, p + y n)`.
    pub fn adjusted(&self, offset_m: f64) -> Pose {
        let mut p = self.base_from_target;
        p.translation.vector += self.normal * offset_m;
        p
    }
}

/// The smooth interpolation of a path between two sampling points, in the segment's own
/// parameter `u` in `[0, 1]` (path time `t_i + u dt`).
///
/// Position and normal: cubic Hermite with Catmull-Rom tangents (central differences of the
/// neighbouring points, one-sided at the path's ends), so the position is `C1` across sampling
/// points and its acceleration has no impulse at each point as linear interpolation does (a
/// chord polyline of the paper circle turns its velocity by 6 mrad at every point, an impulse
/// ten times the circle's own centripetal acceleration at 1 ms). Rotation: the same Hermite
/// form on the rotation vector relative to the segment's first pose, `R(u) = R_i exp(w(u))`
/// with `w(1) = log(R_i^T R_{i+1})`, so both sampling points are met exactly and a rotation at
/// a constant rate (the paper circle) is reproduced exactly.
///
/// Built once per segment (allocation-free); shared by the executor, the run analysis and the
/// baseline, so all of them mean the same path between sampling points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathSegment {
    p: [Vector3<f64>; 4],
    n: [Vector3<f64>; 4],
    r0: Rotation3<f64>,
    w: [Vector3<f64>; 3],
}

/// Hermite basis `(h00, h10, h01, h11)` at `u`.
#[inline]
fn hermite(u: f64) -> [f64; 4] {
    let (u2, u3) = (u * u, u * u * u);
    [
        2.0 * u3 - 3.0 * u2 + 1.0,
        u3 - 2.0 * u2 + u,
        -2.0 * u3 + 3.0 * u2,
        u3 - u2,
    ]
}

impl PathSegment {
    /// The segment from point `i` to point `i + 1` of `points` (`i` is clamped to the last
    /// segment; a path has at least two points).
    pub fn new(points: &[PathPoint], i: usize) -> Self {
        let last = points.len().saturating_sub(1);
        let i = i.min(last.saturating_sub(1));
        let at = |x: usize| &points[x.min(last)];
        let (a, b) = (at(i), at(i + 1));
        let pos = |q: &PathPoint| q.base_from_target.translation.vector;
        // Tangents per segment: central differences inside, second-order one-sided
        // differences at the ends (first-order for a two-point path).
        let tangent = |x: usize, f: &dyn Fn(&PathPoint) -> Vector3<f64>| {
            if last < 2 {
                f(at(1)) - f(at(0))
            } else if x == 0 {
                (f(at(1)) * 4.0 - f(at(0)) * 3.0 - f(at(2))) / 2.0
            } else if x >= last {
                (f(at(last)) * 3.0 - f(at(last - 1)) * 4.0 + f(at(last - 2))) / 2.0
            } else {
                (f(at(x + 1)) - f(at(x - 1))) / 2.0
            }
        };
        let nrm = |q: &PathPoint| q.normal;
        let rot = |x: usize| at(x).base_from_target.rotation;
        // Body-frame rotation vector of segment x (x + 1 <= last).
        let omega = |x: usize| (rot(x).inverse() * rot(x + 1)).scaled_axis();
        let w_i = omega(i);
        let w_prev = if i == 0 { w_i } else { omega(i - 1) };
        let w_next = if i + 2 > last { w_i } else { omega(i + 1) };
        Self {
            p: [pos(a), pos(b), tangent(i, &pos), tangent(i + 1, &pos)],
            n: [nrm(a), nrm(b), tangent(i, &nrm), tangent(i + 1, &nrm)],
            r0: rot(i),
            w: [0.5 * (w_prev + w_i), w_i, 0.5 * (w_i + w_next)],
        }
    }

    /// Position (m) and unit normal at `u`.
    #[inline]
    pub fn position_normal(&self, u: f64) -> (Vector3<f64>, Vector3<f64>) {
        let h = hermite(u);
        let p = self.p[0] * h[0] + self.p[2] * h[1] + self.p[1] * h[2] + self.p[3] * h[3];
        let n = self.n[0] * h[0] + self.n[2] * h[1] + self.n[1] * h[2] + self.n[3] * h[3];
        let len = n.norm();
        (p, if len > 1e-12 { n / len } else { self.n[0] })
    }

    /// Rotation at `u`.
    #[inline]
    pub fn rotation(&self, u: f64) -> Rotation3<f64> {
        let h = hermite(u);
        let w = self.w[0] * h[1] + self.w[1] * h[2] + self.w[2] * h[3];
        self.r0 * Rotation3::from_scaled_axis(w)
    }

    /// The target pose at `u` shifted by `offset_m` along the interpolated normal.
    #[inline]
    pub fn adjusted_pose(&self, u: f64, offset_m: f64) -> Pose {
        let (p, n) = self.position_normal(u);
        Pose::from_parts(Translation3::from(p + n * offset_m), self.rotation(u))
    }
}

/// What is wrong with a path; `row` is the 1-based data row (not counting the header).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PathError {
    /// The file could not be parsed at all.
    #[error("cannot parse path file: {0}")]
    Parse(String),
    /// The CSV header is not one of the accepted forms.
    #[error("path CSV header must be `t,x,y,z,qw,qx,qy,qz` or `t,x,y,z,qw,qx,qy,qz,nx,ny,nz`, got `{0}`")]
    Header(String),
    /// A row has a problem.
    #[error("path row {row} (t = {t_s} s): {reason}")]
    Row {
        /// 1-based data row.
        row: usize,
        /// The row's time, if it could be read (NaN otherwise).
        t_s: f64,
        /// What is wrong.
        reason: String,
    },
    /// Fewer than two points.
    #[error("a path needs at least 2 points, got {0}")]
    TooShort(usize),
    /// The resampling interval does not fit the path.
    #[error("sampling interval: {0}")]
    Interval(String),
    /// A built-in path's shape parameter is unusable (names it).
    #[error("{0}")]
    Shape(String),
}

/// A validated path.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    points: Vec<PathPoint>,
}

/// The JSON path file schema (columnar, so numpy arrays map to it directly).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathFile {
    /// Times, seconds.
    pub t_s: Vec<f64>,
    /// Positions, metres.
    pub position_m: Vec<[f64; 3]>,
    /// Orientations, unit quaternions `[w, x, y, z]`.
    pub quaternion_wxyz: Vec<[f64; 4]>,
    /// Optional normals (default: the target frame's z axis).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal: Option<Vec<[f64; 3]>>,
}

fn row_err(row: usize, t_s: f64, reason: impl Into<String>) -> PathError {
    PathError::Row {
        row,
        t_s,
        reason: reason.into(),
    }
}

/// The centre of the paper's circle, metres: (0.6, 0, 0.1) (DESIGN.md section 3).
pub const PAPER_CIRCLE_CENTER_M: [f64; 3] = [0.6, 0.0, 0.1];

impl Path {
    /// Builds a path from raw rows, validating every row (the first bad row is named).
    ///
    /// # Errors
    /// [`PathError::Row`] for non-finite values, quaternions whose norm is off by more than
    /// 1e-6, times that do not increase strictly or are not multiples of 1 ms, zero normals.
    pub fn from_rows(
        t_s: &[f64],
        position_m: &[[f64; 3]],
        quaternion_wxyz: &[[f64; 4]],
        normal: Option<&[[f64; 3]]>,
    ) -> Result<Self, PathError> {
        let n = t_s.len();
        if position_m.len() != n
            || quaternion_wxyz.len() != n
            || normal.is_some_and(|v| v.len() != n)
        {
            return Err(PathError::Parse(format!(
                "columns have different lengths: t_s {n}, position_m {}, quaternion_wxyz {}{}",
                position_m.len(),
                quaternion_wxyz.len(),
                normal.map_or(String::new(), |v| format!(", normal {}", v.len()))
            )));
        }
        if n < 2 {
            return Err(PathError::TooShort(n));
        }
        let mut points = Vec::with_capacity(n);
        for r in 0..n {
            let row = r + 1;
            let t = t_s[r];
            if !t.is_finite() {
                return Err(row_err(row, t, "time is not finite"));
            }
            if !position_m[r].iter().all(|v| v.is_finite()) {
                return Err(row_err(row, t, "position is not finite"));
            }
            let [w, x, y, z] = quaternion_wxyz[r];
            let qn = (w * w + x * x + y * y + z * z).sqrt();
            if !qn.is_finite() {
                return Err(row_err(row, t, "quaternion is not finite"));
            }
            if (qn - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
                return Err(row_err(
                    row,
                    t,
                    format!("quaternion norm is {qn}, not 1 (tolerance 1e-6)"),
                ));
            }
            let ticks = t / COMM_PERIOD_S;
            if (ticks - ticks.round()).abs() > 1e-6 {
                return Err(row_err(
                    row,
                    t,
                    "time is not a multiple of the 1 ms communication period",
                ));
            }
            if r > 0 && t <= t_s[r - 1] {
                return Err(row_err(
                    row,
                    t,
                    format!("time does not increase (previous row: {} s)", t_s[r - 1]),
                ));
            }
            let rot =
                UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z)).to_rotation_matrix();
            let nrm = match normal {
                Some(ns) => {
                    let v = Vector3::from(ns[r]);
                    if !v.iter().all(|c| c.is_finite()) {
                        return Err(row_err(row, t, "normal is not finite"));
                    }
                    let len = v.norm();
                    if len < 1e-9 {
                        return Err(row_err(row, t, "normal is zero"));
                    }
                    v / len
                }
                None => rot.matrix().column(2).into_owned(),
            };
            points.push(PathPoint {
                t_s: t,
                base_from_target: Pose::from_parts(
                    Translation3::from(Vector3::from(position_m[r])),
                    rot,
                ),
                normal: nrm,
            });
        }
        Ok(Self { points })
    }

    /// A path of `points` (a plan's, say): at least two, times finite and increasing, poses
    /// and normals finite.
    ///
    /// # Errors
    /// [`PathError::TooShort`], or [`PathError::Row`] naming the first bad point.
    pub fn from_points(points: Vec<PathPoint>) -> Result<Self, PathError> {
        if points.len() < 2 {
            return Err(PathError::TooShort(points.len()));
        }
        for (r, p) in points.iter().enumerate() {
            let finite = p.t_s.is_finite()
                && p.base_from_target
                    .to_homogeneous()
                    .iter()
                    .all(|v| v.is_finite())
                && p.normal.iter().all(|v| v.is_finite());
            if !finite {
                return Err(row_err(r + 1, p.t_s, "a value is not finite"));
            }
            if r > 0 && p.t_s <= points[r - 1].t_s {
                return Err(row_err(r + 1, p.t_s, "time does not increase"));
            }
        }
        Ok(Self { points })
    }

    /// Builds a path from points that are already valid (used for built-in paths).
    pub(crate) fn from_points_unchecked(points: Vec<PathPoint>) -> Self {
        Self { points }
    }

    /// Parses a CSV path file (see the module documentation).
    ///
    /// # Errors
    /// [`PathError`] naming the first bad row.
    pub fn from_csv_str(text: &str) -> Result<Self, PathError> {
        let mut lines = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'));
        let header = lines.next().ok_or(PathError::TooShort(0))?;
        let cols: Vec<String> = header
            .split(',')
            .map(|c| c.trim().to_ascii_lowercase())
            .collect();
        let base = ["t", "x", "y", "z", "qw", "qx", "qy", "qz"];
        let with_normal = match cols.len() {
            8 if cols.iter().zip(base).all(|(c, b)| c == b) => false,
            11 if cols
                .iter()
                .zip(base.iter().chain(&["nx", "ny", "nz"]))
                .all(|(c, b)| c == b) =>
            {
                true
            }
            _ => return Err(PathError::Header(header.to_string())),
        };
        let (mut t, mut p, mut q, mut nrm) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (r, line) in lines.enumerate() {
            let row = r + 1;
            let vals: Result<Vec<f64>, _> =
                line.split(',').map(|v| v.trim().parse::<f64>()).collect();
            let vals =
                vals.map_err(|e| row_err(row, f64::NAN, format!("not a number: {e} in `{line}`")))?;
            if vals.len() != cols.len() {
                return Err(row_err(
                    row,
                    vals.first().copied().unwrap_or(f64::NAN),
                    format!("{} values, the header has {}", vals.len(), cols.len()),
                ));
            }
            t.push(vals[0]);
            p.push([vals[1], vals[2], vals[3]]);
            q.push([vals[4], vals[5], vals[6], vals[7]]);
            if with_normal {
                nrm.push([vals[8], vals[9], vals[10]]);
            }
        }
        Self::from_rows(&t, &p, &q, with_normal.then_some(&nrm[..]))
    }

    /// Parses a JSON path file (see [`PathFile`]).
    ///
    /// # Errors
    /// [`PathError`] naming the first bad row.
    pub fn from_json_str(text: &str) -> Result<Self, PathError> {
        let f: PathFile =
            serde_json::from_str(text).map_err(|e| PathError::Parse(e.to_string()))?;
        Self::from_rows(
            &f.t_s,
            &f.position_m,
            &f.quaternion_wxyz,
            f.normal.as_deref(),
        )
    }

    /// The path as a JSON file value.
    pub fn to_file(&self) -> PathFile {
        PathFile {
            t_s: self.points.iter().map(|p| p.t_s).collect(),
            position_m: self
                .points
                .iter()
                .map(|p| p.base_from_target.translation.vector.into())
                .collect(),
            quaternion_wxyz: self
                .points
                .iter()
                .map(|p| {
                    let q = UnitQuaternion::from_rotation_matrix(&p.base_from_target.rotation);
                    [q.w, q.i, q.j, q.k]
                })
                .collect(),
            normal: Some(self.points.iter().map(|p| p.normal.into()).collect()),
        }
    }

    /// The paper's test path (eq. 9; DESIGN.md section 3), sampled every `dt_s` over `t_max_s`:
    /// one turn of a 0.1 m circle at z = 0.1 m centred on (0.6, 0), probe pointing down,
    /// `th(t) = 2 pi t / t_max - pi`; normal = tool z = (0, 0, -1).
    ///
    /// # Errors
    /// [`PathError::Interval`] if `dt_s` does not divide `t_max_s` into whole 1 ms periods.
    pub fn paper_circle(t_max_s: f64, dt_s: f64) -> Result<Self, PathError> {
        Self::paper_circle_at(t_max_s, dt_s, PAPER_CIRCLE_CENTER_M)
    }

    /// [`Path::paper_circle`] with its centre moved to `center_m` (the paper's is
    /// [`PAPER_CIRCLE_CENTER_M`]); the same radius, orientation and timing.
    ///
    /// # Errors
    /// As [`Path::paper_circle`].
    pub fn paper_circle_at(t_max_s: f64, dt_s: f64, center_m: [f64; 3]) -> Result<Self, PathError> {
        Self::paper_circle_with(t_max_s, dt_s, center_m, 1.0)
    }

    /// [`Path::paper_circle_at`] with the probe turning `probe_turns` times about its own axis
    /// over the circle instead of once (its x axis at angle `probe_turns * th`). One turn is
    /// more than the KUKA LBR arms' joints can absorb (their plans end about 90 % of the way
    /// round); 0.75 turns plan.
    ///
    /// # Errors
    /// As [`Path::paper_circle`].
    pub fn paper_circle_with(
        t_max_s: f64,
        dt_s: f64,
        center_m: [f64; 3],
        probe_turns: f64,
    ) -> Result<Self, PathError> {
        if !center_m.iter().all(|v| v.is_finite()) {
            return Err(PathError::Shape(
                "the circle's centre needs three finite numbers x, y, z in metres".into(),
            ));
        }
        if !probe_turns.is_finite() {
            return Err(PathError::Shape(
                "the probe's turns must be a finite number".into(),
            ));
        }
        let n = sample_count(t_max_s, dt_s)?;
        let [cx, cy, cz] = center_m;
        let points = (0..=n)
            .map(|i| {
                let t = i as f64 * dt_s;
                let th = 2.0 * PI * t / t_max_s - PI;
                let (s, c) = th.sin_cos();
                let (sr, cr) = if probe_turns == 1.0 {
                    (s, c)
                } else {
                    (probe_turns * th).sin_cos()
                };
                #[rustfmt::skip]
                let r = Matrix3::new(
                    cr, sr, 0.0,
                    sr, -cr, 0.0,
                    0.0, 0.0, -1.0,
                );
                PathPoint {
                    t_s: t,
                    base_from_target: Pose::from_parts(
                        Translation3::new(cx + 0.1 * c, cy + 0.1 * s, cz),
                        Rotation3::from_matrix_unchecked(r),
                    ),
                    normal: Vector3::new(0.0, 0.0, -1.0),
                }
            })
            .collect();
        Ok(Self::from_points_unchecked(points))
    }

    /// Resamples the path every `dt_s` from its first time: positions and normals linearly,
    /// rotations by slerp. The duration must be a whole number of intervals.
    ///
    /// # Errors
    /// [`PathError::Interval`] when `dt_s` is not a positive multiple of 1 ms or does not
    /// divide the duration.
    pub fn resample(&self, dt_s: f64) -> Result<Self, PathError> {
        let t0 = self.points[0].t_s;
        let duration = self.duration_s();
        let n = sample_count(duration, dt_s)?;
        if n + 1 == self.points.len()
            && self
                .points
                .iter()
                .enumerate()
                .all(|(i, p)| (p.t_s - (t0 + i as f64 * dt_s)).abs() < 1e-9)
        {
            // Already sampled at dt: keep the poses exactly.
            return Ok(self.clone());
        }
        let mut seg = 0usize;
        let mut points = Vec::with_capacity(n + 1);
        for i in 0..=n {
            let t = t0 + i as f64 * dt_s;
            while seg + 2 < self.points.len() && self.points[seg + 1].t_s < t - 1e-12 {
                seg += 1;
            }
            let (a, b) = (&self.points[seg], &self.points[seg + 1]);
            let u = ((t - a.t_s) / (b.t_s - a.t_s)).clamp(0.0, 1.0);
            if !(1e-9..=1.0 - 1e-9).contains(&u) {
                // On an input sample: keep its pose exactly.
                let src = if u < 0.5 { a } else { b };
                points.push(PathPoint { t_s: t, ..*src });
                continue;
            }
            let qa = UnitQuaternion::from_rotation_matrix(&a.base_from_target.rotation);
            let qb = UnitQuaternion::from_rotation_matrix(&b.base_from_target.rotation);
            let q = UnitQuaternion::new_normalize(qa.slerp(&qb, u).into_inner());
            let (p, nrm) = a.lerp_position_normal(b, u);
            points.push(PathPoint {
                t_s: t,
                base_from_target: Pose::from_parts(Translation3::from(p), q.to_rotation_matrix()),
                normal: nrm,
            });
        }
        Ok(Self::from_points_unchecked(points))
    }

    /// The sampling points.
    pub fn points(&self) -> &[PathPoint] {
        &self.points
    }

    /// Number of points (`n + 1`).
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Always false: a path has at least two points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Time of the last point minus time of the first, seconds.
    pub fn duration_s(&self) -> f64 {
        self.points[self.points.len() - 1].t_s - self.points[0].t_s
    }
}

/// `n = round(duration / dt)` after checking that `dt` is a whole number of 1 ms periods and
/// divides the duration.
fn sample_count(duration_s: f64, dt_s: f64) -> Result<usize, PathError> {
    if !(dt_s.is_finite() && dt_s >= COMM_PERIOD_S - 1e-12) {
        return Err(PathError::Interval(format!(
            "dt = {dt_s} s must be at least 0.001 s"
        )));
    }
    let ticks = dt_s / COMM_PERIOD_S;
    if (ticks - ticks.round()).abs() > 1e-6 {
        return Err(PathError::Interval(format!(
            "dt = {dt_s} s is not a multiple of the 1 ms communication period"
        )));
    }
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(PathError::Interval(format!(
            "duration {duration_s} s must be positive"
        )));
    }
    let n = (duration_s / dt_s).round();
    if (n * dt_s - duration_s).abs() > 1e-9 || n < 1.0 {
        return Err(PathError::Interval(format!(
            "dt = {dt_s} s does not divide the path duration {duration_s} s into whole intervals"
        )));
    }
    Ok(n as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooth_segments_meet_the_points_are_c1_and_follow_the_circle() {
        let dt = 0.01;
        let p = Path::paper_circle(10.0, dt).unwrap();
        let pts = p.points();
        let circle = |t: f64| {
            let th = 2.0 * PI * t / 10.0 - PI;
            Vector3::new(0.6 + 0.1 * th.cos(), 0.1 * th.sin(), 0.1)
        };
        let (mut worst, mut worst_end) = (0.0f64, 0.0f64);
        for i in [0usize, 1, 10, 500, 998, 999] {
            let seg = PathSegment::new(pts, i);
            // Both ends exactly.
            let (a, _) = seg.position_normal(0.0);
            let (b, _) = seg.position_normal(1.0);
            assert!((a - pts[i].base_from_target.translation.vector).norm() < 1e-15);
            assert!((b - pts[i + 1].base_from_target.translation.vector).norm() < 1e-15);
            let ra = seg.rotation(0.0);
            let rb = seg.rotation(1.0);
            assert!((ra.matrix() - pts[i].base_from_target.rotation.matrix()).norm() < 1e-12);
            assert!((rb.matrix() - pts[i + 1].base_from_target.rotation.matrix()).norm() < 1e-12);
            for k in 0..=20 {
                let u = f64::from(k) / 20.0;
                let t = (i as f64 + u) * dt;
                let (x, n) = seg.position_normal(u);
                if i == 0 || i == 999 {
                    worst_end = worst_end.max((x - circle(t)).norm());
                } else {
                    worst = worst.max((x - circle(t)).norm());
                }
                assert!((n - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-15);
                // The rotation turns at the circle's constant rate.
                let th = 2.0 * PI * t / 10.0 - PI;
                let r = seg.rotation(u);
                assert!((r.matrix()[(0, 0)] - th.cos()).abs() < 1e-12, "{i} {u}");
                assert!((r.matrix()[(1, 0)] - th.sin()).abs() < 1e-12, "{i} {u}");
            }
        }
        // Chords of a 0.1 m circle at 6.3 mrad per point leave it by 5e-7 m; the cubic by far
        // less (the one-sided tangents at the two ends cost a little more there).
        assert!(worst < 1e-9, "{worst}");
        assert!(worst_end < 1e-8, "{worst_end}");
        // C1 across a sampling point: one-sided derivatives agree.
        let h = 1e-6;
        let left = PathSegment::new(pts, 499);
        let right = PathSegment::new(pts, 500);
        let dl = (left.position_normal(1.0).0 - left.position_normal(1.0 - h).0) / h;
        let dr = (right.position_normal(h).0 - right.position_normal(0.0).0) / h;
        assert!(
            (dl - dr).norm() < 1e-9 * dl.norm().max(1.0) + 1e-9,
            "{dl} {dr}"
        );
    }

    #[test]
    fn paper_circle_matches_eq_9() {
        let p = Path::paper_circle(10.0, 0.01).unwrap();
        assert_eq!(p.len(), 1001);
        let first = p.points()[0].base_from_target;
        assert!((first.translation.vector - Vector3::new(0.5, 0.0, 0.1)).norm() < 1e-15);
        let mid = p.points()[250].base_from_target; // th = -pi/2
        assert!((mid.translation.vector - Vector3::new(0.6, -0.1, 0.1)).norm() < 1e-12);
        crate::pose::check_pose(&mid, "pose").unwrap();
        assert_eq!(p.points()[10].normal, Vector3::new(0.0, 0.0, -1.0));
    }

    #[test]
    fn csv_round_trip_and_resampling() {
        let circle = Path::paper_circle(1.0, 0.1).unwrap();
        let f = circle.to_file();
        let mut csv = String::from("t,x,y,z,qw,qx,qy,qz,nx,ny,nz\n");
        for i in 0..f.t_s.len() {
            let (p, q, n) = (
                f.position_m[i],
                f.quaternion_wxyz[i],
                f.normal.as_ref().unwrap()[i],
            );
            csv += &format!(
                "{},{},{},{},{},{},{},{},{},{},{}\n",
                f.t_s[i], p[0], p[1], p[2], q[0], q[1], q[2], q[3], n[0], n[1], n[2]
            );
        }
        let back = Path::from_csv_str(&csv).unwrap();
        for (a, b) in back.points().iter().zip(circle.points()) {
            let (ep, er) = crate::pose::pose_error(&a.base_from_target, &b.base_from_target);
            assert!(ep < 1e-15 && er < 1e-14);
        }
        let fine = back.resample(0.05).unwrap();
        assert_eq!(fine.len(), 21);
        assert!((fine.points()[1].t_s - 0.05).abs() < 1e-12);
        let json = serde_json::to_string(&circle.to_file()).unwrap();
        assert_eq!(Path::from_json_str(&json).unwrap().len(), 11);
    }

    #[test]
    fn bad_rows_are_named() {
        let head = "t,x,y,z,qw,qx,qy,qz\n";
        let ok = "0.0,0.5,0,0.1,0,1,0,0\n";
        let cases = [
            (format!("{head}{ok}0.01,0.5,nan,0.1,0,1,0,0\n"), "row 2", "not finite"),
            (format!("{head}{ok}0.01,0.5,0,0.1,0,1.1,0,0\n"), "row 2", "quaternion norm"),
            (format!("{head}{ok}0.0,0.5,0,0.1,0,1,0,0\n"), "row 2", "does not increase"),
            (format!("{head}{ok}0.0105,0.5,0,0.1,0,1,0,0\n"), "row 2", "multiple of the 1 ms"),
            (format!("{head}{ok}0.01,0.5,0,0.1,0,1,0\n"), "row 2", "7 values"),
            (format!("{head}{ok}0.01,0.5,zero,0.1,0,1,0,0\n"), "row 2", "not a number"),
            (
                "t,x,y,z,qw,qx,qy,qz,nx,ny,nz\n0,0.5,0,0.1,0,1,0,0,0,0,-1\n0.01,0.5,0,0.1,0,1,0,0,0,0,0\n".to_string(),
                "row 2",
                "normal is zero",
            ),
            ("t,x,y\n0,1,2\n".to_string(), "header", "header"),
            (format!("{head}{ok}"), "at least 2", "at least 2"),
        ];
        for (text, want_row, want_reason) in cases {
            let e = Path::from_csv_str(&text).unwrap_err().to_string();
            assert!(e.contains(want_row) && e.contains(want_reason), "{e}");
        }
    }

    #[test]
    fn resampling_interval_must_fit() {
        let p = Path::paper_circle(10.0, 0.01).unwrap();
        assert!(p.resample(0.0105).is_err());
        assert!(p.resample(0.003).is_err());
        assert!(Path::paper_circle(10.0, 0.0).is_err());
    }
}
