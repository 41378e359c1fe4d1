//! The plan executor: per 1 ms cycle, the path time advances ([`crate::timing`]), the policy
//! is looked up (O(1)) when a sampling point is passed, with the offset clamped to what the
//! plan guarantees, and the joint reference between sampling points is formed.
//!
//! The executor runs on the path time `s(t)`, not on wall time: it starts from rest by
//! ramping `ds/dt` from 0 to 1, ends by ramping it to 0 so that the arm arrives at rest at the
//! last point, and stops the same way on request ([`Executor::request_stop`]). Everything
//! between sampling points is a function of the path time (the smooth nominal path of
//! [`PathSegment`], the offset curve through the revealed offsets, the filtered q7), so a
//! slower traversal traces the same geometric curve in joint space: the arm stays on the
//! offset path while it speeds up and slows down.

use flexpath_core::ik::{ArmIk, Parameter, RedundantIk};
use flexpath_core::path::PathSegment;
use flexpath_core::plan::{PlanHead, PlanNode, PlanSource};
use flexpath_core::{Joints, RobotModel};

use crate::timing::{PathTiming, Phase, RateLimits};
use crate::{Error, CYCLE_S};

/// The offset read for the next sampling point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Offset {
    /// Nothing arrived: the offset is held.
    Missing,
    /// An offset index `k` (`-o..=o`).
    Index(i32),
    /// A length along the normal, metres (quantized to the nearest grid offset).
    Metres(f64),
}

/// What one cycle produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// The cycle index after this step (time `cycle * 1 ms`).
    pub cycle: u64,
    /// Joint reference for this cycle, rad.
    pub q_ref: Joints,
    /// Its velocity, rad/s (joint interpolation: the segment's velocity at the current path
    /// rate; manifold: the backward difference of the reference).
    pub qd_ref: Joints,
    /// Its acceleration, rad/s^2 (same conventions).
    pub qdd_ref: Joints,
    /// Joint target at the end of the current segment (the next sampling point's node), rad;
    /// the reference itself once it is at rest.
    pub target: Joints,
    /// Wall time left until the next sampling point at the current path rate, seconds (0 at
    /// rest).
    pub remaining_s: f64,
    /// The sampling point the current segment started at.
    pub point: u32,
    /// Offset index of the current segment's target.
    pub offset_index: i32,
    /// The requested offset at this cycle, metres: on a smooth curve through the offsets read
    /// at the sampling points (an offset given in metres is kept as it is, within half an
    /// offset step of the grid value the plan follows; an index or a clamped value gives the
    /// grid offset).
    pub offset_m: f64,
    /// Path time, seconds (the time along the path the reference is at).
    pub s_s: f64,
    /// Path rate `ds/dt` (0 at rest, 1 at the path's own speed).
    pub rate: f64,
    /// This cycle began a segment and consumed an offset.
    pub new_segment: bool,
    /// The offset read this cycle was clamped (a jump larger than `d`, or outside the range).
    pub clamped: bool,
    /// No valid offset arrived this cycle (missing or NaN): the previous one was held.
    pub held: bool,
    /// The path's last sampling point has been reached (at rest).
    pub finished: bool,
    /// A stop request has brought the path rate to rest short of the end.
    pub stopped: bool,
}

impl Tick {
    /// A tick that holds `target` at rest: compensators then move to it and come to rest there
    /// (used to move to a plan's start).
    pub fn rest_at(target: Joints) -> Self {
        Self {
            cycle: 0,
            q_ref: target,
            qd_ref: [0.0; 7],
            qdd_ref: [0.0; 7],
            target,
            remaining_s: 0.0,
            point: 0,
            offset_index: 0,
            offset_m: 0.0,
            s_s: 0.0,
            rate: 0.0,
            new_segment: false,
            clamped: false,
            held: false,
            finished: true,
            stopped: false,
        }
    }

    /// The reference is at rest for good (the end reached, or a stop completed).
    pub fn at_rest(&self) -> bool {
        self.finished || self.stopped
    }
}

/// How the joint reference is formed between sampling points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Interpolation {
    /// Linear in joint space between the plan's nodes (constant joint velocity at a constant
    /// path rate), as the paper.
    Joint,
    /// On the self-motion manifold: the redundancy parameter (q7, or psi for SRS arms, taken
    /// continuously across +-pi) follows the nodes' parameter through a critically damped
    /// third-order filter (three first-order stages with this time constant each, run on the
    /// path time), and the joints come from the IK of the smoothly interpolated target pose at
    /// that parameter (on the node's branch), so the reference is exact in Cartesian space at
    /// every cycle, smooth, and free of the grid's staircase. Falls back to
    /// [`Interpolation::Joint`] for a cycle whose IK has no solution on the branch.
    Manifold {
        /// Time constant of each filter stage, seconds of path time.
        q7_time_constant_s: f64,
    },
}

