//! A simulated (or real) run, analysed: Cartesian errors (the paper's Figs. 13-14), the CSV
//! log at 1 kHz, `summary.json`, and the figures (Figs. 6/12, 7, 13, 14).

use std::io::Write;
use std::path::{Path, PathBuf};

use flexpath_core::kinematics::fk_tool;
use flexpath_core::path::PathSegment;
use flexpath_core::plan::PlanHead;
use flexpath_core::{Joints, RobotModel};
use flexpath_rt::sim::{CycleLog, RunResult};
use nalgebra::Vector3;
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;

use crate::rows::{InMemory, RunRows};
use crate::{ensure_font, Error, Result};

/// Cartesian positions and errors of one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CycleError {
    /// Expected target position: nominal path interpolated in time plus the requested offset
    /// (interpolated linearly between sampling points) along the interpolated normal, m.
    pub expected_m: Vector3<f64>,
    /// Target position of the commanded joints, m.
    pub actual_m: Vector3<f64>,
    /// `|actual - expected|`, m.
    pub error_m: f64,
    /// Interpolation error: the executor's reference joints vs the expected path, m.
    pub interpolation_m: f64,
    /// Compensation error: the commanded joints vs the reference joints, m.
    pub compensation_m: f64,
    /// Distance of the commanded target position from the offset path (the nominal path
    /// shifted by this cycle's requested offset), wherever along the path it is closest, m.
    pub path_m: f64,
}

/// Cycle errors from `(actual, expected)` positions (for runs that are not plan executions,
/// such as the baseline: the whole error counts as compensation, none as interpolation).
pub fn errors_from_positions(pairs: &[(Vector3<f64>, Vector3<f64>)]) -> Vec<CycleError> {
    pairs
        .iter()
        .map(|(a, e)| CycleError {
            expected_m: *e,
            actual_m: *a,
            error_m: (a - e).norm(),
            interpolation_m: 0.0,
            compensation_m: (a - e).norm(),
            path_m: (a - e).norm(),
        })
        .collect()
}

/// The offset path at path time `s_s`: the smooth nominal path ([`PathSegment`], as the
/// executor interpolates it) shifted by `offset_m` along its normal, m.
pub fn offset_path_at(plan: &PlanHead, s_s: f64, offset_m: f64) -> Vector3<f64> {
    let n = plan.n();
    let x = (s_s / plan.grid.dt_s).clamp(0.0, n as f64);
    let i = (x.floor() as usize).min(n.saturating_sub(1));
    let (p, nrm) = PathSegment::new(&plan.path, i).position_normal(x - i as f64);
    p + nrm * offset_m
}

/// Distance from `x` to the offset path (offset `offset_m`) within two sampling intervals of
/// path time `s_s`: a scan at a twentieth of an interval, then a golden-section refinement.
pub fn distance_to_offset_path(plan: &PlanHead, x: &Vector3<f64>, s_s: f64, offset_m: f64) -> f64 {
    let dt = plan.grid.dt_s;
    let end = plan.path[plan.n()].t_s;
    let f = |s: f64| (offset_path_at(plan, s.clamp(0.0, end), offset_m) - x).norm();
    let h = dt / 20.0;
    let (mut best_s, mut best) = (s_s, f(s_s));
    for k in -40..=40 {
        let s = s_s + f64::from(k) * h;
        let v = f(s);
        if v < best {
            best = v;
            best_s = s;
        }
    }
    let (mut a, mut b) = (best_s - h, best_s + h);
    let g = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..40 {
        let (c, d) = (b - g * (b - a), a + g * (b - a));
        if f(c) < f(d) {
            b = d;
        } else {
            a = c;
        }
    }
    best.min(f(0.5 * (a + b)))
}

/// The Cartesian errors of every cycle of `run`: against the offset path at the cycle's path
/// time (time-indexed) and wherever along the path it is closest.
pub fn analyse(plan: &PlanHead, model: &RobotModel, run: &RunResult) -> Vec<CycleError> {
    run.log
        .iter()
        .map(|c| cycle_error(plan, model, c))
        .collect()
}

/// The Cartesian errors of one cycle (see [`analyse`]).
pub fn cycle_error(plan: &PlanHead, model: &RobotModel, c: &CycleLog) -> CycleError {
    let expected = offset_path_at(plan, c.s_s, c.offset_m);
    let actual = fk_tool(model, &c.q).translation.vector;
    let reference = fk_tool(model, &c.q_ref).translation.vector;
    let error_m = (actual - expected).norm();
    CycleError {
        expected_m: expected,
        actual_m: actual,
        error_m,
        interpolation_m: (reference - expected).norm(),
        compensation_m: (actual - reference).norm(),
        path_m: if error_m < 1e-9 {
            error_m
        } else {
            distance_to_offset_path(plan, &actual, c.s_s, c.offset_m)
        },
    }
}

/// Per-joint maxima of `|value| / limit` (positions: normalized to `[-1, 1]` over the range).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LimitUse {
    /// Position, `|2q - (max + min)| / (max - min)`.
    pub q: Joints,
    /// Velocity.
    pub qd: Joints,
    /// Acceleration.
    pub qdd: Joints,
    /// Jerk.
    pub qddd: Joints,
}

/// Maximum and RMS of an error series, m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorStats {
    /// Largest.
    pub max_m: f64,
    /// Root mean square.
    pub rms_m: f64,
}

impl ErrorStats {
    /// Largest and RMS of a series of distances.
    pub fn of(v: impl Iterator<Item = f64>) -> Self {
        stats(v)
    }
}

fn stats(v: impl Iterator<Item = f64>) -> ErrorStats {
    let mut acc = StatsAcc::default();
    v.for_each(|x| acc.add(x));
    acc.stats()
}

/// [`ErrorStats`] of a series seen one value at a time.
#[derive(Debug, Clone, Copy, Default)]
pub struct StatsAcc {
    max: f64,
    sum: f64,
    n: usize,
}

impl StatsAcc {
    /// Adds a value.
    pub fn add(&mut self, x: f64) {
        self.max = self.max.max(x);
        self.sum += x * x;
        self.n += 1;
    }

    /// The largest and the RMS of the values added (zeros for none).
    pub fn stats(&self) -> ErrorStats {
        ErrorStats {
            max_m: self.max,
            rms_m: if self.n > 0 {
                (self.sum / self.n as f64).sqrt()
            } else {
                0.0
            },
        }
    }
}

/// Compute time per cycle, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ComputeStats {
    /// Median.
    pub median_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Largest.
    pub max_us: f64,
}

/// Whether a cycle is in the steady part of a run: the path rate at 1, between the start and
/// end ramps (and before any stop).
pub fn is_steady(c: &flexpath_rt::sim::CycleLog) -> bool {
    c.rate >= 1.0 - 1e-12
}

/// How smooth the commands are: per cycle, the largest ratio over the joints of the
/// (backward-difference) acceleration and jerk to their limits, and how often each joint's
/// acceleration changes sign.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Smoothness {
    /// 99th percentile over the whole run of `max_j |qdd_j| / qdd_max_j`.
    pub qdd_p99: f64,
    /// 99th percentile over the whole run of `max_j |qddd_j| / qddd_max_j`.
    pub qddd_p99: f64,
    /// The same over the steady part (path rate 1).
    pub steady_qdd_p99: f64,
    /// The same over the steady part.
    pub steady_qddd_p99: f64,
    /// Sign changes of each joint's acceleration per second in the steady part (values below
    /// 0.1 % of the limit count as zero and change nothing).
    pub steady_qdd_sign_changes_per_s: Joints,
}

