//! The plan executor: per 1 ms cycle, an O(1) look-up in the policy and a linear
//! interpolation, with the offset clamped to what the plan guarantees.

use flexpath_core::ik::FrankaIk;
use flexpath_core::nalgebra::UnitQuaternion;
use flexpath_core::plan::Plan;
use flexpath_core::{Joints, Pose, RobotModel};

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
    /// Interpolated joint reference for this cycle (constant velocity between points), rad.
    pub q_ref: Joints,
    /// Its velocity (the segment's constant velocity), rad/s; zero after the end.
    pub qd_ref: Joints,
    /// Joint target at the end of the current segment (the next sampling point), rad.
    pub target: Joints,
    /// Velocity of the segment after it if the offset stays the same, rad/s (zero at the end).
    pub next_qd: Joints,
    /// Time left until the next sampling point, seconds (0 after the end).
    pub remaining_s: f64,
    /// The sampling point the current segment started at.
    pub point: u32,
    /// Offset index of the current segment's target.
    pub offset_index: i32,
    /// The requested offset at this cycle, metres: interpolated linearly between the offsets
    /// read at the segment's two sampling points (an offset given in metres is kept as it is,
    /// within half an offset step of the grid value the plan follows; an index or a clamped
    /// value gives the grid offset).
    pub offset_m: f64,
    /// This cycle began a segment and consumed an offset.
    pub new_segment: bool,
    /// The offset read this cycle was clamped (a jump larger than `d`, or outside the range).
    pub clamped: bool,
    /// No valid offset arrived this cycle (missing or NaN): the previous one was held.
    pub held: bool,
    /// The path's last sampling point has been reached.
    pub finished: bool,
}

impl Tick {
    /// A tick that holds `target` after the end of a path: compensators then move to it and
    /// come to rest there (used to move to a plan's start).
    pub fn rest_at(target: Joints) -> Self {
        Self {
            cycle: 0,
            q_ref: target,
            qd_ref: [0.0; 7],
            target,
            next_qd: [0.0; 7],
            remaining_s: 0.0,
            point: 0,
            offset_index: 0,
            offset_m: 0.0,
            new_segment: false,
            clamped: false,
            held: false,
            finished: true,
        }
    }
}

/// How the joint reference is formed between sampling points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Interpolation {
    /// Linear in joint space between the plan's nodes (constant joint velocity), as the paper.
    Joint,
    /// On the self-motion manifold: q7 follows the nodes' q7 through a critically damped
    /// second-order filter with this time constant, and joints 1-6 come from the IK of the
    /// interpolated target pose at that q7 (on the node's branch), so the reference is exact in
    /// Cartesian space at every cycle and free of the q7 grid's staircase. Falls back to
    /// [`Interpolation::Joint`] for a cycle whose IK has no solution on the branch.
    Manifold {
        /// Filter time constant, seconds.
        q7_time_constant_s: f64,
    },
}

#[derive(Debug, Clone)]
struct ManifoldState {
    ik: FrankaIk,
    omega: f64,
    q7: f64,
    q7_rate: f64,
    rot_from: UnitQuaternion<f64>,
    rot_to: UnitQuaternion<f64>,
    prev_q: Joints,
    fallbacks: u64,
}

/// Executes a plan: build once, call [`Executor::step`] every 1 ms.
#[derive(Debug, Clone)]
pub struct Executor<'p> {
    plan: &'p Plan,
    manifold: Option<ManifoldState>,
    cycles_per_step: u32,
    /// Node at the start of the current segment.
    from: u32,
    /// Node at its end.
    to: u32,
    /// Cycles done within the segment (0 = at the start, nothing consumed yet).
    in_step: u32,
    cycle: u64,
    offset_lo_m: f64,
    offset_step_m: f64,
    /// Requested offsets at the segment's start and end, metres.
    y_from: f64,
    y_to: f64,
    finished: bool,
    clamps: u64,
    holds: u64,
}