#[derive(Debug, Clone)]
struct ManifoldState {
    ik: ArmIk,
    param: Parameter,
    omega: f64,
    /// The three filter stages; the last is the parameter used (unwrapped for psi).
    q7: [f64; 3],
    /// Weight of the look-ahead (0..1): faded out after an offset step of more than one grid
    /// step (the chain ahead is then no forecast), back in over the look-ahead's length.
    lead_weight: f64,
    fallbacks: u64,
    node_deviation_max: f64,
}

/// After a stop request, the offset's rate along the path falls to zero over this much path
/// time, seconds (the offset then rests a little beyond where it was, by half its rate times
/// this, at most half an offset step).
pub const STOP_OFFSET_S: f64 = 0.05;

/// Offsets whose second difference implies a larger acceleration along the normal than this
/// (m/s^2) are interpolated linearly rather than by a smooth curve.
pub const SMOOTH_OFFSET_ACCEL_M_S2: f64 = 0.5;

/// The q7 filter's time constant right after an offset step of more than one grid step,
/// seconds of path time (it returns to the configured one over the look-ahead's length).
pub const Q7_FAST_S: f64 = 0.02;

/// How the path rate ramps up at the start, down at the end, and down on a stop request.
///
/// Each ramp keeps every joint within a fraction of its acceleration and jerk limits, given
/// the joints' largest speeds along the plan where the ramp happens (at the path's own rate;
/// the path's own acceleration comes on top). Where that would make a ramp longer than its
/// `max_s`, the fractions grow until it fits (up to the full limits).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimingOptions {
    /// Fractions `(acceleration, jerk)` of the limits for the start and end ramps.
    pub ramp_limit_use: (f64, f64),
    /// Longest start or end ramp, seconds.
    pub ramp_max_s: f64,
    /// Fractions `(acceleration, jerk)` for a stop mid-path.
    pub stop_limit_use: (f64, f64),
    /// Longest stop from full speed, seconds.
    pub stop_max_s: f64,
}

impl Default for TimingOptions {
    fn default() -> Self {
        Self {
            ramp_limit_use: (0.04, 0.015),
            ramp_max_s: 0.95,
            stop_limit_use: (0.12, 0.04),
            stop_max_s: 0.6,
        }
    }
}

/// Executes a plan: build once, call [`Executor::step`] every 1 ms. `P` holds the plan: a
/// `&Plan`, an `Arc<Plan>` for an executor that owns its share of it, or a plan read through
/// a window of layers ([`flexpath_core::plan::StreamedPlan`], by reference or owned).
#[derive(Debug, Clone)]
pub struct Executor<P> {
    plan: P,
    manifold: Option<ManifoldState>,
    timing: PathTiming,
    /// Node at the start of the current segment, and a copy of it (the window of a streamed
    /// plan may move on).
    from: u32,
    from_node: PlanNode,
    /// Node at its end, and a copy.
    to: u32,
    to_node: PlanNode,
    /// The plan's window could not keep up (or its file failed): a stop was requested.
    window_lost: bool,
    /// The current segment's shape (nominal pose between its sampling points).
    shape: PathSegment,
    started: bool,
    cycle: u64,
    offset_lo_m: f64,
    offset_step_m: f64,
    /// The robot's limits and the options the end ramp is refined with (once, just before it
    /// would begin, for the chain then being followed).
    model_limits: flexpath_core::robot::JointLimits,
    timing_options: TimingOptions,
    end_refined: bool,
    /// Requested offsets at the previous, the segment's start and end points, metres, and the
    /// slopes at the segment's ends (metres per segment).
    y_prev: f64,
    y_from: f64,
    y_to: f64,
    m_from: f64,
    m_to: f64,
    /// The last offset of the curve and its rate along the path, m and m per second of path
    /// time; and, after a stop request, where the offset's deceleration began
    /// `(s, y, rate)`.
    last_offset: (f64, f64),
    stop_offset: Option<(f64, f64, f64)>,
    /// Where the q7 look-ahead got to: (the segment's end node, the node, its point).
    ahead_cache: Option<(u32, u32, f64)>,
    /// The reference of the two previous cycles (backward differences).
    prev_ref: [Joints; 2],
    s_prev: f64,
    finished: bool,
    stop_requested: bool,
    clamps: u64,
    holds: u64,
    /// The fraction of the current segment the last step reached.
    last_u: f64,
}

/// Raises `v` to the joint speeds of the edge from `a` to `b` at the path's own rate, rad/s.
#[inline]
fn note_edge_speed(v: &mut Joints, a: &Joints, b: &Joints, dt: f64) {
    for c in 0..7 {
        v[c] = v[c].max((b[c] - a[c]).abs() / dt);
    }
}