/// [`Smoothness`] of a run.
pub fn smoothness(model: &RobotModel, run: &RunResult) -> Smoothness {
    let mut acc = SmoothnessAcc::new(model);
    run.log.iter().for_each(|c| acc.add(c));
    acc.finish()
}

/// [`Smoothness`] of rows seen one at a time: the per-cycle ratios are kept (32 bytes a
/// cycle) for the exact percentiles.
#[derive(Debug, Clone)]
struct SmoothnessAcc {
    limits: flexpath_core::robot::JointLimits,
    qdd: Vec<f64>,
    qddd: Vec<f64>,
    steady_qdd: Vec<f64>,
    steady_qddd: Vec<f64>,
    last_sign: Joints,
    changes: [u64; 7],
}

impl SmoothnessAcc {
    fn new(model: &RobotModel) -> Self {
        Self {
            limits: *model.limits(),
            qdd: Vec::new(),
            qddd: Vec::new(),
            steady_qdd: Vec::new(),
            steady_qddd: Vec::new(),
            last_sign: [0.0; 7],
            changes: [0; 7],
        }
    }

    fn add(&mut self, c: &CycleLog) {
        let l = &self.limits;
        let ratio =
            |v: &Joints, lim: &Joints| (0..7).map(|j| v[j].abs() / lim[j]).fold(0.0, f64::max);
        let (a, j) = (
            ratio(&c.qdd, &l.qdd_max_rad_s2),
            ratio(&c.qddd, &l.qddd_max_rad_s3),
        );
        self.qdd.push(a);
        self.qddd.push(j);
        if !is_steady(c) {
            return;
        }
        self.steady_qdd.push(a);
        self.steady_qddd.push(j);
        for k in 0..7 {
            let v = c.qdd[k];
            if v.abs() < 1e-3 * l.qdd_max_rad_s2[k] {
                continue;
            }
            if self.last_sign[k] != 0.0 && v.signum() != self.last_sign[k] {
                self.changes[k] += 1;
            }
            self.last_sign[k] = v.signum();
        }
    }

    fn finish(self) -> Smoothness {
        let p99 = |mut v: Vec<f64>| {
            if v.is_empty() {
                return 0.0;
            }
            v.sort_by(f64::total_cmp);
            v[((v.len() as f64 - 1.0) * 0.99).round() as usize]
        };
        let steady_s = self.steady_qdd.len().max(1) as f64 * flexpath_rt::CYCLE_S;
        Smoothness {
            steady_qdd_sign_changes_per_s: std::array::from_fn(|k| {
                self.changes[k] as f64 / steady_s
            }),
            qdd_p99: p99(self.qdd),
            qddd_p99: p99(self.qddd),
            steady_qdd_p99: p99(self.steady_qdd),
            steady_qddd_p99: p99(self.steady_qddd),
        }
    }
}

/// How a run ended and how it came to rest.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StopSummary {
    /// Why it ended, in words.
    pub reason: String,
    /// `"end"` (the end ramp at the last point), `"path"` (a requested stop, decelerated along
    /// the path), `"joints"` (every joint braked on its own: a fault, or a stop along the path
    /// that did not come to rest in time), `"robot"` (the robot stopped itself).
    pub mode: String,
    /// When the stop was requested, seconds (`None` for a run that ran to the end).
    pub requested_at_s: Option<f64>,
    /// When the motion was at rest, seconds.
    pub at_rest_s: f64,
    /// From the request to rest, seconds (`None` without a request).
    pub time_to_rest_s: Option<f64>,
    /// Largest distance from the offset path between the request and rest, m (`None` without
    /// a request).
    pub max_path_distance_m: Option<f64>,
}

/// Wall time of a run against the path's own duration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Duration {
    /// The run, from the first moving cycle to rest, seconds.
    pub run_s: f64,
    /// The path at its own speed, seconds.
    pub path_s: f64,
    /// `run_s - path_s` (the cost of starting and ending at rest, and of settling).
    pub extra_s: f64,
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    /// `"paper"` or `"ruckig"`.
    pub compensator: String,
    /// How the offsets were made.
    pub offsets: String,
    /// The path's end was reached and the motion came to rest.
    pub finished: bool,
    /// Cycles run.
    pub cycles: usize,
    /// The plan's step bound.
    pub d: i32,
    /// Largest ratio of each quantity to its limit, per joint.
    pub max_ratio: LimitUse,
    /// Cycles whose command broke any limit.
    pub cycles_over_limit: u64,
    /// Distance of the commanded flange (target frame) from the offset path, over the whole
    /// run (start, end and any stop included): the figure a person reads first.
    pub path_distance: ErrorStats,
    /// Total Cartesian error against the offset path at the cycle's path time (time-indexed),
    /// over the whole run.
    pub error: ErrorStats,
    /// The time-indexed error in the steady part (path rate 1, between the ramps).
    pub steady_error: ErrorStats,
    /// Interpolation part.
    pub interpolation_error: ErrorStats,
    /// Compensation part.
    pub compensation_error: ErrorStats,
    /// Accelerations and jerks of the commands.
    pub smoothness: Smoothness,
    /// How long the run took.
    pub duration: Duration,
    /// How it ended.
    pub stop: StopSummary,
    /// Offsets clamped.
    pub clamps: u64,
    /// Offsets held (missing or NaN).
    pub holds: u64,
    /// Cycles whose manifold interpolation fell back to the unfiltered q7 or to joint
    /// interpolation.
    pub manifold_fallbacks: u64,
    /// How far the reference went from the joint interpolation between the plan's nodes,
    /// largest over the joints (the smoothing of the manifold interpolation), rad.
    pub node_deviation_max_rad: f64,
    /// Compute time per cycle (executor, compensator, monitor).
    pub compute: ComputeStats,
    /// The fault that stopped the run, if any.
    pub fault: Option<String>,
    /// An estimate of the error the offsets themselves make unavoidable (see
    /// [`offset_bound`]), over the steady part.
    pub offset_bound: OffsetBound,
    /// With a scene or self-collision checking: the commands' closest approach (every 1 kHz
    /// command checked with exact distances).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub clearance: Option<flexpath_core::collision::Sweep>,
    /// With the clearance guard: the smallest margin it certified for the commands it let
    /// through, the motion to each and the joint brake's box around it, metres
    /// ([`flexpath_rt::control::RunOutcome::guard_margin_m`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub guard_margin_m: Option<f64>,
    /// Force following (or a run on simulated tissue): the contact force's statistics.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub force: Option<ForceSummary>,
    /// The plan file that was run (`flexpath view` and `flexpath mcap` of the run directory
    /// use it); `None` for a plan that came from no file (the Python package's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plan: Option<PlanFile>,
    /// How the run read the plan's nodes, in words (through a window of layers, or whole),
    /// and why the window failed if it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plan_read: Option<String>,
}

/// Which plan file a run ran: its absolute path and a checksum of its bytes, so that a reader
/// of the run directory finds the plan and notices when the file has since changed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct PlanFile {
    /// The file's absolute path.
    pub file: String,
    /// SHA-256 of its bytes, 64 hex digits.
    pub sha256: String,
}