impl<'p> Executor<'p> {
    /// Prepares the execution of `plan` from its start node.
    ///
    /// # Errors
    /// [`Error::Interval`] if the sampling interval is not a whole number of cycles,
    /// [`Error::EmptyPlan`].
    pub fn new(plan: &'p Plan) -> Result<Self, Error> {
        let ratio = plan.grid.dt_s / CYCLE_S;
        if (ratio - ratio.round()).abs() > 1e-6 || ratio < 1.0 {
            return Err(Error::Interval {
                dt_s: plan.grid.dt_s,
            });
        }
        if plan.nodes.is_empty() {
            return Err(Error::EmptyPlan);
        }
        let g = &plan.grid;
        Ok(Self {
            plan,
            manifold: None,
            cycles_per_step: ratio.round() as u32,
            from: plan.start,
            to: plan.start,
            in_step: 0,
            cycle: 0,
            offset_lo_m: g.offset_min_m,
            offset_step_m: (g.offset_max_m - g.offset_min_m) / (2.0 * g.offset_steps as f64),
            y_from: g.offset_m(0),
            y_to: g.offset_m(0),
            finished: plan.n() == 0,
            clamps: 0,
            holds: 0,
        })
    }

    /// Prepares the execution with the given interpolation.
    ///
    /// # Errors
    /// As [`Executor::new`]; [`Error::EmptyPlan`] also if the plan's robot description is
    /// not usable by the IK (manifold interpolation).
    pub fn with_interpolation(plan: &'p Plan, interpolation: Interpolation) -> Result<Self, Error> {
        let mut e = Self::new(plan)?;
        if let Interpolation::Manifold { q7_time_constant_s } = interpolation {
            let model = RobotModel::new(plan.robot.clone()).map_err(|_| Error::EmptyPlan)?;
            let ik = FrankaIk::new(&model).map_err(|_| Error::EmptyPlan)?;
            let q0 = e.start_q();
            e.manifold = Some(ManifoldState {
                ik,
                omega: 1.0 / q7_time_constant_s.max(1e-3),
                q7: q0[6],
                q7_rate: 0.0,
                rot_from: UnitQuaternion::identity(),
                rot_to: UnitQuaternion::identity(),
                prev_q: q0,
                fallbacks: 0,
            });
        }
        Ok(e)
    }

    /// Cycles whose manifold IK had no solution and used joint interpolation instead.
    pub fn manifold_fallbacks(&self) -> u64 {
        self.manifold.as_ref().map_or(0, |m| m.fallbacks)
    }

    /// The joint configuration the robot must be at before the first step (the plan's start).
    pub fn start_q(&self) -> Joints {
        self.plan.nodes[self.plan.start as usize].q
    }

    /// The sampling point the robot is at or moving away from (the next offset read is for
    /// the point after it).
    pub fn point(&self) -> u32 {
        self.plan.nodes[self.from as usize].i
    }

    /// Offsets clamped so far.
    pub fn clamp_count(&self) -> u64 {
        self.clamps
    }

    /// Offsets held so far (missing or NaN).
    pub fn hold_count(&self) -> u64 {
        self.holds
    }

    /// Number of 1 ms cycles from the start to the last sampling point.
    pub fn path_cycles(&self) -> u64 {
        self.plan.n() as u64 * u64::from(self.cycles_per_step)
    }