/// The largest joint speed `|dq/ds|` of every joint along the chain of successors from node
/// `x` that keeps offset index `k`, over at most `segments` segments, rad/s; `None` if the
/// chain left a streamed plan's window before its end (then the caller takes a bound over
/// the whole plan instead).
fn chain_speeds(plan: &impl PlanSource, mut x: u32, k: i32, segments: usize) -> Option<Joints> {
    let mut v = [0.0f64; 7];
    let dt = plan.head().grid.dt_s;
    let mut a = plan.node(x)?;
    for _ in 0..segments {
        let Some(next) = plan.successor(x, k) else {
            break;
        };
        let b = plan.node(next)?;
        note_edge_speed(&mut v, &a.q, &b.q, dt);
        (x, a) = (next, b);
    }
    Some(v)
}

/// Rate limits that keep every joint within `use_` of its acceleration and jerk limits at the
/// joint speeds `v` (the path's own acceleration comes on top, at full rate only), lifted so
/// that a change of the rate by 1 takes at most about `max_s`.
fn rate_limits(
    v: &Joints,
    l: &flexpath_core::robot::JointLimits,
    use_: (f64, f64),
    max_s: f64,
) -> RateLimits {
    let (mut a, mut j) = (f64::INFINITY, f64::INFINITY);
    for c in 0..7 {
        let vc = v[c].max(1e-6);
        a = a.min(use_.0 * l.qdd_max_rad_s2[c] / vc);
        j = j.min(use_.1 * l.qddd_max_rad_s3[c] / vc);
    }
    let a = a.min(1e6);
    let j = j.min(1e9);
    // S-curve duration from 0 to 1: 1/a + a/j (or 2/sqrt(j) when a is not reached).
    let duration = |a: f64, j: f64| {
        let tj = (a / j).min((1.0 / j).sqrt());
        2.0 * tj + (1.0 / (j * tj) - tj).max(0.0)
    };
    let t = duration(a, j);
    if t <= max_s {
        return RateLimits {
            accel_per_s: a,
            jerk_per_s2: j,
        };
    }
    // Scaling a by k and j by k^2 divides the duration by k; never beyond the full limits.
    let k = (t / max_s).min(1.0 / use_.0).min((1.0 / use_.1).sqrt());
    RateLimits {
        accel_per_s: a * k,
        jerk_per_s2: j * k * k,
    }
}

impl<P: PlanSource> Executor<P> {
    /// Prepares the execution of `plan` from its start node (joint interpolation).
    ///
    /// # Errors
    /// [`Error::Interval`] if the sampling interval is not a whole number of cycles,
    /// [`Error::EmptyPlan`], [`Error::Robot`] if the plan's robot description is unusable.
    pub fn new(plan: P) -> Result<Self, Error> {
        Self::with_options(plan, Interpolation::Joint, &TimingOptions::default())
    }

    /// Prepares the execution with the given interpolation and timing.
    ///
    /// # Errors
    /// As [`Executor::new`]; [`Error::Robot`] also if the IK cannot handle the plan's robot
    /// (manifold interpolation).
    pub fn with_options(
        plan: P,
        interpolation: Interpolation,
        timing: &TimingOptions,
    ) -> Result<Self, Error> {
        let h = plan.head();
        // A streamed plan: its window from the start, read before the loop begins.
        plan.prepare(h.start);
        let ratio = h.grid.dt_s / CYCLE_S;
        if (ratio - ratio.round()).abs() > 1e-6 || ratio < 1.0 {
            return Err(Error::Interval { dt_s: h.grid.dt_s });
        }
        let start_node = plan.node(h.start);
        let Some(start_node) = start_node.filter(|_| h.path.len() >= 2) else {
            return Err(Error::EmptyPlan);
        };
        let model = RobotModel::new(h.robot.clone()).map_err(|_| Error::Robot)?;
        let grid = h.grid.clone();
        let g = &grid;
        let n = h.n();
        let o = timing;
        let window = ((o.ramp_max_s.max(0.0) / g.dt_s).ceil() as usize + 1).min(n);
        // The end ramp for every node near the end (refined for the chain followed just before
        // it begins), stops for every node of the plan.
        let (near_end, everywhere) = plan.joint_speeds(n - window);
        // The start ramp for the chain the arm starts on (offset 0): the offsets revealed
        // during the ramp move along the normal at a path-rate-scaled speed too. (Beyond a
        // streamed plan's window, every node's speeds bound it.)
        let up = rate_limits(
            &chain_speeds(&plan, h.start, 0, window).unwrap_or(everywhere),
            model.limits(),
            o.ramp_limit_use,
            o.ramp_max_s,
        );
        let down = rate_limits(&near_end, model.limits(), o.ramp_limit_use, o.ramp_max_s);
        let stop = rate_limits(&everywhere, model.limits(), o.stop_limit_use, o.stop_max_s);
        let h = plan.head();
        let duration = h.path[n].t_s - h.path[0].t_s;
        let q0 = start_node.q;
        let (start, shape) = (h.start, PathSegment::new(&h.path, 0));
        let mut e = Self {
            plan,
            manifold: None,
            timing: PathTiming::new(duration, up, down, stop),
            from: start,
            from_node: start_node,
            to: start,
            to_node: start_node,
            window_lost: false,
            shape,
            started: false,
            model_limits: *model.limits(),
            timing_options: *timing,
            end_refined: false,
            cycle: 0,
            offset_lo_m: g.offset_min_m,
            offset_step_m: (g.offset_max_m - g.offset_min_m) / (2.0 * g.offset_steps as f64),
            y_prev: g.offset_m(0),
            y_from: g.offset_m(0),
            y_to: g.offset_m(0),
            m_from: 0.0,
            m_to: 0.0,
            last_offset: (g.offset_m(0), 0.0),
            stop_offset: None,
            ahead_cache: None,
            prev_ref: [q0, q0],
            s_prev: 0.0,
            finished: n == 0,
            stop_requested: false,
            clamps: 0,
            holds: 0,
            last_u: 0.0,
        };
        if let Interpolation::Manifold { q7_time_constant_s } = interpolation {
            let ik = ArmIk::new(&model).map_err(|_| Error::Robot)?;
            let p0 = e.param_of(&start_node);
            e.manifold = Some(ManifoldState {
                param: ik.parameter(),
                ik,
                omega: 1.0 / q7_time_constant_s.max(1e-3),
                q7: [p0; 3],
                lead_weight: 1.0,
                fallbacks: 0,
                node_deviation_max: 0.0,
            });
        }
        Ok(e)
    }