impl PlanFile {
    /// The reference of the plan file at `path`.
    ///
    /// # Errors
    /// [`Error::Io`] if it cannot be read.
    pub fn of(path: &Path) -> Result<Self> {
        use sha2::Digest as _;
        // In pieces: a long scan's plan file need not fit in memory.
        let mut file = std::fs::File::open(path).map_err(io_err(path))?;
        let mut hash = sha2::Sha256::new();
        let mut buf = vec![0u8; 1 << 20];
        loop {
            let got = std::io::Read::read(&mut file, &mut buf).map_err(io_err(path))?;
            if got == 0 {
                break;
            }
            hash.update(&buf[..got]);
        }
        let abs = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        Ok(Self {
            file: abs.display().to_string(),
            sha256: hex(&hash.finalize()),
        })
    }

    /// The checksum of a plan file's bytes as [`PlanFile::sha256`] holds it. (Not a CRC-32:
    /// plan files end with their own, so the CRC-32 of every whole plan file is the same
    /// constant.)
    pub fn checksum(bytes: &[u8]) -> String {
        use sha2::Digest as _;
        hex(&sha2::Sha256::digest(bytes))
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A run's contact force, from the tissue model's force in simulation (`force_true_n`) or the
/// measured one on a robot (`force_n`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ForceSummary {
    /// `"tissue model"` (simulation: the law's force, without the sensor's noise) or
    /// `"measured"`.
    pub source: String,
    /// The target, N (NaN for the position-only baseline, which has none: then 5 N is used
    /// for the error, see `target_used_n`).
    pub target_n: f64,
    /// The target the errors are taken against, N.
    pub target_used_n: f64,
    /// When the force first reached the target, seconds (None: never).
    pub first_contact_s: Option<f64>,
    /// RMS of the force minus the target after that, to the end of the run (start, end ramp
    /// and any stop included), N.
    pub rms_error_n: f64,
    /// The largest force after that, N.
    pub max_n: f64,
    /// The smallest force while in contact after that, N.
    pub min_n: f64,
    /// Time without contact (the force below the contact threshold) after that, seconds.
    pub contact_lost_s: f64,
    /// The contact threshold used, N.
    pub contact_n: f64,
    /// Time the force was outside the target +-1 N after that, seconds.
    pub outside_1n_s: f64,
    /// Times the force rose above the ceiling.
    pub ceiling_events: u64,
    /// The ceiling, N.
    pub ceiling_n: f64,
    /// The same figures over the steady part only (after the first contact, at path rate 1:
    /// between the start and end ramps, and before any stop): the run's start and end, where
    /// the path time runs slower and the loop updates less often, are left out of these (and
    /// only of these).
    pub steady: Option<ForceStats>,
    /// The force loop's counters and last stiffness estimate (force following only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub follower: Option<flexpath_rt::force::ForceCounts>,
    /// The tissue and surface (simulation).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tissue: Option<String>,
    /// The surface's motion (simulation).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub surface: Option<String>,
}

/// A stretch of a run's contact force against the target.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ForceStats {
    /// RMS of the force minus the target, N.
    pub rms_error_n: f64,
    /// The smallest force while in contact, N.
    pub min_n: f64,
    /// The largest force, N.
    pub max_n: f64,
    /// Time without contact, seconds.
    pub contact_lost_s: f64,
    /// How long the stretch is, seconds.
    pub duration_s: f64,
}

impl ForceStats {
    /// Over the forces `f` (NaN skipped), against `target`, contact below `contact_n`.
    fn of(f: impl Iterator<Item = f64>, target: f64, contact_n: f64) -> Option<Self> {
        let (mut se, mut n, mut max, mut min, mut lost) =
            (0.0, 0usize, f64::NEG_INFINITY, f64::INFINITY, 0usize);
        for f in f.filter(|f| f.is_finite()) {
            se += (f - target).powi(2);
            n += 1;
            max = max.max(f);
            if f < contact_n {
                lost += 1;
            } else {
                min = min.min(f);
            }
        }
        (n > 0).then(|| Self {
            rms_error_n: (se / n as f64).sqrt(),
            min_n: if min.is_finite() { min } else { f64::NAN },
            max_n: max,
            contact_lost_s: lost as f64 * flexpath_rt::CYCLE_S,
            duration_s: n as f64 * flexpath_rt::CYCLE_S,
        })
    }
}

/// The contact force's statistics of `run` against `target_n`, counting time below
/// `contact_n` as contact lost and rises above `ceiling_n` as ceiling events; `None` when the
/// run has no force at all.
pub fn force_summary(
    run: &RunResult,
    target_n: f64,
    contact_n: f64,
    ceiling_n: f64,
) -> Option<ForceSummary> {
    let Ok(s) = force_summary_rows(&InMemory::log(&run.log), target_n, contact_n, ceiling_n);
    s
}

/// [`force_summary`] of a run's rows: two passes, keeping the force and a flag of every cycle
/// from the first contact on (9 bytes a cycle).
///
/// # Errors
/// The rows could not be read.
pub fn force_summary_rows<R: RunRows + ?Sized>(
    rows: &R,
    target_n: f64,
    contact_n: f64,
    ceiling_n: f64,
) -> std::result::Result<Option<ForceSummary>, R::Error> {
    let (mut simulated, mut measured) = (false, false);
    rows.visit(&mut |c, _| {
        simulated |= c.force_true_n.is_finite();
        measured |= c.force_n.is_finite();
    })?;
    if !simulated && !measured {
        return Ok(None);
    }
    let force = |c: &CycleLog| {
        if simulated {
            c.force_true_n
        } else {
            c.force_n
        }
    };
    let target = if target_n.is_finite() { target_n } else { 5.0 };
    // From the first cycle that reaches the target on: each cycle's force and whether it is
    // in the steady part.
    let mut first_contact_s = None;
    let mut after: Vec<(f64, bool)> = Vec::new();
    rows.visit(&mut |c, _| {
        let f = force(c);
        if first_contact_s.is_none() && f >= target {
            first_contact_s = Some(c.t_s);
        }
        if first_contact_s.is_some() {
            after.push((f, is_steady(c)));
        }
    })?;
    let whole = ForceStats::of(after.iter().map(|a| a.0), target, contact_n);
    let steady = ForceStats::of(after.iter().filter(|a| a.1).map(|a| a.0), target, contact_n);
    let (mut outside, mut events, mut above) = (0usize, 0u64, false);
    for &(f, _) in after.iter().filter(|a| a.0.is_finite()) {
        outside += usize::from((f - target).abs() > 1.0);
        if f > ceiling_n && !above {
            events += 1;
        }
        above = f > ceiling_n;
    }
    let ms = |k: usize| k as f64 * flexpath_rt::CYCLE_S;
    Ok(Some(ForceSummary {
        source: if simulated {
            "tissue model"
        } else {
            "measured"
        }
        .into(),
        target_n,
        target_used_n: target,
        first_contact_s,
        rms_error_n: whole.map_or(f64::NAN, |w| w.rms_error_n),
        max_n: whole.map_or(f64::NAN, |w| w.max_n),
        min_n: whole.map_or(f64::NAN, |w| w.min_n),
        contact_lost_s: whole.map_or(0.0, |w| w.contact_lost_s),
        contact_n,
        outside_1n_s: ms(outside),
        ceiling_events: events,
        ceiling_n,
        steady,
        follower: None,
        tissue: None,
        surface: None,
    }))
}