    /// Quantizes and clamps an offset read for the point after node `from`; returns
    /// `(index, clamped, held)`.
    fn next_index(&self, from: u32, offset: Offset) -> (i32, bool, bool) {
        let node = self.plan.nodes[from as usize];
        let o = self.plan.o();
        let d = self.plan.d;
        let wanted = match offset {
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

    /// Advances one cycle. `offset` is consumed when a segment begins (every
    /// `dt / 1 ms` cycles) and ignored otherwise. Never allocates, never panics.
    pub fn step(&mut self, offset: Offset) -> Tick {
        let nodes = &self.plan.nodes;
        let dt = self.plan.grid.dt_s;
        let (mut new_segment, mut clamped, mut held) = (false, false, false);
        if !self.finished && self.in_step == 0 {
            let (k, c, h) = self.next_index(self.from, offset);
            clamped = c;
            held = h;
            let grid_y = self.plan.grid.offset_m(k);
            self.y_from = self.y_to;
            let last = nodes[self.from as usize].i as usize + 1 >= self.plan.n();
            self.y_to = match offset {
                // The path ends on a plan node: at the last point, the grid offset.
                _ if last => grid_y,
                Offset::Metres(y) if y.is_finite() && !c => y.clamp(
                    grid_y - 0.5 * self.offset_step_m,
                    grid_y + 0.5 * self.offset_step_m,
                ),
                _ => grid_y,
            };
            self.clamps += u64::from(c);
            self.holds += u64::from(h);
            // The plan guarantees a successor for every k within d; fall back to holding the
            // node's own offset if a corrupted plan lacks one (the verifier rules this out).
            let node_k = nodes[self.from as usize].k;
            self.to = self
                .plan
                .successor(self.from, k)
                .or_else(|| self.plan.successor(self.from, node_k))
                .unwrap_or(self.from);
            new_segment = true;
            if let Some(m) = &mut self.manifold {
                let (a, b) = (&nodes[self.from as usize], &nodes[self.to as usize]);
                let pa = &self.plan.path[a.i as usize].base_from_target.rotation;
                let pb = &self.plan.path[b.i as usize].base_from_target.rotation;
                m.rot_from = UnitQuaternion::from_rotation_matrix(pa);
                m.rot_to = UnitQuaternion::from_rotation_matrix(pb);
            }
        }
        self.cycle += 1;
        let (a, b) = (&nodes[self.from as usize], &nodes[self.to as usize]);
        let mut tick = Tick {
            cycle: self.cycle,
            q_ref: b.q,
            qd_ref: [0.0; 7],
            target: b.q,
            next_qd: [0.0; 7],
            remaining_s: 0.0,
            point: a.i,
            offset_index: b.k,
            offset_m: self.y_to,
            new_segment,
            clamped,
            held,
            finished: self.finished,
        };
        if self.finished {
            // With the manifold interpolation, rest where the last reference was (exact pose,
            // filtered q7) instead of jumping along the self-motion to the node's own q7.
            if let Some(m) = &self.manifold {
                tick.q_ref = m.prev_q;
                tick.target = m.prev_q;
            }
            return tick;
        }
        self.in_step += 1;
        let u = f64::from(self.in_step) / f64::from(self.cycles_per_step);
        tick.offset_m = self.y_from * (1.0 - u) + self.y_to * u;
        for c in 0..7 {
            tick.q_ref[c] = a.q[c] + (b.q[c] - a.q[c]) * u;
            tick.qd_ref[c] = (b.q[c] - a.q[c]) / dt;
        }
        tick.remaining_s = f64::from(self.cycles_per_step - self.in_step) * CYCLE_S;
        if let Some(m) = &mut self.manifold {
            // q7 through a critically damped filter of the joint-interpolated q7.
            let w = m.omega;
            let acc = w * w * (tick.q_ref[6] - m.q7) - 2.0 * w * m.q7_rate;
            m.q7_rate += acc * CYCLE_S;
            m.q7 += m.q7_rate * CYCLE_S;
            // The target pose at this cycle: nominal pose interpolated (position linearly,
            // rotation by slerp) plus the offset interpolated along the interpolated normal.
            let (pa, pb) = (&self.plan.path[a.i as usize], &self.plan.path[b.i as usize]);
            let (p, nrm) = pa.lerp_position_normal(pb, u);
            let y = tick.offset_m;
            let rot = m.rot_from.slerp(&m.rot_to, u).to_rotation_matrix();
            let pose = Pose::from_parts((p + nrm * y).into(), rot);
            let branch = b.branch;
            let solve = |q7: f64| {
                m.ik.solve_near_unchecked(&pose, q7, tick.q_ref[0])
                    .into_iter()
                    .find(|s| s.branch.id() == branch)
            };
            // The filtered q7 first; if the pose has no solution there on this branch (the
            // filter lags into an infeasible q7), the unfiltered q7, which pulls the filter
            // back; joint interpolation only if both fail or the segment changes branch.
            let found = if a.branch == b.branch {
                solve(m.q7).or_else(|| {
                    m.fallbacks += 1;
                    let s = solve(tick.q_ref[6]);
                    if s.is_some() {
                        m.q7 = tick.q_ref[6];
                    }
                    s
                })
            } else {
                m.fallbacks += 1;
                None
            };
            if let Some(s) = found {
                for c in 0..7 {
                    tick.qd_ref[c] = (s.q[c] - m.prev_q[c]) / CYCLE_S;
                }
                tick.q_ref = s.q;
            }
            m.prev_q = tick.q_ref;
        }
        // Velocity of the following segment if the offset stays as it is.
        if let Some(after) = self.plan.successor(self.to, b.k) {
            let nq = &nodes[after as usize].q;
            for c in 0..7 {
                tick.next_qd[c] = (nq[c] - b.q[c]) / dt;
            }
        }
        if self.in_step == self.cycles_per_step {
            self.in_step = 0;
            self.from = self.to;
            if nodes[self.from as usize].i as usize >= self.plan.n() {
                self.finished = true;
                tick.finished = true;
            }
        }
        tick
    }
}