    /// Prepares the execution with the given interpolation and the default timing.
    ///
    /// # Errors
    /// As [`Executor::with_options`].
    pub fn with_interpolation(plan: P, interpolation: Interpolation) -> Result<Self, Error> {
        Self::with_options(plan, interpolation, &TimingOptions::default())
    }

    /// Cycles whose manifold IK had no solution and used joint interpolation instead.
    pub fn manifold_fallbacks(&self) -> u64 {
        self.manifold.as_ref().map_or(0, |m| m.fallbacks)
    }

    /// The largest distance, over the joints, of the reference from the joint interpolation
    /// between the nodes it moves between (manifold interpolation; 0 otherwise), rad: how far
    /// from the plan's nodes the smoothing took the arm.
    pub fn node_deviation_max_rad(&self) -> f64 {
        self.manifold.as_ref().map_or(0.0, |m| m.node_deviation_max)
    }

    /// The plan it executes (everything but the nodes).
    pub fn plan(&self) -> &PlanHead {
        self.plan.head()
    }

    /// Where it looks up the plan's nodes.
    pub fn source(&self) -> &P {
        &self.plan
    }

    /// Whether the plan's window (a streamed plan) fell behind or failed, which made the
    /// executor stop along the path ([`PlanSource::window_ok`]).
    pub fn window_lost(&self) -> bool {
        self.window_lost
    }

    /// The path normal where the reference is (between the sampling points of the current
    /// segment, linear and renormalized), base frame.
    pub fn normal(&self) -> nalgebra::Vector3<f64> {
        let path = &self.plan.head().path;
        let i = (self.from_node.i as usize).min(path.len() - 1);
        match path.get(i + 1) {
            Some(next) => path[i].lerp_position_normal(next, self.last_u).1,
            None => path[i].normal,
        }
    }

    /// The joint configuration the robot must be at before the first step (the plan's start).
    pub fn start_q(&self) -> Joints {
        self.plan
            .node(self.plan.head().start)
            .map_or(self.from_node.q, |n| n.q)
    }

    /// The sampling point whose next segment the coming [`Executor::step`] uses: the point the
    /// robot is at or moving away from, or the next one if the coming cycle's path time
    /// reaches it (then the offset read for the point after it is consumed). An offset
    /// source is asked for the offset of the point after this one.
    pub fn point(&self) -> u32 {
        let seg = self.from_node.i;
        if !self.started || self.finished || seg as usize + 1 >= self.plan.head().n() {
            return seg;
        }
        // The timing is deterministic: advance a copy (no heap, a few dozen bytes).
        let mut next = self.timing.clone();
        next.advance();
        if next.s() / self.plan.head().grid.dt_s >= f64::from(seg + 1) - 1e-9 {
            seg + 1
        } else {
            seg
        }
    }

    /// Offsets clamped so far.
    pub fn clamp_count(&self) -> u64 {
        self.clamps
    }

    /// Offsets held so far (missing or NaN; not counting those held during a stop).
    pub fn hold_count(&self) -> u64 {
        self.holds
    }