/// An estimate of the position error that no controller which follows the offsets as they
/// arrive can avoid: at each sampling point where the executor joins the offsets linearly
/// (they jump around, see [`flexpath_rt::executor::SMOOTH_OFFSET_ACCEL_M_S2`]) the requested
/// offset's velocity along the normal changes by `dv` (the change is known only when it
/// happens). A tool that was moving with the old velocity can accelerate along the normal
/// by at most `A` (from the joint acceleration limits at that configuration, orientation held:
/// [`flexpath_core::kinematics::max_tool_acceleration_along`]), so within the following
/// segment of length `dt` it falls behind by at least `max over tau <= dt of (dv tau - A
/// tau^2 / 2)`: `dv^2 / (2 A)` if it can match the new velocity within the segment, `dv dt - A
/// dt^2 / 2` otherwise. The estimate leaves out jerk limits and the acceleration the path
/// itself needs (both would make it larger) and velocity-product terms, and assumes the tool
/// was on the path at the change; it is physics, not a proof.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OffsetBound {
    /// The largest estimate over the sampling points, m.
    pub max_m: f64,
    /// Where, seconds (0 if no sampling point was in the window).
    pub t_s: f64,
    /// The offset velocity step there, m/s.
    pub dv_m_s: f64,
    /// The tool's acceleration capacity along the normal there, m/s^2.
    pub accel_m_s2: f64,
}

/// [`OffsetBound`] of a run, over the sampling points the run passed in its steady part
/// (path rate 1).
pub fn offset_bound(plan: &PlanHead, model: &RobotModel, run: &RunResult) -> OffsetBound {
    let mut acc = OffsetBoundAcc::new(plan);
    run.log.iter().for_each(|c| acc.add(c));
    acc.finish(plan, model)
}

/// What [`OffsetBound`] needs of the row at which the path time reached a sampling point.
#[derive(Debug, Clone, Copy)]
struct Reached {
    q: Joints,
    offset_m: f64,
    steady: bool,
}

/// [`OffsetBound`] of rows seen one at a time (a row kept per sampling point).
#[derive(Debug, Clone)]
struct OffsetBoundAcc {
    dt: f64,
    reached: Vec<Option<Reached>>,
    next: usize,
}

impl OffsetBoundAcc {
    fn new(plan: &PlanHead) -> Self {
        Self {
            dt: plan.grid.dt_s,
            reached: vec![None; plan.n() + 1],
            next: 0,
        }
    }

    fn add(&mut self, c: &CycleLog) {
        while self.next < self.reached.len() && c.s_s >= self.next as f64 * self.dt - 1e-9 {
            self.reached[self.next] = Some(Reached {
                q: c.q,
                offset_m: c.offset_m,
                steady: is_steady(c),
            });
            self.next += 1;
        }
    }

    fn finish(&self, plan: &PlanHead, model: &RobotModel) -> OffsetBound {
        let mut out = OffsetBound {
            max_m: 0.0,
            t_s: 0.0,
            dv_m_s: 0.0,
            accel_m_s2: f64::INFINITY,
        };
        let dt = plan.grid.dt_s;
        let n = plan.n();
        let at = |i: usize| self.reached.get(i).copied().flatten();
        let y = |i: usize| {
            if i == 0 {
                at(1).map(|_| 0.0)
            } else {
                at(i).map(|c| c.offset_m)
            }
        };
        for i in 1..n {
            let (Some(c), Some(y0), Some(y1), Some(y2)) = (at(i), y(i - 1), y(i), y(i + 1)) else {
                continue;
            };
            if !c.steady {
                continue;
            }
            let dv = ((y2 - y1) - (y1 - y0)).abs() / dt;
            // The executor joins offsets that change smoothly by a C1 curve (no velocity step,
            // nothing unavoidable to first order); only where it joins them linearly does the
            // offset's velocity step at the point.
            if dv == 0.0 || dv * dt <= flexpath_rt::executor::SMOOTH_OFFSET_ACCEL_M_S2 * dt * dt {
                continue;
            }
            let a = flexpath_core::kinematics::max_tool_acceleration_along(
                model,
                &c.q,
                &plan.path[i].normal,
                &model.limits().qdd_max_rad_s2,
            );
            let e = if dv / a <= dt {
                dv * dv / (2.0 * a)
            } else {
                dv * dt - a * dt * dt / 2.0
            };
            if e > out.max_m {
                out = OffsetBound {
                    max_m: e,
                    t_s: i as f64 * dt,
                    dv_m_s: dv,
                    accel_m_s2: a,
                };
            }
        }
        out
    }
}

/// A run's per-cycle errors ([`analyse`]) and its summary ([`summarize`]), with the
/// clearance of every command when the run was checked against a scene (`checker`).
pub fn analysed(
    model: &RobotModel,
    plan: &PlanHead,
    run: &RunResult,
    compensator: &str,
    offsets: &str,
    checker: Option<&flexpath_core::collision::Checker>,
) -> (Vec<CycleError>, RunSummary) {
    let errors = analyse(plan, model, run);
    let rows = InMemory::new(&run.log, &errors);
    let Ok(summary) = summary_of_rows(model, plan, run, &rows, compensator, offsets, checker);
    (errors, summary)
}

/// The summary of a run whose rows are `rows` ([`summarize_rows`]), with the clearance of
/// every command when the run was checked against a scene (`checker`; a second pass over the
/// rows).
///
/// # Errors
/// The rows could not be read.
pub fn summary_of_rows<R: RunRows + ?Sized>(
    model: &RobotModel,
    plan: &PlanHead,
    run: &RunResult,
    rows: &R,
    compensator: &str,
    offsets: &str,
    checker: Option<&flexpath_core::collision::Checker>,
) -> std::result::Result<RunSummary, R::Error> {
    let mut summary = summarize_rows(model, plan, run, rows, compensator, offsets)?;
    if let Some(checker) = checker {
        let mut sweep = flexpath_core::collision::SweepAcc::default();
        rows.visit(&mut |c, _| sweep.add(checker, &c.q))?;
        summary.clearance = Some(sweep.finish(checker, true));
    }
    Ok(summary)
}

/// Builds the summary of a run.
pub fn summarize(
    model: &RobotModel,
    plan: &PlanHead,
    run: &RunResult,
    errors: &[CycleError],
    compensator: &str,
    offsets: &str,
) -> RunSummary {
    let Ok(summary) = summarize_rows(
        model,
        plan,
        run,
        &InMemory::new(&run.log, errors),
        compensator,
        offsets,
    );
    summary
}

