//! An independent check of a plan (written apart from the planner; shares none of its code).
//!
//! Goes through the plan's sampling points in order (the nodes as the plan file holds them,
//! two points at a time, so a plan file is read a block at a time: [`verify_blocks`]), keeps
//! a bit per node for the closure of the start node under the successor table for every
//! allowed next offset, and checks for every node reached: its own forward kinematics (a plain 4x4
//! DH product, not [`crate::kinematics`]) reproduces the adjusted pose `T_i(b_k)` to 1e-9,
//! it lies inside the enforced position limits, `L >= d`, and for every next offset
//! `k' in [k - d, k + d]` inside `-o..=o` the successor exists, lies at point `i + 1` and
//! offset `k'`, and is reached within the enforced velocity limits. By induction this is the
//! plan's guarantee: any offset sequence with steps of at most `d` can be followed.
//!
//! A plan made with collision checking is checked again with the distance code of
//! `verify/clearance.rs` (which shares nothing with [`crate::collision`]): every node keeps the
//! clearance and the self-collision margin, and every edge is certified over its tube.

mod clearance;

use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::{Matrix4, Vector3};

use crate::plan::{Layer, Layers, NodeBlocks, Plan, PlanHead, Progress, NO_NODE};
use crate::robot::RobotSpec;
use crate::Joints;

/// Position and rotation tolerance of the FK check (DESIGN.md's contract).
pub const POSE_TOLERANCE: f64 = 1e-9;
/// Tolerance on limit checks (rad, rad per step).
pub const LIMIT_TOLERANCE: f64 = 1e-12;

/// What the verifier checked.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct VerifyReport {
    /// Nodes reached from the start.
    pub nodes_checked: usize,
    /// Edges checked (one per node before the last point and allowed next offset).
    pub edges_checked: usize,
    /// Nodes in the file that the closure does not reach (0 for plans the planner writes).
    pub nodes_unreached: usize,
    /// Largest FK position error, m.
    pub max_position_error_m: f64,
    /// Largest FK rotation error, rad.
    pub max_rotation_error_rad: f64,
    /// Largest ratio of a joint step to its velocity limit times dt.
    pub max_velocity_ratio: f64,
    /// The guaranteed step bound.
    pub d: i32,
    /// With collision checking: the smallest scene clearance over the nodes, metres.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min_clearance_m: Option<f64>,
    /// What keeps that smallest clearance.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min_clearance_at: Option<String>,
    /// With self-collision checking: the smallest distance of a self-collision pair, metres.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min_self_distance_m: Option<f64>,
    /// Edges certified collision-free (0 without collision checking).
    pub edges_certified: usize,
}

/// The first violation found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("plan violation at node {node} (point {i}, offset index {k}): {what}")]
pub struct Violation {
    /// Node index.
    pub node: usize,
    /// Its sampling point.
    pub i: u32,
    /// Its offset index.
    pub k: i32,
    /// What is wrong.
    pub what: String,
}

fn dh_fk(robot: &RobotSpec, q: &Joints) -> Matrix4<f64> {
    let mut t = clearance::dh_frames(robot, q)[crate::DOF];
    let mut flange = Matrix4::identity();
    flange[(2, 3)] = robot.flange_d_m;
    t *= flange;
    if let Some(tool) = &robot.tool {
        t *= clearance::fixed_transform(tool);
    }
    t
}

/// Checks `plan`; returns what was checked, or the first violation.
///
/// # Errors
/// The first [`Violation`], naming the node, its point and offset.
pub fn verify(plan: &Plan) -> Result<VerifyReport, Violation> {
    match verify_until(plan, &AtomicBool::new(false))? {
        Some(report) => Ok(report),
        // Not reached: nothing raises the flag.
        None => Err(Violation {
            node: plan.start as usize,
            i: 0,
            k: 0,
            what: "the check was stopped".into(),
        }),
    }
}

/// [`verify`] that ends early, with `Ok(None)`, once `stop` is raised (a Ctrl-C handler's
/// flag): it looks before every layer.
///
/// # Errors
/// As [`verify`].
pub fn verify_until(plan: &Plan, stop: &AtomicBool) -> Result<Option<VerifyReport>, Violation> {
    verify_blocks(&mut plan.blocks(), &mut StopFlag(stop))
}