    /// The path timing.
    pub fn timing(&self) -> &PathTiming {
        &self.timing
    }

    /// Number of 1 ms cycles of an uninterrupted execution, from rest at the start to rest at
    /// the last point.
    pub fn path_cycles(&self) -> u64 {
        (self.timing.total_s() / CYCLE_S).ceil() as u64 + 1
    }

    /// Asks for a stop along the path: the path rate decelerates to rest (within the stop
    /// limits) at the current offset, which is held from now on. If the end ramp brings the
    /// arm to rest sooner, it goes on instead. Returns whether the stop ends short of the last
    /// point. Allocation-free.
    pub fn request_stop(&mut self) -> bool {
        if !self.stop_requested && self.started && !self.finished {
            // The offset comes to rest too: its rate along the path (per second of path
            // time) falls linearly to zero over STOP_OFFSET_S of path time.
            let (y, rate) = self.last_offset;
            self.stop_offset = Some((self.timing.s(), y, rate));
        }
        self.stop_requested = true;
        self.timing.request_stop()
    }

    /// Whether a stop has been requested.
    pub fn stop_requested(&self) -> bool {
        self.stop_requested
    }

    /// Quantizes and clamps an offset read for the point after node `from`; returns
    /// `(index, clamped, held)`.
    fn next_index(&self, node: &PlanNode, offset: Offset) -> (i32, bool, bool) {
        let o = self.plan.head().o();
        let d = self.plan.head().d;
        let wanted = match offset {
            _ if self.stop_requested => return (node.k, false, true),
            Offset::Missing => return (node.k, false, true),
            Offset::Index(k) => k,
            Offset::Metres(y) if y.is_finite() => {
                let x = ((y - self.offset_lo_m) / self.offset_step_m).round() - f64::from(o);
                // Saturate huge values instead of overflowing the cast.
                x.clamp(-1e6, 1e6) as i32
            }
            Offset::Metres(_) => return (node.k, false, true),
        };
        let k = wanted.clamp(node.k - d, node.k + d).clamp(-o, o);
        (k, k != wanted, false)
    }

    /// Begins the segment from node `self.from`: reads the offset for its end point, picks the
    /// successor and sets up the offset curve and the segment's shape.
    fn begin_segment(&mut self, offset: Offset) -> (bool, bool) {
        let seg = self.from_node.i as usize;
        // A streamed plan: the window may move on; and if it does not reach far enough ahead,
        // the run stops along the path on what it still holds.
        self.plan.hold_from(self.from);
        if !self.window_lost && !self.plan.window_ok(self.from_node.i) {
            self.window_lost = true;
            self.request_stop();
        }
        let (k, clamped, held) = self.next_index(&self.from_node, offset);
        let grid_y = self.plan.head().grid.offset_m(k);
        let half = 0.5 * self.offset_step_m;
        let last = seg + 1 >= self.plan.head().n();
        let y_new = match offset {
            // The path ends on a plan node: at the last point, the grid offset.
            _ if last => grid_y,
            // Held: keep the last requested offset (it lies within half a step of the node).
            _ if held => self.y_to.clamp(grid_y - half, grid_y + half),
            Offset::Metres(y) if !clamped => y.clamp(grid_y - half, grid_y + half),
            _ => grid_y,
        };
        self.y_prev = self.y_from;
        self.y_from = self.y_to;
        self.y_to = y_new;
        self.m_from = self.m_to;
        // Offsets that change smoothly (their second difference implies less than
        // SMOOTH_OFFSET_ACCEL_M_S2 along the normal, breathing needs ~0.03 m/s^2) are joined
        // by a C1 cubic: the slope at the new point from what is known there (second-order
        // backward difference), kept between 0 and 1.5 times the last step so that the curve
        // overshoots little when the offsets turn. Offsets that jump around (a noisy sensor)
        // are joined linearly, the least motion between them.
        let (step, step_prev) = (self.y_to - self.y_from, self.y_from - self.y_prev);
        let dt = self.plan.head().grid.dt_s;
        // (After a stop request the offset follows its own curve, see `offset_at`.)
        if (step - step_prev).abs() > SMOOTH_OFFSET_ACCEL_M_S2 * dt * dt {
            self.m_from = step;
            self.m_to = step;
        } else {
            let m = 1.5 * step - 0.5 * step_prev;
            self.m_to = if step == 0.0 || m * step <= 0.0 {
                0.0
            } else {
                m.signum() * m.abs().min(1.5 * step.abs())
            };
        }
        self.clamps += u64::from(clamped);
        self.holds += u64::from(held && !self.stop_requested);
        // The plan guarantees a successor for every k within d; fall back to holding the
        // node's own offset if a corrupted plan lacks one (the verifier rules this out).
        let node_k = self.from_node.k;
        let to = self
            .plan
            .successor(self.from, k)
            .or_else(|| self.plan.successor(self.from, node_k))
            .and_then(|x| Some((x, self.plan.node(x)?)));
        (self.to, self.to_node) = to.unwrap_or((self.from, self.from_node));
        self.shape = PathSegment::new(&self.plan.head().path, seg);
        if let Some(m) = &mut self.manifold {
            if (k - node_k).abs() > 1 {
                m.lead_weight = 0.0;
            }
        }
        (clamped, held)
    }