/// Builds the summary of a run from its rows, in one pass over them: `run` says how it
/// ended (its own `log` is not read; a run whose log was spilled has none), `rows` hold
/// every cycle with its errors. Besides a few numbers it keeps 36 bytes a cycle (for exact
/// percentiles) and one row's joints per sampling point.
///
/// # Errors
/// The rows could not be read.
pub fn summarize_rows<R: RunRows + ?Sized>(
    model: &RobotModel,
    plan: &PlanHead,
    run: &RunResult,
    rows: &R,
    compensator: &str,
    offsets: &str,
) -> std::result::Result<RunSummary, R::Error> {
    let l = model.limits();
    let mut u = LimitUse {
        q: [0.0; 7],
        qd: [0.0; 7],
        qdd: [0.0; 7],
        qddd: [0.0; 7],
    };
    let mut ns: Vec<u32> = Vec::with_capacity(rows.len());
    let (mut first_t, mut first_move_t, mut last_t) = (None, None, None);
    let mut path_distance = StatsAcc::default();
    let mut error = StatsAcc::default();
    let mut steady_error = StatsAcc::default();
    let mut interpolation_error = StatsAcc::default();
    let mut compensation_error = StatsAcc::default();
    let mut smooth = SmoothnessAcc::new(model);
    let mut bound = OffsetBoundAcc::new(plan);
    let during_stop = |t: f64| run.stop_requested_s.is_some_and(|r| t >= r);
    let mut stop_path_m = 0.0f64;
    rows.visit(&mut |c, e| {
        for j in 0..7 {
            let range = l.q_max_rad[j] - l.q_min_rad[j];
            u.q[j] = u.q[j].max((2.0 * c.q[j] - (l.q_max_rad[j] + l.q_min_rad[j])).abs() / range);
            u.qd[j] = u.qd[j].max(c.qd[j].abs() / l.qd_max_rad_s[j]);
            u.qdd[j] = u.qdd[j].max(c.qdd[j].abs() / l.qdd_max_rad_s2[j]);
            u.qddd[j] = u.qddd[j].max(c.qddd[j].abs() / l.qddd_max_rad_s3[j]);
        }
        ns.push(c.compute_ns);
        first_t.get_or_insert(c.t_s);
        if first_move_t.is_none() && c.qd.iter().any(|v| v.abs() > 1e-9) {
            first_move_t = Some(c.t_s);
        }
        last_t = Some(c.t_s);
        path_distance.add(e.path_m);
        error.add(e.error_m);
        if is_steady(c) {
            steady_error.add(e.error_m);
        }
        interpolation_error.add(e.interpolation_m);
        compensation_error.add(e.compensation_m);
        smooth.add(c);
        bound.add(c);
        if during_stop(c.t_s) {
            stop_path_m = stop_path_m.max(e.path_m);
        }
    })?;
    ns.sort_unstable();
    let pick = |f: f64| {
        ns.get(((ns.len() as f64 - 1.0) * f).round() as usize)
            .map_or(0.0, |&v| f64::from(v) / 1e3)
    };
    // From the cycle before the first that moves (the first cycle if none does).
    let run_s = last_t.unwrap_or(0.0)
        - first_move_t
            .or(first_t)
            .map_or(0.0, |t| t - flexpath_rt::CYCLE_S);
    let path_s = plan.path[plan.n()].t_s - plan.path[0].t_s;
    Ok(RunSummary {
        compensator: compensator.into(),
        offsets: offsets.into(),
        finished: run.finished,
        cycles: rows.len(),
        d: plan.d,
        max_ratio: u,
        cycles_over_limit: run.violation_cycles,
        path_distance: path_distance.stats(),
        error: error.stats(),
        steady_error: steady_error.stats(),
        interpolation_error: interpolation_error.stats(),
        compensation_error: compensation_error.stats(),
        smoothness: smooth.finish(),
        duration: Duration {
            run_s,
            path_s,
            extra_s: run_s - path_s,
        },
        stop: StopSummary {
            reason: run.stop_reason.clone(),
            mode: run.stop_mode.as_str().into(),
            requested_at_s: run.stop_requested_s,
            at_rest_s: run.at_rest_s,
            time_to_rest_s: run.stop_requested_s.map(|r| run.at_rest_s - r),
            max_path_distance_m: run.stop_requested_s.map(|_| stop_path_m),
        },
        clamps: run.clamps,
        holds: run.holds,
        manifold_fallbacks: run.manifold_fallbacks,
        node_deviation_max_rad: run.node_deviation_max_rad,
        guard_margin_m: run.guard_margin_m,
        compute: ComputeStats {
            median_us: pick(0.5),
            p99_us: pick(0.99),
            max_us: pick(1.0),
        },
        fault: run.fault.map(|f| f.to_string()),
        offset_bound: bound.finish(plan, model),
        clearance: None,
        force: None,
        plan: None,
        plan_read: None,
    })
}

pub(crate) fn io_err(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes the 1 kHz log as CSV (pandas: `pd.read_csv(path)`).
///
/// Columns: `t`, `q1..q7`, `qd1..qd7`, `qdd1..qdd7`, `qddd1..qddd7` (commanded, backward
/// differences), `qref1..qref7` (before compensation), `qmeas1..qmeas7` (measured; the
/// commands themselves in a simulation), `x,y,z` (target frame of the
/// commands), `ex,ey,ez` (expected), `error`, `error_interp`, `error_comp` (m),
/// `path_distance` (m, from the offset path wherever it is closest), `s` (path time, s),
/// `rate` (`ds/dt`), `point`, `offset_index`, `offset_m` (requested offset), `clamped`,
/// `held`, `violation`; force following: `force_n` (measured normal force, tared), `force_true_n`
/// (simulation: the tissue law's force), `force_target_n`, `surface_m` (simulation: where the
/// undeformed skin is along the normal), `contact` (NaN and 0 without force following).
///
/// # Errors
/// [`Error::Io`].
pub fn write_csv(path: &Path, run: &RunResult, errors: &[CycleError]) -> Result<()> {
    write_csv_rows(path, &InMemory::new(&run.log, errors))
}

/// [`write_csv`] of a run's rows.
///
/// # Errors
/// [`Error::Io`], or the rows could not be read.
pub fn write_csv_rows<R: RunRows + ?Sized>(path: &Path, rows: &R) -> Result<()>
where
    R::Error: Into<Error>,
{
    let f = std::fs::File::create(path).map_err(io_err(path))?;
    let mut w = std::io::BufWriter::new(f);
    let columns = csv_columns();
    let kinds: Vec<ColumnKind> = columns.iter().map(|(_, k)| *k).collect();
    let header: Vec<&str> = columns.iter().map(|(n, _)| n.as_str()).collect();
    w.write_all((header.join(",") + "\n").as_bytes())
        .map_err(io_err(path))?;
    let mut values = Vec::with_capacity(CSV_COLUMNS);
    let mut line = String::new();
    let mut written = Ok(());
    rows.visit(&mut |c, e| {
        if written.is_err() {
            return;
        }
        values.clear();
        csv_row(c, e, &mut values);
        line.clear();
        for (i, (v, kind)) in values.iter().zip(&kinds).enumerate() {
            if i > 0 {
                line.push(',');
            }
            use std::fmt::Write as _;
            let _ = match kind {
                ColumnKind::Time => write!(line, "{v:.3}"),
                ColumnKind::Value if v.is_nan() => write!(line, "nan"),
                ColumnKind::Value => write!(line, "{v:.9e}"),
                ColumnKind::Error => write!(line, "{v:.6e}"),
                ColumnKind::Integer => write!(line, "{}", *v as i64),
            };
        }
        line.push('\n');
        written = w.write_all(line.as_bytes());
    })
    .map_err(Into::into)?;
    written.map_err(io_err(path))?;
    w.flush().map_err(io_err(path))
}

/// How a column of `sim.csv` is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColumnKind {
    /// Seconds, to the millisecond.
    Time,
    /// A measured or commanded value, 10 significant digits.
    Value,
    /// A distance from the path, 7 significant digits.
    Error,
    /// An index or a 0/1 flag.
    Integer,
}

/// Columns of `sim.csv` (and of the Python package's `Run.table`).
pub const CSV_COLUMNS: usize = 66;

/// The names and kinds of the columns of `sim.csv`, in order.
pub fn csv_columns() -> Vec<(String, ColumnKind)> {
    let mut out = vec![("t".to_string(), ColumnKind::Time)];
    for name in ["q", "qd", "qdd", "qddd", "qref", "qmeas"] {
        for j in 1..=7 {
            out.push((format!("{name}{j}"), ColumnKind::Value));
        }
    }
    for name in ["x", "y", "z", "ex", "ey", "ez"] {
        out.push((name.into(), ColumnKind::Value));
    }
    for name in ["error", "error_interp", "error_comp", "path_distance"] {
        out.push((name.into(), ColumnKind::Error));
    }
    for name in ["s", "rate"] {
        out.push((name.into(), ColumnKind::Value));
    }
    for name in ["point", "offset_index"] {
        out.push((name.into(), ColumnKind::Integer));
    }
    out.push(("offset_m".into(), ColumnKind::Value));
    for name in ["clamped", "held", "violation"] {
        out.push((name.into(), ColumnKind::Integer));
    }
    for name in ["force_n", "force_true_n", "force_target_n", "surface_m"] {
        out.push((name.into(), ColumnKind::Value));
    }
    out.push(("contact".into(), ColumnKind::Integer));
    out
}