/// A [`Progress`] that only says whether a flag is raised (a Ctrl-C handler's): for
/// [`verify_blocks`] stopped by a flag, as [`verify_until`] is.
#[derive(Debug)]
pub struct StopFlag<'a>(pub &'a AtomicBool);

impl Progress for StopFlag<'_> {
    fn start(&mut self, _: &'static str, _: u64) {}
    fn advance(&mut self, _: u64) {}
    fn finish(&mut self) {}
    fn cancelled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// [`verify_until`] for a plan read front to back a block at a time, such as a plan file
/// through [`crate::plan::PlanBlocks`]: besides the path it holds two layers of nodes and a
/// bit per node, so its memory does not grow with the plan's nodes.
///
/// The nodes must come in the order of their sampling points (as the planner writes them),
/// every successor in the next point's nodes: a plan that is not in this order is refused.
/// `progress` counts the sampling points checked (stage "verifying"); once it is
/// [`Progress::cancelled`] the check ends with `Ok(None)` (it asks before every point).
///
/// # Errors
/// As [`verify`]; also the nodes' source failing (a file changed since it was checked).
pub fn verify_blocks<S: NodeBlocks + ?Sized>(
    src: &mut S,
    progress: &mut dyn Progress,
) -> Result<Option<VerifyReport>, Violation> {
    use rayon::prelude::*;
    let head = src.head().clone();
    let total = src.node_count();
    let n = head.path.len() - 1;
    let d = head.d;
    let mut report = VerifyReport {
        nodes_checked: 0,
        edges_checked: 0,
        nodes_unreached: 0,
        max_position_error_m: 0.0,
        max_rotation_error_rad: 0.0,
        max_velocity_ratio: 0.0,
        d,
        min_clearance_m: None,
        min_clearance_at: None,
        min_self_distance_m: None,
        edges_certified: 0,
    };
    let start = head.start as usize;
    let bare = |x: usize, what: String| Violation {
        node: x,
        i: 0,
        k: 0,
        what,
    };
    if start >= total {
        return Err(bare(start, "the start node does not exist".into()));
    }
    if d < 0 {
        return Err(bare(start, format!("d = {d} is negative")));
    }
    let w = (2 * d + 1) as usize;
    let check = Check::new(&head);
    let clear = match &head.collision {
        Some(c) => match clearance::Clearance::new(&head.robot, c.scene.as_ref(), c.options) {
            Some(c) => Some(c),
            None => {
                return Err(bare(
                    start,
                    "the plan was made with collision checking but its robot has no collision \
                     geometry"
                        .into(),
                ))
            }
        },
        None => None,
    };
    let mut minima = Minima::default();
    let mut seen = vec![0u64; total.div_ceil(64)];
    let is_seen = |seen: &[u64], x: usize| seen[x / 64] >> (x % 64) & 1 == 1;
    seen[start / 64] |= 1 << (start % 64);
    let mut reached = 0usize;
    let mut layers = Layers::new(src);
    let read = |layers: &mut Layers<'_, S>, out: &mut Point| {
        out.dist.clear();
        let at = layers.index();
        layers
            .next_into(&mut out.layer)
            .map_err(|e| bare(at, format!("the plan's nodes could not be read: {e}")))
    };
    let (mut cur, mut nxt) = (Point::default(), Point::default());
    if !read(&mut layers, &mut cur)? {
        return Err(bare(start, "the plan has no nodes".into()));
    }
    if let Some(c) = &clear {
        cur.distances(c, &mut minima)?;
    }
    progress.start("verifying", n as u64 + 1);
    loop {
        if progress.cancelled() {
            progress.finish();
            return Ok(None);
        }
        let here = &cur.layer;
        progress.advance(u64::from(here.nodes[0].i));
        let more = read(&mut layers, &mut nxt)?;
        if more {
            let (a, b) = (here.nodes[0].i, nxt.layer.nodes[0].i);
            if b <= a {
                return Err(nxt.fail(
                    0,
                    format!(
                        "node {} at point {b} follows the nodes of point {a}: the nodes are not \
                         in the order of their points",
                        nxt.layer.begin
                    ),
                ));
            }
            if let Some(c) = &clear {
                nxt.distances(c, &mut minima)?;
            }
        }
        let next_point = more.then_some(&nxt);
        let next_layer = next_point.map(|p| &p.layer);
        // Every successor given lies among the next point's nodes.
        for (p, nd) in here.nodes.iter().enumerate() {
            if nd.i as usize >= n {
                continue;
            }
            for (e, &s) in here.rows[p * w..(p + 1) * w].iter().enumerate() {
                if s != NO_NODE && next_layer.is_none_or(|l| !l.holds(s as usize)) {
                    return Err(cur.fail(
                        p,
                        format!(
                            "the successor for offset {} is node {s}, not a node of point {}",
                            nd.k - d + e as i32,
                            nd.i + 1
                        ),
                    ));
                }
            }
        }
        // The nodes reached, and their edges, in parallel; the first violation in node order.
        let reached_here: Vec<usize> = (0..here.nodes.len())
            .filter(|&p| is_seen(&seen, here.begin + p))
            .collect();
        let stats: Vec<Result<NodeStats, Violation>> = reached_here
            .par_iter()
            .map(|&p| check.node(here, p, next_layer))
            .collect();
        for st in stats {
            let st = st?;
            report.max_position_error_m = report.max_position_error_m.max(st.position_error_m);
            report.max_rotation_error_rad =
                report.max_rotation_error_rad.max(st.rotation_error_rad);
            report.max_velocity_ratio = report.max_velocity_ratio.max(st.velocity_ratio);
            report.edges_checked += st.edges;
        }
        reached += reached_here.len();
        for &p in &reached_here {
            if here.nodes[p].i as usize >= n {
                continue;
            }
            for &s in &here.rows[p * w..(p + 1) * w] {
                if s != NO_NODE {
                    seen[s as usize / 64] |= 1 << (s % 64);
                }
            }
        }
        if let (Some(c), Some(l)) = (&clear, next_point) {
            report.edges_certified += cur.certify_edges(c, l, w)?;
        }
        if !more {
            break;
        }
        std::mem::swap(&mut cur, &mut nxt);
    }
    progress.finish();
    report.nodes_checked = reached;
    report.nodes_unreached = total - reached;
    if let Some(c) = &clear {
        if c.env_len() > 0 {
            report.min_clearance_m = Some(minima.env);
            report.min_clearance_at = Some(minima.env_at);
        }
        if c.len() > c.env_len() {
            report.min_self_distance_m = Some(minima.self_m);
        }
    }
    Ok(Some(report))
}