    /// The offset curve at `u` in the current segment, metres (cubic Hermite through the
    /// offsets at both ends, kept within the offset range plus half a step).
    /// After a stop request: the offset at path time `s`, coming to rest from where it was.
    fn offset_at(&self, u: f64, s: f64) -> (f64, f64) {
        let half = 0.5 * self.offset_step_m;
        if let Some((s0, y0, v0)) = self.stop_offset {
            let d = STOP_OFFSET_S;
            let x = (s - s0).clamp(0.0, d);
            let y = y0 + v0 * x - v0 * x * x / (2.0 * d);
            // Within half a step of the (held) node's grid offset.
            let g = self.plan.head().grid.offset_m(self.to_node.k);
            return (y.clamp(g - half, g + half), v0 * (1.0 - x / d));
        }
        let (u2, u3) = (u * u, u * u * u);
        let y = (2.0 * u3 - 3.0 * u2 + 1.0) * self.y_from
            + (u3 - 2.0 * u2 + u) * self.m_from
            + (-2.0 * u3 + 3.0 * u2) * self.y_to
            + (u3 - u2) * self.m_to;
        let dy_du = (6.0 * u2 - 6.0 * u) * self.y_from
            + (3.0 * u2 - 4.0 * u + 1.0) * self.m_from
            + (-6.0 * u2 + 6.0 * u) * self.y_to
            + (3.0 * u2 - 2.0 * u) * self.m_to;
        let g = &self.plan.head().grid;
        (
            y.clamp(g.offset_min_m - half, g.offset_max_m + half),
            dy_du / g.dt_s,
        )
    }

    /// Starts the q7 filter as if it had been following the nodes' initial trend (the average
    /// slope over its look-ahead) for ever: its output then starts exactly at the start node's
    /// q7, already moving along the trend in path time, instead of lagging behind it while the
    /// path rate ramps up.
    fn prime_q7_filter(&mut self) {
        let Some(omega) = self.manifold.as_ref().map(|m| m.omega) else {
            return;
        };
        let tau = 1.0 / omega;
        let q0 = self.param_of(&self.from_node);
        let ahead = self.q7_ahead(3.0 * tau);
        let ahead = self.unwrap_near(q0, ahead);
        let slope = (ahead - q0) / (3.0 * tau);
        if let Some(m) = &mut self.manifold {
            // Stage k lags a ramp by k time constants.
            m.q7 = [ahead - slope * tau, ahead - 2.0 * slope * tau, q0];
        }
    }

    /// The nodes' q7 at path time `s_ahead` (at or after the current segment's start), linear
    /// between nodes, along the chain of successors that keeps the current target's offset;
    /// the last node's q7 beyond the path's end. At most `(s_ahead - s) / dt + 1` look-ups.
    fn q7_ahead(&mut self, s_ahead: f64) -> f64 {
        let dt = self.plan.head().grid.dt_s;
        let n = self.plan.head().n();
        let (a, b) = (self.from_node, self.to_node);
        let x = (s_ahead / dt).clamp(0.0, n as f64);
        let seg = a.i as f64;
        if x < seg + 1.0 {
            let u = (x - seg).clamp(0.0, 1.0);
            return self.param_lerp(self.from, self.to, u);
        }
        let k = b.k;
        // Continue from where the last look-ahead of this segment got to (the look-ahead
        // point only moves forward within a segment), or from the segment's end node.
        let (mut cur, mut at) = match self.ahead_cache {
            Some((from, node, at)) if from == self.to && at <= x => (node, at),
            _ => (self.to, seg + 1.0),
        };
        // Bounded: one step per sampling point up to the path's end.
        for _ in 0..n {
            let next = match self.plan.successor(cur, k) {
                Some(nx) => nx,
                None => return self.node_param(cur),
            };
            if x < at + 1.0 {
                self.ahead_cache = Some((self.to, cur, at));
                return self.param_lerp(cur, next, x - at);
            }
            cur = next;
            at += 1.0;
        }
        self.node_param(cur)
    }

    /// The parameter value of plan node `x` (its grid sample; the current segment's end
    /// node's for a node outside a streamed plan's window).
    #[inline]
    fn node_param(&self, x: u32) -> f64 {
        let node = match x {
            _ if x == self.from => self.from_node,
            _ if x == self.to => self.to_node,
            _ => self.plan.node(x).unwrap_or(self.to_node),
        };
        self.param_of(&node)
    }