/// Appends one cycle's row of `sim.csv` ([`CSV_COLUMNS`] values, unrounded) to `out`.
pub fn csv_row(c: &CycleLog, e: &CycleError, out: &mut Vec<f64>) {
    out.push(c.t_s);
    for arr in [&c.q, &c.qd, &c.qdd, &c.qddd, &c.q_ref, &c.q_measured] {
        out.extend_from_slice(arr);
    }
    out.extend(e.actual_m.iter().chain(e.expected_m.iter()));
    out.extend([
        e.error_m,
        e.interpolation_m,
        e.compensation_m,
        e.path_m,
        c.s_s,
        c.rate,
        f64::from(c.point),
        f64::from(c.offset_index),
        c.offset_m,
        f64::from(u8::from(c.clamped)),
        f64::from(u8::from(c.held)),
        f64::from(u8::from(c.violation)),
        c.force_n,
        c.force_true_n,
        c.force_target_n,
        c.surface_m,
        f64::from(u8::from(c.contact)),
    ]);
}

/// Every `step`-th index so that a series has at most `max` points.
fn decimate(len: usize, max: usize) -> impl Iterator<Item = usize> {
    (0..len).step_by(decimation_step(len, max))
}

/// The step of [`decimate`].
fn decimation_step(len: usize, max: usize) -> usize {
    len.div_ceil(max.max(1)).max(1)
}

/// Points of Fig. 7 (joints), Figs. 6/12 (path) and Figs. 13-14 (errors).
const JOINT_POINTS: usize = 2500;
const PATH_POINTS: usize = 3000;
const ERROR_POINTS: usize = 4000;

/// The low and high ends of a series.
#[derive(Debug, Clone, Copy)]
struct Span {
    lo: f64,
    hi: f64,
}

impl Span {
    const EMPTY: Self = Self {
        lo: f64::INFINITY,
        hi: f64::NEG_INFINITY,
    };

    fn add(&mut self, v: f64) {
        self.lo = self.lo.min(v);
        self.hi = self.hi.max(v);
    }

    /// The axis range: padded by 5 % (at least 1 mm), `-1..1 mm` for an empty series.
    fn axis(&self) -> std::ops::Range<f64> {
        let pad = ((self.hi - self.lo) * 0.05).max(1e-3);
        let (lo, hi) = if self.lo.is_finite() && self.hi.is_finite() {
            (self.lo, self.hi)
        } else {
            (0.0, 0.0)
        };
        (lo - pad)..(hi + pad)
    }
}

/// What the run figures draw, gathered in one pass over the rows: each figure's rows thinned
/// as it thins them, and the ranges over every row.
#[derive(Debug, Clone)]
struct PlotRows {
    t_end: f64,
    joints: Vec<CycleLog>,
    path: Vec<(f64, CycleError)>,
    errors: Vec<(f64, CycleError)>,
    /// `min(expected, actual)` of x, y and z over every row.
    x: Span,
    y: Span,
    z: Span,
    /// The lowest commanded z and the highest of either.
    z_actual_lo: f64,
    z_hi: f64,
    /// The largest error of any kind (at least ten times the floor).
    error_max: f64,
}

impl PlotRows {
    fn of<R: RunRows + ?Sized>(rows: &R) -> std::result::Result<Self, R::Error> {
        let n = rows.len();
        let steps = [
            decimation_step(n, JOINT_POINTS),
            decimation_step(n, PATH_POINTS),
            decimation_step(n, ERROR_POINTS),
        ];
        let mut p = Self {
            t_end: 1.0,
            joints: Vec::new(),
            path: Vec::new(),
            errors: Vec::new(),
            x: Span::EMPTY,
            y: Span::EMPTY,
            z: Span::EMPTY,
            z_actual_lo: f64::INFINITY,
            z_hi: f64::NEG_INFINITY,
            error_max: ERROR_FLOOR_M * 10.0,
        };
        let mut i = 0usize;
        rows.visit(&mut |c, e| {
            if i % steps[0] == 0 {
                p.joints.push(*c);
            }
            if i % steps[1] == 0 {
                p.path.push((c.t_s, *e));
            }
            if i % steps[2] == 0 {
                p.errors.push((c.t_s, *e));
            }
            p.t_end = c.t_s;
            p.x.add(e.expected_m.x.min(e.actual_m.x));
            p.y.add(e.expected_m.y.min(e.actual_m.y));
            p.z.add(e.expected_m.z.min(e.actual_m.z));
            p.z_actual_lo = p.z_actual_lo.min(e.actual_m.z);
            p.z_hi = p.z_hi.max(e.actual_m.z.max(e.expected_m.z));
            p.error_max = p
                .error_max
                .max(e.error_m.max(e.interpolation_m).max(e.compensation_m));
            i += 1;
        })?;
        p.t_end = p.t_end.max(0.01);
        Ok(p)
    }
}

const JOINT_COLORS: [RGBColor; 7] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];

type DrawResult<DB> =
    std::result::Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// Fig. 7: q, qd, qdd, qddd of every joint normalized by its limits to [-1, 1].
fn draw_joints<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    model: &RobotModel,
    (t_end, rows): (f64, &[CycleLog]),
    title: &str,
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 20))?;
    let l = model.limits();
    let panels = root.split_evenly((4, 1));
    for (p, (name, pick)) in panels.iter().zip([
        ("q normalized", 0usize),
        ("qd / qd_max", 1),
        ("qdd / qdd_max", 2),
        ("qddd / qddd_max", 3),
    ]) {
        let mut chart = ChartBuilder::on(p)
            .margin(6)
            .x_label_area_size(28)
            .y_label_area_size(44)
            .build_cartesian_2d(0.0..t_end, -1.05..1.05)?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc(name)
            .label_style(("sans-serif", 12))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        for j in 0..7 {
            let value = |c: &flexpath_rt::sim::CycleLog| match pick {
                0 => {
                    (2.0 * c.q[j] - (l.q_max_rad[j] + l.q_min_rad[j]))
                        / (l.q_max_rad[j] - l.q_min_rad[j])
                }
                1 => c.qd[j] / l.qd_max_rad_s[j],
                2 => c.qdd[j] / l.qdd_max_rad_s2[j],
                _ => c.qddd[j] / l.qddd_max_rad_s3[j],
            };
            let s = chart.draw_series(LineSeries::new(
                rows.iter().map(|c| (c.t_s, value(c))),
                JOINT_COLORS[j].stroke_width(1),
            ))?;
            if pick == 0 {
                s.label(format!("joint {}", j + 1)).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 16, y)], JOINT_COLORS[j])
                });
            }
        }
        if pick == 0 {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.8))
                .label_font(("sans-serif", 11))
                .draw()?;
        }
    }
    root.present()
}