/// The nodes of one sampling point, with their distances (with collision checking).
#[derive(Debug, Default)]
struct Point {
    layer: Layer,
    dist: Vec<Vec<f64>>,
}

/// A violation at node `p` of `layer`.
fn violation(layer: &Layer, p: usize, what: String) -> Violation {
    let nd = &layer.nodes[p];
    Violation {
        node: layer.begin + p,
        i: nd.i,
        k: nd.k,
        what,
    }
}

impl Point {
    fn fail(&self, p: usize, what: String) -> Violation {
        violation(&self.layer, p, what)
    }

    /// Every node's distances (in parallel): each keeps its clearance.
    fn distances(
        &mut self,
        c: &clearance::Clearance,
        minima: &mut Minima,
    ) -> Result<(), Violation> {
        use rayon::prelude::*;
        self.dist = self
            .layer
            .nodes
            .par_iter()
            .map(|n| c.distances(&n.q))
            .collect();
        let ne = c.env_len();
        for (p, dv) in self.dist.iter().enumerate() {
            if let Some(e) = c.violated(dv) {
                return Err(self.fail(
                    p,
                    format!(
                        "{} {:.6} m apart, must keep {:.4} m",
                        c.name(e),
                        dv[e],
                        c.keep(e)
                    ),
                ));
            }
            for (e, v) in dv.iter().enumerate() {
                if e < ne {
                    if *v < minima.env {
                        minima.env = *v;
                        minima.env_at = format!("{} at node {}", c.name(e), self.layer.begin + p);
                    }
                } else {
                    minima.self_m = minima.self_m.min(*v);
                }
            }
        }
        Ok(())
    }

    /// Certifies every edge into `next` over its tube (in parallel); returns how many.
    fn certify_edges(
        &self,
        c: &clearance::Clearance,
        next: &Point,
        w: usize,
    ) -> Result<usize, Violation> {
        use rayon::prelude::*;
        let bad = (0..self.layer.nodes.len())
            .into_par_iter()
            .find_map_first(|p| {
                let a = &self.layer.nodes[p];
                self.layer.rows[p * w..(p + 1) * w].iter().find_map(|&s| {
                    if s == NO_NODE {
                        return None;
                    }
                    let sp = s as usize - next.layer.begin;
                    c.edge(&a.q, &self.dist[p], &next.layer.nodes[sp].q, &next.dist[sp])
                        .map(|entry| (p, s, entry))
                })
            });
        if let Some((p, s, entry)) = bad {
            return Err(self.fail(
                p,
                format!(
                    "the edge to node {s} cannot be certified collision-free ({}, must keep {:.4} m)",
                    c.name(entry),
                    c.keep(entry)
                ),
            ));
        }
        Ok(self.layer.rows.iter().filter(|&&s| s != NO_NODE).count())
    }
}