    /// The parameter value of `node` (its grid sample).
    #[inline]
    fn param_of(&self, node: &PlanNode) -> f64 {
        let j = node.j as usize;
        self.plan
            .head()
            .param_values_rad
            .get(j)
            .copied()
            .unwrap_or(0.0)
    }

    /// The parameter between nodes `a` and `b` at fraction `u` (the short way round for
    /// psi; for a joint parameter, q7 or a locked joint, exactly the joint interpolation of
    /// that joint, whose node values are the grid samples).
    #[inline]
    fn param_lerp(&self, a: u32, b: u32, u: f64) -> f64 {
        let (pa, pb) = (self.node_param(a), self.node_param(b));
        match &self.manifold {
            Some(m) if m.param.wraps => pa + m.param.diff(pa, pb) * u,
            _ => pa + (pb - pa) * u,
        }
    }

    /// `v` expressed next to `reference`: unchanged for q7, the representative of the angle
    /// nearest `reference` for psi (so the filter runs continuously across +-pi).
    #[inline]
    fn unwrap_near(&self, reference: f64, v: f64) -> f64 {
        match &self.manifold {
            Some(m) if m.param.wraps => reference + m.param.diff(reference, v),
            _ => v,
        }
    }

    /// Advances one cycle. `offset` is consumed when a segment begins (when the path time
    /// passes a sampling point) and ignored otherwise. Never allocates, never panics.
    pub fn step(&mut self, offset: Offset) -> Tick {
        let n = self.plan.head().n();
        let dt = self.plan.head().grid.dt_s;
        let (mut new_segment, mut clamped, mut held) = (false, false, false);
        let was_finished = self.finished;
        if !self.started && !self.finished {
            self.started = true;
            (clamped, held) = self.begin_segment(offset);
            new_segment = true;
            self.prime_q7_filter();
        }
        self.cycle += 1;
        if !self.finished {
            self.timing.advance();
        }
        let s = self.timing.s();
        let s_steps = s / dt;
        // Pass the sampling points the path time has reached.
        while !self.finished {
            let seg = self.from_node.i as usize;
            let at_end = self.timing.phase() == Phase::Done;
            if s_steps < (seg + 1) as f64 - 1e-9 && !(at_end && seg + 1 >= n) {
                break;
            }
            self.from = self.to;
            self.from_node = self.to_node;
            if seg + 1 >= n {
                self.finished = true;
                break;
            }
            let (c, h) = self.begin_segment(offset);
            clamped |= c;
            held |= h;
            new_segment = true;
        }
        if !self.end_refined && !self.finished && s + 0.05 >= self.timing.down_from() {
            // Just before the (conservative) end ramp would begin: the ramp for the chain now
            // being followed, which is never longer, so it begins no earlier. (Here, after
            // this cycle's advance, so that `point` can foresee the next one.)
            self.end_refined = true;
            let to = self.to_node;
            let o = &self.timing_options;
            // (Not refined if the chain leaves a streamed plan's window: the ramp stays the
            // conservative one.)
            let segments = n.saturating_sub(to.i as usize);
            if let Some(v) = chain_speeds(&self.plan, self.to, to.k, segments) {
                let limits = rate_limits(&v, &self.model_limits, o.ramp_limit_use, o.ramp_max_s);
                self.timing.refine_end(limits);
            }
        }
        let (a, b) = (self.from_node, self.to_node);
        let seg = a.i as usize;
        let u = if self.finished {
            1.0
        } else {
            (s_steps - seg as f64).clamp(0.0, 1.0)
        };
        self.last_u = u;
        let rate = self.timing.rate();
        let offset_m = if self.finished {
            self.y_to
        } else {
            let (y, rate) = self.offset_at(u, s);
            self.last_offset = (y, rate);
            y
        };
        let stopped = self.timing.phase() == Phase::Stopped;
        let mut tick = Tick {
            cycle: self.cycle,
            q_ref: b.q,
            qd_ref: [0.0; 7],
            qdd_ref: [0.0; 7],
            target: b.q,
            remaining_s: if rate > 0.0 {
                ((1.0 - u) * dt / rate).min(1e3)
            } else {
                0.0
            },
            point: a.i,
            offset_index: b.k,
            offset_m,
            s_s: s,
            rate,
            new_segment,
            clamped,
            held,
            finished: self.finished,
            stopped,
        };
        if was_finished {
            // Rest where the last reference was (with the manifold interpolation: exact pose,
            // filtered q7) instead of jumping along the self-motion to the node's own q7.
            let rest = if self.manifold.is_some() {
                self.prev_ref[0]
            } else {
                b.q
            };
            tick.q_ref = rest;
            tick.target = rest;
            self.prev_ref = [rest, rest];
            return tick;
        }
        // Joint interpolation between the nodes (the manifold's fallback too).
        for c in 0..7 {
            let v = (b.q[c] - a.q[c]) / dt;
            tick.q_ref[c] = a.q[c] + (b.q[c] - a.q[c]) * u;
            tick.qd_ref[c] = v * rate;
            tick.qdd_ref[c] = v * self.timing.rate_dot();
        }
        let lerp_ref = tick.q_ref;
        let ds = (s - self.s_prev).max(0.0);
        self.s_prev = s;
        // After a large offset step the filter runs faster (down to Q7_FAST_S), so that the
        // reference stays near the nodes the plan's guarantee is about while the offsets jump.
        let path_end = self.timing.duration_s();
        let omega = self.manifold.as_ref().map_or(1.0, |m| {
            let tau = 1.0 / m.omega;
            let tau = Q7_FAST_S.min(tau) + m.lead_weight * (tau - Q7_FAST_S).max(0.0);
            // Toward the path's end, where there is nothing left to look ahead to, the time
            // constant shrinks with the path time left (three of them fit into it), so that the
            // reference arrives at the nodes' q7 instead of lagging behind it; the path rate is
            // falling there, so this costs little smoothness in time.
            let left = (path_end - s).max(0.0) / 3.0;
            1.0 / tau.min(left).max(1e-3)
        });
        // The parameter of the joint interpolation at this cycle (q7 there for the Franka
        // arms) and the nodes' parameter ahead, both next to the filter's output.
        let (input, lookahead) = match self.manifold.as_ref().map(|m| m.q7[2]) {
            Some(last) => {
                let input = self.unwrap_near(last, self.param_lerp(self.from, self.to, u));
                let ahead = self.q7_ahead(s + 3.0 / omega);
                (input, Some(self.unwrap_near(input, ahead)))
            }
            None => (0.0, None),
        };
        if let Some(m) = &mut self.manifold {
            // q7 through three first-order stages on the path time (exact discretization),
            // fed with the nodes' q7 three time constants ahead (along the chain the current
            // offset would follow), which cancels the filter's delay on a steady trend.
            let alpha = 1.0 - (-omega * ds).exp();
            m.lead_weight = (m.lead_weight + ds * m.omega / 3.0).min(1.0);
            let ahead = input + m.lead_weight * (lookahead.unwrap_or(input) - input);
            m.q7[0] += (ahead - m.q7[0]) * alpha;
            m.q7[1] += (m.q7[0] - m.q7[1]) * alpha;
            m.q7[2] += (m.q7[1] - m.q7[2]) * alpha;
            let pose = self.shape.adjusted_pose(u, offset_m);
            let branch = b.branch;
            let q1 = tick.q_ref[0];
            let ik = &m.ik;
            let from = self.prev_ref[0];
            let solve = |q7: f64| match ik {
                // A numeric solver's full solve costs hundreds of microseconds: follow the
                // branch by Newton's method from the last cycle's reference instead.
                ArmIk::Numeric(n) => n
                    .track(&pose, q7, &from)
                    .filter(|s| s.branch.id() == branch),
                _ => ik
                    .solve_unchecked(&pose, q7, q1)
                    .into_iter()
                    .find(|s| s.branch.id() == branch),
            };
            // The filtered q7 first; if the pose has no solution there on this branch (the
            // filter lags into an infeasible q7), the unfiltered q7, which resets the filter;
            // joint interpolation only if both fail or the segment changes branch.
            let found = if a.branch == b.branch {
                solve(m.q7[2]).or_else(|| {
                    m.fallbacks += 1;
                    let s = solve(input);
                    if s.is_some() {
                        m.q7 = [input; 3];
                    }
                    s
                })
            } else {
                m.fallbacks += 1;
                None
            };
            if let Some(sol) = found {
                tick.q_ref = sol.q;
            }
            // How far the reference is from the joint interpolation between the nodes.
            let deviation = (0..7)
                .map(|c| (tick.q_ref[c] - lerp_ref[c]).abs())
                .fold(0.0, f64::max);
            m.node_deviation_max = m.node_deviation_max.max(deviation);
            let [p1, p2] = self.prev_ref;
            for c in 0..7 {
                tick.qd_ref[c] = (tick.q_ref[c] - p1[c]) / CYCLE_S;
                tick.qdd_ref[c] = (tick.q_ref[c] - 2.0 * p1[c] + p2[c]) / (CYCLE_S * CYCLE_S);
            }
        }
        if stopped || self.finished {
            // At rest: the last point reached (this cycle's reference is the exact last pose)
            // or a stop completed.
            tick.target = tick.q_ref;
            tick.qd_ref = [0.0; 7];
            tick.qdd_ref = [0.0; 7];
        }
        self.prev_ref = [tick.q_ref, self.prev_ref[0]];
        tick
    }
}