/// Figs. 6/12: the target path against the expected adjusted path (x-y projection and the
/// position along the normal direction z over time).
fn draw_path<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    p: &PlotRows,
    title: &str,
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 20))?;
    let (left, right) = root.split_horizontally(520);
    let (xs, ys) = (p.x.axis(), p.y.axis());
    let mut chart = ChartBuilder::on(&left)
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .caption("x-y projection", ("sans-serif", 15))
        .build_cartesian_2d(xs, ys)?;
    chart
        .configure_mesh()
        .x_desc("x [m]")
        .y_desc("y [m]")
        .label_style(("sans-serif", 12))
        .draw()?;
    chart
        .draw_series(LineSeries::new(
            p.path.iter().map(|(_, e)| (e.expected_m.x, e.expected_m.y)),
            BLUE.stroke_width(3),
        ))?
        .label("expected")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLUE));
    chart
        .draw_series(LineSeries::new(
            p.path.iter().map(|(_, e)| (e.actual_m.x, e.actual_m.y)),
            RED.stroke_width(1),
        ))?
        .label("commanded")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .label_font(("sans-serif", 12))
        .draw()?;

    let t_end = p.t_end;
    let zs = p.z.axis();
    let zs = zs.start.min(p.z_actual_lo)..zs.end.max(p.z_hi);
    let mut chart = ChartBuilder::on(&right)
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .caption(
            "height z over time (the offset direction of the paper circle)",
            ("sans-serif", 15),
        )
        .build_cartesian_2d(0.0..t_end, zs)?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc("z [m]")
        .label_style(("sans-serif", 12))
        .draw()?;
    chart.draw_series(LineSeries::new(
        p.path.iter().map(|(t, e)| (*t, e.expected_m.z)),
        BLUE.stroke_width(3),
    ))?;
    chart.draw_series(LineSeries::new(
        p.path.iter().map(|(t, e)| (*t, e.actual_m.z)),
        RED.stroke_width(1),
    ))?;
    root.present()
}

/// Smallest error the log-scale error figures show, m (below: drawn at this floor).
const ERROR_FLOOR_M: f64 = 1e-10;

/// Figs. 13-14: the Cartesian error over time, total and split, on a logarithmic scale (errors
/// range from rounding, 1e-15 m, to millimetres).
fn draw_errors<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    p: &PlotRows,
    title: &str,
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 20))?;
    let t_end = p.t_end;
    let y = (ERROR_FLOOR_M..p.error_max * 3.0).log_scale();
    let floor = |v: f64| v.max(ERROR_FLOOR_M);
    let panels = root.split_evenly((2, 1));
    let mut top = ChartBuilder::on(&panels[0])
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(70)
        .caption(
            "flange error: time-indexed |commanded - expected| (Fig. 13) and distance from the offset path",
            ("sans-serif", 15),
        )
        .build_cartesian_2d(0.0..t_end, y.clone())?;
    top.configure_mesh()
        .x_desc("t [s]")
        .y_desc("error [m]")
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .label_style(("sans-serif", 12))
        .draw()?;
    top.draw_series(LineSeries::new(
        p.errors.iter().map(|(t, e)| (*t, floor(e.error_m))),
        BLACK.stroke_width(1),
    ))?
    .label("time-indexed")
    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK));
    top.draw_series(LineSeries::new(
        p.errors.iter().map(|(t, e)| (*t, floor(e.path_m))),
        GREEN.stroke_width(1),
    ))?
    .label("distance from the offset path")
    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], GREEN));
    top.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .label_font(("sans-serif", 12))
        .draw()?;
    let mut bottom = ChartBuilder::on(&panels[1])
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(70)
        .caption(
            "interpolation error and compensation error (Fig. 14)",
            ("sans-serif", 15),
        )
        .build_cartesian_2d(0.0..t_end, y)?;
    bottom
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc("error [m]")
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .label_style(("sans-serif", 12))
        .draw()?;
    bottom
        .draw_series(LineSeries::new(
            p.errors.iter().map(|(t, e)| (*t, floor(e.compensation_m))),
            RED.stroke_width(1),
        ))?
        .label("compensation")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED));
    bottom
        .draw_series(LineSeries::new(
            p.errors.iter().map(|(t, e)| (*t, floor(e.interpolation_m))),
            BLUE.stroke_width(1),
        ))?
        .label("interpolation")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLUE));
    bottom
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .label_font(("sans-serif", 12))
        .draw()?;
    root.present()
}

/// Writes only `fig7_joints` (PNG and SVG) into `dir`: for runs without a Cartesian analysis,
/// such as the baseline.
///
/// # Errors
/// [`Error::Io`] or [`Error::Draw`] naming the file.
pub fn draw_joints_figure(
    dir: &Path,
    model: &RobotModel,
    run: &RunResult,
    label: &str,
) -> Result<Vec<PathBuf>> {
    ensure_font();
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let title = format!("Joint motion normalized by the limits ({label})");
    let t_end = run.log.last().map_or(1.0, |c| c.t_s).max(0.01);
    let rows: Vec<CycleLog> = decimate(run.log.len(), JOINT_POINTS)
        .map(|i| run.log[i])
        .collect();
    let mut files = Vec::new();
    png_and_svg!(files, dir, "fig7_joints", (1100, 1000), |a| draw_joints(
        a,
        model,
        (t_end, &rows),
        &title
    ));
    Ok(files)
}

/// Writes `fig7_joints`, `fig12_path` and `fig13_14_errors` as PNG and SVG into `dir`.
///
/// # Errors
/// [`Error::Io`] or [`Error::Draw`] naming the file.
pub fn draw_run(
    dir: &Path,
    model: &RobotModel,
    run: &RunResult,
    errors: &[CycleError],
    label: &str,
) -> Result<Vec<PathBuf>> {
    draw_run_rows(dir, model, &InMemory::new(&run.log, errors), label)
}

/// [`draw_run`] of a run's rows (one pass over them).
///
/// # Errors
/// [`Error::Io`] or [`Error::Draw`] naming the file, or the rows could not be read.
pub fn draw_run_rows<R: RunRows + ?Sized>(
    dir: &Path,
    model: &RobotModel,
    rows: &R,
    label: &str,
) -> Result<Vec<PathBuf>>
where
    R::Error: Into<Error>,
{
    ensure_font();
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let p = PlotRows::of(rows).map_err(Into::into)?;
    let mut files = Vec::new();
    png_and_svg!(files, dir, "fig7_joints", (1100, 1000), |a| draw_joints(
        a,
        model,
        (p.t_end, &p.joints),
        &format!("Joint motion normalized by the limits ({label})")
    ));
    png_and_svg!(files, dir, "fig12_path", (1100, 520), |a| draw_path(
        a,
        &p,
        &format!("Target path: commanded vs expected ({label})")
    ));
    png_and_svg!(files, dir, "fig13_14_errors", (1100, 700), |a| draw_errors(
        a,
        &p,
        &format!("Cartesian error ({label})")
    ));
    Ok(files)
}

/// Figs. 8-10: one joint's normalized q, qd, qdd, qddd, side by side for several runs (for
/// example the baseline and the plan). Writes `{name}.png` and `{name}.svg` into `dir`.
///
/// # Errors
/// [`Error::Io`] or [`Error::Draw`].
pub fn draw_joint_comparison(
    dir: &Path,
    name: &str,
    model: &RobotModel,
    joint: usize,
    runs: &[(&str, &RunResult)],
) -> Result<Vec<PathBuf>> {
    ensure_font();
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let j = joint.min(6);
    let l = *model.limits();
    let png = dir.join(format!("{name}.png"));
    let size = (520 * runs.len().max(1) as u32, 900);
    draw_compare(
        BitMapBackend::new(&png, size).into_drawing_area(),
        &l,
        j,
        runs,
    )
    .map_err(|e| Error::Draw {
        path: png.clone(),
        message: format!("{e:?}"),
    })?;
    let svg = dir.join(format!("{name}.svg"));
    draw_compare(SVGBackend::new(&svg, size).into_drawing_area(), &l, j, runs).map_err(|e| {
        Error::Draw {
            path: svg.clone(),
            message: format!("{e:?}"),
        }
    })?;
    Ok(vec![png, svg])
}