/// The smallest distances seen.
#[derive(Debug)]
struct Minima {
    env: f64,
    env_at: String,
    self_m: f64,
}

impl Default for Minima {
    fn default() -> Self {
        Self {
            env: f64::INFINITY,
            env_at: String::new(),
            self_m: f64::INFINITY,
        }
    }
}

/// What one reached node and its edges showed.
#[derive(Debug, Clone, Copy)]
struct NodeStats {
    position_error_m: f64,
    rotation_error_rad: f64,
    velocity_ratio: f64,
    edges: usize,
}

/// The per-node checks, with what they need of the plan's head.
struct Check<'h> {
    head: &'h PlanHead,
    offsets: Vec<f64>,
    psi_param: bool,
    param_joint: usize,
    param_name: String,
}

impl<'h> Check<'h> {
    fn new(head: &'h PlanHead) -> Self {
        let param = head.parameter();
        Self {
            head,
            offsets: head.grid.offsets_m(),
            psi_param: param.name == "psi",
            // The locked joint of a joint parameter (q7 for the Franka arms).
            param_joint: param.joint().unwrap_or(crate::DOF - 1),
            param_name: param.name.to_string(),
        }
    }

    /// Checks reached node `p` of `cur` and its edges into `next`.
    fn node(&self, cur: &Layer, p: usize, next: Option<&Layer>) -> Result<NodeStats, Violation> {
        let h = self.head;
        let nd = &cur.nodes[p];
        let x = cur.begin + p;
        let fail = |what: String| violation(cur, p, what);
        let n = h.path.len() - 1;
        let o = h.grid.offset_steps as i32;
        let d = h.d;
        let w = (2 * d + 1) as usize;
        let lim = &h.limits;
        if x == h.start as usize && (nd.i != 0 || nd.k != 0) {
            return Err(fail("the start node is not at point 0, offset 0".into()));
        }
        let i = nd.i as usize;
        if i > n || nd.k.abs() > o {
            return Err(fail("indices outside the grid".into()));
        }
        if i32::from(nd.l) < d {
            return Err(fail(format!("L = {} < d = {d}", nd.l)));
        }
        // Forward kinematics against the adjusted pose.
        let point = &h.path[i];
        let t = dh_fk(&h.robot, &nd.q);
        let target_p = point.base_from_target.translation.vector
            + point.normal * self.offsets[(nd.k + o) as usize];
        let pos = Vector3::new(t[(0, 3)], t[(1, 3)], t[(2, 3)]);
        let ep = (pos - target_p).norm();
        let r = t.fixed_view::<3, 3>(0, 0).into_owned();
        let m = point.base_from_target.rotation.matrix().transpose() * r;
        let vee = Vector3::new(
            m[(2, 1)] - m[(1, 2)],
            m[(0, 2)] - m[(2, 0)],
            m[(1, 0)] - m[(0, 1)],
        );
        let er = (0.5 * vee.norm()).atan2(0.5 * (m.trace() - 1.0));
        let mut st = NodeStats {
            position_error_m: ep,
            rotation_error_rad: er,
            velocity_ratio: 0.0,
            edges: 0,
        };
        if !(ep <= POSE_TOLERANCE && er <= POSE_TOLERANCE) {
            return Err(fail(format!(
                "FK misses the adjusted pose by {ep:.3e} m / {er:.3e} rad"
            )));
        }
        let Some(&grid_value) = h.param_values_rad.get(nd.j as usize) else {
            return Err(fail(format!("parameter sample {} out of range", nd.j)));
        };
        if self.psi_param {
            // The arm angle from this verifier's own frames (ARMS.md section 3).
            let psi = own_psi(&h.robot, &nd.q);
            let gap = (psi - grid_value + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            if gap.is_nan() || gap.abs() > POSE_TOLERANCE {
                return Err(fail(format!(
                    "psi = {psi} is not the grid value a_{} = {grid_value}",
                    nd.j
                )));
            }
        } else if (nd.q[self.param_joint] - grid_value).abs() > LIMIT_TOLERANCE {
            return Err(fail(format!(
                "{} = {} is not the grid value a_{} = {grid_value}",
                self.param_name, nd.q[self.param_joint], nd.j
            )));
        }
        for c in 0..7 {
            if nd.q[c] < lim.q_min_rad[c] - LIMIT_TOLERANCE
                || nd.q[c] > lim.q_max_rad[c] + LIMIT_TOLERANCE
            {
                return Err(fail(format!(
                    "joint {} = {} outside [{}, {}]",
                    c + 1,
                    nd.q[c],
                    lim.q_min_rad[c],
                    lim.q_max_rad[c]
                )));
            }
        }
        if i == n {
            return Ok(st);
        }
        let dt = h.path[i + 1].t_s - point.t_s;
        for (e, kp) in (nd.k - d..=nd.k + d).enumerate() {
            let succ = cur.rows[p * w + e];
            if kp.abs() > o {
                if succ != NO_NODE {
                    return Err(fail(format!(
                        "successor given for offset {kp} outside the range"
                    )));
                }
                continue;
            }
            st.edges += 1;
            let Some(sn) = next
                .filter(|_| succ != NO_NODE)
                .and_then(|l| l.nodes.get((succ as usize).wrapping_sub(l.begin)))
            else {
                return Err(fail(format!("no successor for next offset {kp}")));
            };
            if sn.i as usize != i + 1 || sn.k != kp {
                return Err(fail(format!(
                    "successor for offset {kp} is node {succ} at point {}, offset {}",
                    sn.i, sn.k
                )));
            }
            for c in 0..7 {
                let step = (sn.q[c] - nd.q[c]).abs();
                st.velocity_ratio = st.velocity_ratio.max(step / (lim.qd_max_rad_s[c] * dt));
                if step > lim.qd_max_rad_s[c] * dt + LIMIT_TOLERANCE {
                    return Err(fail(format!(
                        "edge to node {succ} (offset {kp}) moves joint {} by {step:.6} rad in {dt} s, limit {:.6}",
                        c + 1,
                        lim.qd_max_rad_s[c] * dt
                    )));
                }
            }
            if let Some(pb) = &lim.qd_position_based {
                for c in 0..7 {
                    let v = (sn.q[c] - nd.q[c]) / dt;
                    let slack = LIMIT_TOLERANCE / dt;
                    let hi = pb[c]
                        .upper_rad_s(f64::INFINITY, nd.q[c])
                        .min(pb[c].upper_rad_s(f64::INFINITY, sn.q[c]));
                    let lo = pb[c]
                        .lower_rad_s(f64::INFINITY, nd.q[c])
                        .max(pb[c].lower_rad_s(f64::INFINITY, sn.q[c]));
                    if !(v <= hi + slack && v >= lo - slack) {
                        return Err(fail(format!(
                            "edge to node {succ} (offset {kp}) moves joint {} at {v:.6} rad/s, outside the position-dependent limits [{lo:.6}, {hi:.6}] rad/s",
                            c + 1
                        )));
                    }
                }
            }
        }
        Ok(st)
    }
}

/// The arm angle of a configuration of an SRS arm from the verifier's own DH frames: the
/// elbow (origin of frame 3) about the shoulder-wrist line (shoulder at frame 1's origin,
/// wrist at frame 5's), measured from `-x` carried from `+z` to that line by Rodrigues'
/// rotation (the convention of ARMS.md's stereographic reference with `e_t = -z`).
fn own_psi(robot: &RobotSpec, q: &Joints) -> f64 {
    let f = clearance::dh_frames(robot, q);
    let at = |k: usize| Vector3::new(f[k][(0, 3)], f[k][(1, 3)], f[k][(2, 3)]);
    let s = at(1);
    let e = at(3) - s;
    let u = (at(5) - s).normalize();
    let z = Vector3::z();
    let axis = z.cross(&u);
    let r = if axis.norm() < 1e-15 {
        -Vector3::x()
    } else {
        let angle = z.dot(&u).clamp(-1.0, 1.0).acos();
        nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle)
            * -Vector3::x()
    };
    let ep = e - u * e.dot(&u);
    u.dot(&r.cross(&ep)).atan2(r.dot(&ep))
}