fn draw_compare<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    l: &flexpath_core::robot::JointLimits,
    j: usize,
    runs: &[(&str, &RunResult)],
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let root = root.titled(
        &format!("Joint {}: normalized q, qd, qdd, qddd", j + 1),
        ("sans-serif", 20),
    )?;
    let cols = root.split_evenly((1, runs.len().max(1)));
    for (col, (label, run)) in cols.iter().zip(runs) {
        let rows = col.split_evenly((4, 1));
        let t_end = run.log.last().map_or(1.0, |c| c.t_s).max(0.01);
        let idx: Vec<usize> = decimate(run.log.len(), 2500).collect();
        for (r, (area, name)) in rows.iter().zip(["q", "qd", "qdd", "qddd"]).enumerate() {
            let mut chart = ChartBuilder::on(area)
                .margin(6)
                .caption(
                    if r == 0 {
                        (*label).to_string()
                    } else {
                        String::new()
                    },
                    ("sans-serif", 15),
                )
                .x_label_area_size(26)
                .y_label_area_size(40)
                .build_cartesian_2d(0.0..t_end, -1.05..1.05)?;
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc(name)
                .label_style(("sans-serif", 11))
                .draw()?;
            let value = |c: &flexpath_rt::sim::CycleLog| match r {
                0 => {
                    (2.0 * c.q[j] - (l.q_max_rad[j] + l.q_min_rad[j]))
                        / (l.q_max_rad[j] - l.q_min_rad[j])
                }
                1 => c.qd[j] / l.qd_max_rad_s[j],
                2 => c.qdd[j] / l.qdd_max_rad_s2[j],
                _ => c.qddd[j] / l.qddd_max_rad_s3[j],
            };
            chart.draw_series(LineSeries::new(
                idx.iter()
                    .map(|&x| (run.log[x].t_s, value(&run.log[x]).clamp(-1.05, 1.05))),
                JOINT_COLORS[j].stroke_width(1),
            ))?;
        }
    }
    root.present()
}

/// A run on simulated tissue whose rows were spilled ([`simulate_on_tissue_rows`]): the
/// run's `log` is empty, its rows (with their Cartesian errors) are in `rows`.
#[derive(Debug)]
pub struct TissueRows {
    /// How the run ended (no log).
    pub run: RunResult,
    /// Its rows.
    pub rows: crate::rows::SpilledRows,
    /// What it is, in words (the summary's `offsets`).
    pub label: String,
    /// Its contact force.
    pub force: ForceSummary,
    /// The position-only baseline beside force following (its rows have zero errors: only
    /// its force is reported).
    pub baseline: Option<Box<TissueRows>>,
}

/// `flexpath simulate --offsets force|preload` (and the Python `simulate(plan, "force")`):
/// `plan` on simulated tissue `contact` with force following `force` (or, with `preload_only`,
/// the position-only baseline alone), and the baseline beside force following. `stop`
/// raised stops the run along the path. Each run's rows are written to a temporary file as
/// it goes ([`crate::rows::Spill`]): memory does not grow with the path.
///
/// # Errors
/// [`Error::Setup`] for bad settings or a plan that cannot be executed, [`Error::Spill`] when
/// a temporary file cannot be made or written.
#[allow(clippy::too_many_arguments)]
pub fn simulate_on_tissue_rows<S: flexpath_core::plan::PlanSource + ?Sized>(
    plan: &S,
    model: &RobotModel,
    exec: &flexpath_rt::setup::ExecOptions,
    contact: &flexpath_rt::contact::ContactSim,
    force: &flexpath_rt::force::ForceConfig,
    preload_only: bool,
    options: &flexpath_rt::control::RunOptions,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<TissueRows> {
    use flexpath_rt::setup::{tissue_run_logged, TissueSource};
    force.check(plan.head())?;
    let head = plan.head();
    // One run with its rows spilled; `errors`: with their Cartesian errors.
    let spilled = |source: TissueSource,
                   options: &flexpath_rt::control::RunOptions,
                   errors: bool|
     -> Result<(
        RunResult,
        Option<flexpath_rt::force::ForceCounts>,
        crate::rows::SpilledRows,
    )> {
        let mut spill = crate::rows::Spill::new().map_err(Error::Spill)?;
        let mut failed = None;
        let (run, counts) = tissue_run_logged(
            plan,
            model,
            exec,
            contact,
            source,
            options,
            stop,
            &mut |c| {
                if failed.is_none() {
                    let e = if errors {
                        cycle_error(head, model, c)
                    } else {
                        CycleError::default()
                    };
                    failed = spill.push(c, &e).err();
                }
            },
        )?;
        if let Some(e) = failed {
            return Err(Error::Spill(e));
        }
        Ok((run, counts, spill.finish().map_err(Error::Spill)?))
    };
    let summary = |rows: &crate::rows::SpilledRows, target_n: f64| -> Result<ForceSummary> {
        let mut s =
            force_summary_rows(rows, target_n, force.contact_n, force.max_n)?.ok_or_else(|| {
                flexpath_rt::setup::SetupError::Option("the simulated tissue gave no force".into())
            })?;
        s.tissue = Some(contact.tissue.label());
        s.surface = Some(contact.surface.label());
        Ok(s)
    };
    let preload = TissueSource::Preload {
        force_n: force.target_n,
    };
    let what = format!(
        "{}, skin {}",
        contact.tissue.label(),
        contact.surface.label()
    );
    if preload_only {
        let (run, _, rows) = spilled(preload, options, true)?;
        let force = summary(&rows, f64::NAN)?;
        return Ok(TissueRows {
            run,
            rows,
            label: format!(
                "position only, preload {:.1} mm, {what}",
                contact.preload_m(force.target_used_n) * 1e3
            ),
            force,
            baseline: None,
        });
    }
    let (run, counts, rows) = spilled(TissueSource::Force(*force), options, true)?;
    let mut s = summary(&rows, force.target_n)?;
    s.follower = counts;
    // The baseline beside it, without the clearance guard's stop (it is for the force only).
    let no_guard = flexpath_rt::control::RunOptions {
        guard: None,
        ..options.clone()
    };
    let (b, _, b_rows) = spilled(preload, &no_guard, false)?;
    let bs = summary(&b_rows, f64::NAN)?;
    Ok(TissueRows {
        run,
        rows,
        label: format!("force following {} N, {what}", force.target_n),
        force: s,
        baseline: Some(Box::new(TissueRows {
            run: b,
            rows: b_rows,
            label: String::new(),
            force: bs,
            baseline: None,
        })),
    })
}

/// `summary` as JSON with the baseline's force statistics inside its `force` (as
/// `force.baseline`), the form of `summary.json` for a run on simulated tissue.
pub fn summary_with_baseline(
    summary: &RunSummary,
    baseline: Option<&ForceSummary>,
) -> serde_json::Value {
    let mut v = serde_json::to_value(summary).unwrap_or(serde_json::Value::Null);
    if let (Some(b), Some(force)) = (baseline, v.get_mut("force").and_then(|f| f.as_object_mut())) {
        force.insert(
            "baseline".into(),
            serde_json::to_value(b).unwrap_or(serde_json::Value::Null),
        );
    }
    v
}
