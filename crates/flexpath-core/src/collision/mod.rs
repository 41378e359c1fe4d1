//! Collision-aware planning: the robot's capsules, scenes, exact distances, and certified
//! edges (COLLISION.md).
//!
//! A [`Checker`] holds everything a planner needs for one robot and scene. For a configuration
//! it computes a *record*: the clearance of every capsule to the scene (the minimum over the
//! objects it is checked against) and the distance of every self-collision pair, all exact
//! lower bounds. A node is free when every capsule keeps the clearance `M` and every pair is
//! apart. An edge between two free nodes is certified with the bound of Schwarzer, Saha and
//! Latombe (COLLISION.md section 5) over the *tube* of the chord: every configuration within
//! `tube_rad` (per joint) of the joint-space segment between the nodes keeps `M`. Per joint the
//! travel is bounded by `V_j = |dq_j| + 2 tube_rad`; an edge that the end records cannot
//! certify is bisected at its joint-space midpoint (depth [`MAX_BISECTIONS`]), and a
//! configuration found in collision rejects it.

pub mod geometry;
pub mod mesh;
pub mod scene;

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::kinematics::fk_frames;
use crate::robot::RobotModel;
use crate::{Joints, DOF};
use geometry::{point_segment_sq, segment_segment_sq};
use scene::{Object, Scene, Shape};

/// The robot's collision geometry (data of the robot model, [`crate::robot::geometry`]).
pub use crate::robot::geometry as model;
pub use crate::robot::geometry::{ArmGeometry, LinkCapsule, ToolCapsule, ToolGeometry};

type V3 = Vector3<f64>;

/// Most objects a scene can have (the checker refuses more; nothing is left out silently).
pub const MAX_OBJECTS: usize = 64;
/// Most capsules a robot and its tool can have together.
pub const MAX_CAPSULES: usize = 32;
/// Most entries a record can have (capsules plus self-collision pairs).
pub const MAX_ENTRIES: usize = 160;
/// Deepest bisection of an edge (`2^6 = 64` pieces).
pub const MAX_BISECTIONS: u32 = 6;

/// Deepest bisection when the widest certified tube of an edge is sought
/// ([`Checker::edge_tube_rad`]).
pub const TUBE_BISECTIONS: u32 = 3;

/// What a plan's collision checking covers (recorded in plan files).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollisionOptions {
    /// Clearance every capsule keeps from every scene object, metres (Franka's own safety
    /// distance 0.03 by default).
    pub clearance_m: f64,
    /// Whether self-collision is checked.
    pub self_collision: bool,
    /// Distance every self-collision pair keeps, metres (0: the capsules may not overlap).
    pub self_margin_m: f64,
    /// Half-width of the certified tube around each edge's chord, radians per joint.
    pub tube_rad: f64,
}

impl Default for CollisionOptions {
    fn default() -> Self {
        Self {
            clearance_m: 0.03,
            self_collision: true,
            self_margin_m: 0.0,
            tube_rad: 0.0005,
        }
    }
}

/// One capsule of the robot, in the DH frame it moves with.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Cap {
    pub(crate) name: String,
    /// Link 0..=7, 8 = the tool.
    pub(crate) link: u8,
    /// DH frame its points are given in (0 = base, tool capsules in frame 7).
    pub(crate) frame: u8,
    pub(crate) a: V3,
    pub(crate) b: V3,
    pub(crate) r: f64,
    pub(crate) contact: bool,
    /// Half the segment's length.
    pub(crate) half_len: f64,
}

/// The robot's capsules, with the tool's moved into frame 7; `None` without arm geometry.
pub(crate) fn robot_capsules(model: &RobotModel) -> Option<Vec<Cap>> {
    let arm = model.spec().geometry.as_ref()?;
    let mut caps: Vec<Cap> = arm
        .capsules
        .iter()
        .map(|c| Cap {
            name: c.name.clone(),
            link: c.link,
            frame: c.link,
            a: V3::from(c.a_m),
            b: V3::from(c.b_m),
            r: c.radius_m,
            contact: false,
            half_len: 0.5 * (V3::from(c.b_m) - V3::from(c.a_m)).norm(),
        })
        .collect();
    let fd = V3::new(0.0, 0.0, model.flange_d_m());
    for t in model.tool_capsules() {
        caps.push(Cap {
            name: t.name.clone(),
            link: 8,
            frame: 7,
            a: V3::from(t.a_m) + fd,
            b: V3::from(t.b_m) + fd,
            r: t.radius_m,
            contact: t.contact,
            half_len: 0.5 * (V3::from(t.b_m) - V3::from(t.a_m)).norm(),
        });
    }
    Some(caps)
}

/// `r_{j,c}`: an upper bound of the distance from joint `j`'s axis to any point of capsule
/// `c`, for every configuration (COLLISION.md section 5, derived on the DH chain by the
/// triangle inequality): in frame `j` the capsule's points are
/// `o_{j+1} + R (o_{j+2} + ... + p)`, whose distance from the z axis is at most
/// `|xy(o_{j+1})| + sum_{m>j+1} |o_m| + max |p| + r`; for the capsule's own frame it is
/// exactly `max |xy(p)| + r`.
pub(crate) fn axis_distance_bounds(model: &RobotModel, cap: &Cap) -> Joints {
    let dh = model.dh_modified();
    let origin = |m: usize| {
        // Origin of frame m (1..=7) in frame m-1.
        let row = &dh[m - 1];
        V3::new(
            row.a_m,
            -row.d_m * row.alpha_rad.sin(),
            row.d_m * row.alpha_rad.cos(),
        )
    };
    let f = cap.frame as usize;
    let pmax = cap.a.norm().max(cap.b.norm());
    let xy = |v: &V3| v.x.hypot(v.y);
    std::array::from_fn(|c| {
        let j = c + 1;
        if j > f {
            0.0
        } else if j == f {
            xy(&cap.a).max(xy(&cap.b)) + cap.r
        } else {
            let o = origin(j + 1);
            let rest: f64 = (j + 2..=f).map(|m| origin(m).norm()).sum();
            xy(&o) + rest + pmax + cap.r
        }
    })
}

/// One entry of a record: what it measures and how it bounds motion.
#[derive(Debug, Clone, PartialEq)]
struct Entry {
    /// `r_j` such that the entry's distance changes by at most `sum_j r_j V_j`.
    r: Joints,
    /// The distance it must keep.
    keep: f64,
    /// `tube_rad * sum_j r_j`: an end of an edge closer than `keep` plus this cannot be
    /// certified at any bisection depth (the tube's own width uses it up).
    tube_m: f64,
}

/// Distances of one configuration, in record order: first the scene clearance of each
/// capsule, then each self pair.
#[derive(Debug, Clone, Copy)]
pub struct Record {
    d: [f64; MAX_ENTRIES],
    n: usize,
}

impl Record {
    /// The distances, metres.
    pub fn values(&self) -> &[f64] {
        &self.d[..self.n]
    }
}

/// Quantum of the compact records the planner keeps, metres (rounded down: still lower bounds).
pub const RECORD_QUANTUM_M: f64 = 5e-5;
const RECORD_FLOOR_M: f64 = -0.5;

/// A distance as a 16-bit lower bound (for nodes, whose distances are all >= 0).
#[inline]
pub fn encode(d: f64) -> u16 {
    // A millionth of a quantum below: `decode` rounds, the entry must stay below `d`.
    // `as` saturates at 0 and 65535 and truncates, which is the floor for positive values.
    ((d - RECORD_FLOOR_M) / RECORD_QUANTUM_M - 1e-6) as u16
}

/// The lower bound a 16-bit record entry stands for.
#[inline]
pub fn decode(e: u16) -> f64 {
    f64::from(e) * RECORD_QUANTUM_M + RECORD_FLOOR_M
}

/// Something closer than it may be.
#[derive(Debug, Clone, PartialEq)]
pub struct Contact {
    /// `"link 5 capsule c5a and object \"bed\""` or `"link 5 capsule c5a and tool capsule hand_a"`.
    pub what: String,
    /// The distance, metres (negative: overlap).
    pub distance_m: f64,
    /// The distance it must keep, metres.
    pub keep_m: f64,
}

/// The collision checker of one robot, scene and options (built once, shared by threads).
#[derive(Debug, Clone)]
pub struct Checker {
    model: RobotModel,
    caps: Vec<Cap>,
    /// Capsules checked against the scene (index into `caps`), in record order.
    env: Vec<usize>,
    pairs: Vec<(usize, usize)>,
    /// The record entry (group) of each pair, counted from the first self entry.
    group_of: Vec<usize>,
    /// Number of self entries (groups).
    groups: usize,
    entries: Vec<Entry>,
    /// Per joint, the largest `r_j` of the scene entries and of the self entries.
    env_rmax: Joints,
    self_rmax: Joints,
    /// Per joint, the largest `r_j` of all entries.
    all_rmax: Joints,
    scene: Option<Scene>,
    options: CollisionOptions,
    cutoff_m: f64,
    /// Below this, a polytope's exact distance replaces its face-plane bound.
    exact_below_m: f64,
}

/// Why a checker cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CheckerError {
    /// The robot has no collision geometry.
    #[error("robot `{0}` has no collision geometry (add a [geometry] table with capsules to its robot file)")]
    NoGeometry(String),
    /// An option is out of range.
    #[error("invalid collision option {field}: {reason}")]
    Option {
        /// The option.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Too many capsules.
    #[error("{0} capsules and pairs: at most {MAX_ENTRIES}")]
    TooMany(usize),
    /// Too many capsules on the robot and its tool.
    #[error("{0} capsules on the robot and its tool: at most {MAX_CAPSULES}")]
    TooManyCapsules(usize),
    /// Too many objects in the scene.
    #[error(
        "{0} objects in the scene: at most {MAX_OBJECTS} (merge small ones into convex pieces)"
    )]
    TooManyObjects(usize),
}

impl Checker {
    /// A checker for `model` (which must have collision geometry) against `scene`.
    ///
    /// # Errors
    /// [`CheckerError`].
    pub fn new(
        model: &RobotModel,
        scene: Option<&Scene>,
        options: CollisionOptions,
    ) -> Result<Self, CheckerError> {
        let bad = |field, reason: String| Err(CheckerError::Option { field, reason });
        if !(options.clearance_m.is_finite() && options.clearance_m >= 0.0) {
            return bad(
                "clearance",
                format!("{} must be finite and >= 0", options.clearance_m),
            );
        }
        if !(options.self_margin_m.is_finite() && options.self_margin_m >= 0.0) {
            return bad(
                "self_margin",
                format!("{} must be >= 0", options.self_margin_m),
            );
        }
        if !(options.tube_rad.is_finite() && (0.0..=0.1).contains(&options.tube_rad)) {
            return bad(
                "tube",
                format!("{} rad must be in [0, 0.1]", options.tube_rad),
            );
        }
        let caps = robot_capsules(model)
            .ok_or_else(|| CheckerError::NoGeometry(model.name().to_string()))?;
        let ignore: Vec<[u8; 2]> = model
            .spec()
            .geometry
            .as_ref()
            .map(|g| g.ignore_pairs.clone())
            .unwrap_or_default();
        let env: Vec<usize> = if scene.is_some_and(|s| !s.is_empty()) {
            (0..caps.len()).collect()
        } else {
            Vec::new()
        };
        let mut pairs = Vec::new();
        if options.self_collision {
            for i in 0..caps.len() {
                for j in i + 1..caps.len() {
                    let (a, b) = (
                        caps[i].link.min(caps[j].link),
                        caps[i].link.max(caps[j].link),
                    );
                    if b - a <= 1 || ignore.iter().any(|p| p.contains(&a) && p.contains(&b)) {
                        continue;
                    }
                    pairs.push((i, j));
                }
            }
        }
        if env.len() + pairs.len() > MAX_ENTRIES {
            return Err(CheckerError::TooMany(env.len() + pairs.len()));
        }
        if caps.len() > MAX_CAPSULES {
            return Err(CheckerError::TooManyCapsules(caps.len()));
        }
        if let Some(s) = scene.filter(|s| s.len() > MAX_OBJECTS) {
            return Err(CheckerError::TooManyObjects(s.len()));
        }
        let bounds: Vec<Joints> = caps
            .iter()
            .map(|c| axis_distance_bounds(model, c))
            .collect();
        let mut entries = Vec::new();
        let tube = |r: &Joints| options.tube_rad * r.iter().sum::<f64>();
        for &c in &env {
            entries.push(Entry {
                r: bounds[c],
                keep: options.clearance_m,
                tube_m: tube(&bounds[c]),
            });
        }
        // Self pairs are grouped by their outer capsule (the one further down the chain): a
        // group's entry is the smallest distance of its pairs, and its motion bound the outer
        // capsule's over the joints after the innermost frame of the group, which bounds every
        // pair of it (the distance of a pair depends only on the joints between their frames).
        let mut group_of = Vec::with_capacity(pairs.len());
        let mut groups: Vec<(usize, usize)> = Vec::new(); // (outer capsule, innermost frame)
        for &(i, j) in &pairs {
            let (inner, outer) = if caps[i].frame <= caps[j].frame {
                (i, j)
            } else {
                (j, i)
            };
            let fi = caps[inner].frame as usize;
            let g = match groups.iter().position(|&(o, _)| o == outer) {
                Some(g) => {
                    groups[g].1 = groups[g].1.min(fi);
                    g
                }
                None => {
                    groups.push((outer, fi));
                    groups.len() - 1
                }
            };
            group_of.push(g);
        }
        for &(outer, fi) in &groups {
            let r: Joints =
                std::array::from_fn(|c| if c + 1 > fi { bounds[outer][c] } else { 0.0 });
            entries.push(Entry {
                r,
                keep: options.self_margin_m,
                tube_m: tube(&r),
            });
        }
        let rmax = |range: std::ops::Range<usize>| -> Joints {
            std::array::from_fn(|c| {
                entries[range.clone()]
                    .iter()
                    .map(|e| e.r[c])
                    .fold(0.0, f64::max)
            })
        };
        let env_rmax = rmax(0..env.len());
        let self_rmax = rmax(env.len()..entries.len());
        let all_rmax = rmax(0..entries.len());
        Ok(Self {
            model: model.clone(),
            caps,
            env,
            pairs,
            groups: groups.len(),
            group_of,
            entries,
            env_rmax,
            self_rmax,
            all_rmax,
            scene: scene.cloned(),
            options,
            cutoff_m: options.clearance_m + 0.05,
            exact_below_m: options.clearance_m + 0.01,
        })
    }

    /// The options.
    pub fn options(&self) -> &CollisionOptions {
        &self.options
    }

    /// The scene, if any.
    pub fn scene(&self) -> Option<&Scene> {
        self.scene.as_ref()
    }

    /// Entries per record: `2 + capsules checked against the scene + self pairs` (the first
    /// two are the minima of the scene entries and of the self entries).
    pub fn record_len(&self) -> usize {
        2 + self.entries.len()
    }

    /// Number of self-collision pairs checked.
    pub fn pair_count(&self) -> usize {
        self.pairs.len()
    }

    /// The capsules' world segments at `q`.
    fn segments(&self, q: &Joints, out: &mut [(V3, V3); MAX_CAPSULES]) {
        let frames = fk_frames(&self.model, q);
        for (c, o) in self.caps.iter().zip(out.iter_mut()) {
            if c.frame == 0 {
                *o = (c.a, c.b);
            } else {
                let f = &frames.base_from_link[c.frame as usize - 1];
                *o = (
                    (f * Point3::from(c.a)).coords,
                    (f * Point3::from(c.b)).coords,
                );
            }
        }
    }

    fn object_distance(&self, seg: &(V3, V3), r: f64, half_len: f64, o: &Object) -> f64 {
        let (a, b) = seg;
        if o.bound_radius.is_finite() {
            let mid = (a + b) * 0.5;
            let lb = (mid - o.bound_center).norm() - half_len - o.bound_radius - r;
            if lb > self.cutoff_m {
                return lb;
            }
        }
        match &o.shape {
            Shape::Sphere { c, r: ro } => point_segment_sq(c, a, b).sqrt() - ro - r,
            Shape::Capsule { a: p, b: q, r: ro } => segment_segment_sq(a, b, p, q).sqrt() - ro - r,
            Shape::Halfspace { n, h } => n.dot(a).min(n.dot(b)) - h - r,
            Shape::Mesh(m) => {
                let d = m.surface_distance(a, b, self.exact_below_m + r);
                // Inside a solid: in collision, as deep as its surface is far.
                if d > 0.0 && m.contains(a) {
                    -m.surface_distance(a, b, f64::INFINITY) - r
                } else {
                    d - r
                }
            }
            Shape::Poly(p) => {
                // Far: one face plane with the capsule's ball behind it settles it.
                let mid = (a + b) * 0.5;
                let grow = half_len + r;
                for (n, h) in &p.planes {
                    let v = n.dot(&mid) - h - grow;
                    if v > self.cutoff_m {
                        return v;
                    }
                }
                // The best face plane's bound; exact when the nearer end point lies in front
                // of that face only (its closest point of the solid is then on the face).
                let (mut lb, mut best) = (f64::NEG_INFINITY, 0);
                let mut near_a = true;
                for (x, (n, h)) in p.planes.iter().enumerate() {
                    let (da, db) = (n.dot(a) - h, n.dot(b) - h);
                    let v = da.min(db);
                    if v > lb {
                        (lb, best, near_a) = (v, x, da <= db);
                    }
                }
                // A lower bound is all a planner needs: the exact value only near the clearance.
                if lb - r > self.exact_below_m {
                    return lb - r;
                }
                // Exact when the nearer end point projects into that face: the solid lies
                // behind the face's plane and the projection is a point of it.
                let x = if near_a { a } else { b };
                if lb > 0.0 && p.projects_into_face(best, x) {
                    lb - r
                } else {
                    p.segment_distance(a, b) - r
                }
            }
        }
    }

    fn checked(&self, cap: &Cap, o: &Object) -> bool {
        o.ignore_mask & (1 << cap.link) == 0 && !(cap.contact && o.touch)
    }

    /// The record of `q`: every entry's distance (metres, lower bounds; far objects give a
    /// cheap bound above the clearance instead of the exact value).
    pub fn record(&self, q: &Joints) -> Record {
        let mut segs = [(V3::zeros(), V3::zeros()); MAX_CAPSULES];
        self.segments(q, &mut segs);
        let mut d = [0.0; MAX_ENTRIES];
        let mut n = 0;
        if let Some(scene) = &self.scene {
            let objects = &scene.objects;
            let mut order = [(0.0f64, 0usize); MAX_OBJECTS];
            // `Checker::new` refused scenes with more objects.
            let no = objects.len();
            for &c in &self.env {
                let cap = &self.caps[c];
                let (a, b) = &segs[c];
                let mid = (a + b) * 0.5;
                // Ball bounds of every object, then the objects nearest first: the exact
                // distance is needed only while an object's bound is below the best so far.
                // Objects whose ball lies beyond the cutoff count as the cutoff (a lower
                // bound; compared squared, no root); the rest nearest ball first, then
                // every one whose ball bound beats the best so far.
                let mut k = 0;
                let mut best = f64::INFINITY;
                for (x, o) in objects.iter().enumerate().take(no.min(MAX_OBJECTS)) {
                    if self.checked(cap, o) {
                        let lb = if o.bound_radius.is_finite() {
                            let reach = self.cutoff_m + cap.half_len + o.bound_radius + cap.r;
                            let d2 = (mid - o.bound_center).norm_squared();
                            if d2 > reach * reach {
                                best = best.min(self.cutoff_m);
                                continue;
                            }
                            d2.sqrt() - cap.half_len - o.bound_radius - cap.r
                        } else {
                            f64::NEG_INFINITY
                        };
                        order[k] = (lb, x);
                        k += 1;
                    }
                }
                let order = &order[..k];
                if let Some(&(_, x)) = order.iter().min_by(|p, q| p.0.total_cmp(&q.0)) {
                    best =
                        best.min(self.object_distance(&segs[c], cap.r, cap.half_len, &objects[x]));
                    for &(lb, y) in order {
                        if lb < best && y != x {
                            best = best.min(self.object_distance(
                                &segs[c],
                                cap.r,
                                cap.half_len,
                                &objects[y],
                            ));
                        }
                    }
                }
                d[n] = best.min(1e3);
                n += 1;
            }
        }
        let self_cutoff = self.options.self_margin_m + 0.05;
        for x in n..n + self.groups {
            d[x] = self_cutoff;
        }
        for (&(i, j), &g) in self.pairs.iter().zip(&self.group_of) {
            let (a, b) = &segs[i];
            let (p, q2) = &segs[j];
            let (ci, cj) = (&self.caps[i], &self.caps[j]);
            // Bounding balls first: most pairs are far apart and count as the cutoff (a
            // lower bound; compared squared).
            let reach = self_cutoff + ci.half_len + cj.half_len + ci.r + cj.r;
            let d2 = ((a + b) - (p + q2)).norm_squared() * 0.25;
            if d2 <= reach * reach {
                let v = segment_segment_sq(a, b, p, q2).sqrt() - ci.r - cj.r;
                if v < d[n + g] {
                    d[n + g] = v;
                }
            }
        }
        n += self.groups;
        Record { d, n }
    }

    /// Whether a record keeps every distance.
    #[inline]
    pub fn free(&self, rec: &Record) -> bool {
        rec.values()
            .iter()
            .zip(&self.entries)
            .all(|(d, e)| *d >= e.keep)
    }

    /// The smallest margin of a record over the distances it must keep, metres (negative:
    /// closer than required).
    #[inline]
    pub fn margin(&self, rec: &Record) -> f64 {
        rec.values()
            .iter()
            .zip(&self.entries)
            .map(|(d, e)| d - e.keep)
            .fold(f64::INFINITY, f64::min)
    }

    /// A bound of how much any distance of a record can change along the straight joint
    /// motion from `a` to `b` (the bound of COLLISION.md section 5 with the largest `r_j`).
    #[inline]
    pub fn motion_bound(&self, a: &Joints, b: &Joints) -> f64 {
        (0..DOF)
            .map(|c| self.all_rmax[c] * (a[c] - b[c]).abs())
            .sum()
    }

    /// The certified margin of the straight joint motion between two configurations whose
    /// margins ([`Checker::margin`]) are `ma` and `mb`: every configuration on the segment
    /// keeps every distance with at least `(ma + mb - motion_bound) / 2` to spare.
    #[inline]
    pub fn segment_margin(&self, a: &Joints, ma: f64, b: &Joints, mb: f64) -> f64 {
        0.5 * (ma + mb - self.motion_bound(a, b))
    }

    /// The certified margin of every configuration in the box of half-widths `half_rad`
    /// (per joint) around the configuration whose record is `rec`: each entry's distance
    /// minus its own bound `sum_j r_j half_j`, less what it must keep, the smallest over the
    /// entries, metres. Non-negative: the whole box keeps every distance (the clearance guard
    /// certifies a brake this way). Allocation-free.
    #[inline]
    pub fn box_margin(&self, rec: &Record, half_rad: &Joints) -> f64 {
        rec.values()
            .iter()
            .zip(&self.entries)
            .map(|(d, e)| {
                let moved: f64 = (0..DOF).map(|c| e.r[c] * half_rad[c].abs()).sum();
                d - moved - e.keep
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Writes the compact form of a free node's record (`record_len` entries).
    pub fn encode_record(&self, rec: &Record, out: &mut [u16]) {
        let ne = self.env.len();
        let v = rec.values();
        let env_min = v[..ne].iter().copied().fold(f64::INFINITY, f64::min);
        let self_min = v[ne..].iter().copied().fold(f64::INFINITY, f64::min);
        out[0] = encode(env_min.min(1e3));
        out[1] = encode(self_min.min(1e3));
        for (o, d) in out[2..].iter_mut().zip(v) {
            *o = encode(*d);
        }
    }

    /// Whether the edge from `qa` to `qb` (compact records `ra`, `rb` of free nodes) is
    /// certified: every configuration within `tube_rad` of the chord keeps every distance.
    pub fn edge_ok(&self, qa: &Joints, ra: &[u16], qb: &Joints, rb: &[u16]) -> bool {
        self.edge_quick(qa, ra, qb, rb) || self.edge_full(qa, ra, qb, rb)
    }

    /// The cheap part of [`Checker::edge_ok`]: every scene entry and every self entry at
    /// least its group's minimum at both ends, moved by the group's largest motion bound.
    /// `true` certifies the edge; `false` means [`Checker::edge_full`] must decide.
    #[inline]
    pub fn edge_quick(&self, qa: &Joints, ra: &[u16], qb: &Joints, rb: &[u16]) -> bool {
        let tube2 = 2.0 * self.options.tube_rad;
        let v: Joints = std::array::from_fn(|c| (qa[c] - qb[c]).abs() + tube2);
        let dot = |r: &Joints| -> f64 { (0..DOF).map(|c| r[c] * v[c]).sum() };
        let env_quick = self.env.is_empty()
            || decode(ra[0]) + decode(rb[0]) - dot(&self.env_rmax)
                >= 2.0 * self.options.clearance_m;
        let self_quick = self.pairs.is_empty()
            || decode(ra[1]) + decode(rb[1]) - dot(&self.self_rmax)
                >= 2.0 * self.options.self_margin_m;
        env_quick && self_quick
    }

    /// The full test of an edge: entry by entry, then bisection of the chord.
    pub fn edge_full(&self, qa: &Joints, ra: &[u16], qb: &Joints, rb: &[u16]) -> bool {
        let tube2 = 2.0 * self.options.tube_rad;
        let v: Joints = std::array::from_fn(|c| (qa[c] - qb[c]).abs() + tube2);
        let dot = |r: &Joints| -> f64 { (0..DOF).map(|c| r[c] * v[c]).sum() };
        let ne = self.env.len();
        let (env_max, self_max) = (dot(&self.env_rmax), dot(&self.self_rmax));
        let mut all = true;
        for (x, e) in self.entries.iter().enumerate() {
            let (a, b) = (decode(ra[2 + x]), decode(rb[2 + x]));
            // The group's largest motion bound first (one comparison), the entry's own next.
            let group = if x < ne { env_max } else { self_max };
            if a + b - group >= 2.0 * e.keep || a + b - dot(&e.r) >= 2.0 * e.keep {
                continue;
            }
            all = false;
            // Hopeless at any depth: the piece next to that end fails in the limit (the
            // distance is Lipschitz in the joints with the constants r).
            if a < e.keep + e.tube_m || b < e.keep + e.tube_m {
                return false;
            }
        }
        if all {
            return true;
        }
        let mut da = [0.0; MAX_ENTRIES];
        let mut db = [0.0; MAX_ENTRIES];
        for x in 0..self.entries.len() {
            da[x] = decode(ra[2 + x]);
            db[x] = decode(rb[2 + x]);
        }
        self.bisect(qa, &da, qb, &db, 0)
    }

    fn bisect(
        &self,
        qa: &Joints,
        da: &[f64; MAX_ENTRIES],
        qb: &Joints,
        db: &[f64; MAX_ENTRIES],
        depth: u32,
    ) -> bool {
        let tube2 = 2.0 * self.options.tube_rad;
        let v: Joints = std::array::from_fn(|c| (qa[c] - qb[c]).abs() + tube2);
        let ok = self.entries.iter().enumerate().all(|(x, e)| {
            da[x] + db[x] - (0..DOF).map(|c| e.r[c] * v[c]).sum::<f64>() >= 2.0 * e.keep
        });
        if ok {
            return true;
        }
        if depth >= MAX_BISECTIONS {
            return false;
        }
        let qm: Joints = std::array::from_fn(|c| 0.5 * (qa[c] + qb[c]));
        let rec = self.record(&qm);
        if !self.free(&rec) {
            return false;
        }
        self.bisect(qa, da, &qm, &rec.d, depth + 1) && self.bisect(&qm, &rec.d, qb, db, depth + 1)
    }

    /// The widest tube around the chord from `qa` to `qb` (their records `ra`, `rb`) that the
    /// bound certifies, rad per joint, at most `cap_rad`: every configuration within the
    /// returned half-width of a point of the chord keeps every distance. The chord is bisected
    /// (at most [`TUBE_BISECTIONS`] levels) where that widens the tube; negative when even the
    /// chord itself is not certified at that depth. It measures how far from the chords the
    /// bound can certify the executed motion (the example `tube_widths`; README,
    /// "Collision-aware planning").
    pub fn edge_tube_rad(
        &self,
        qa: &Joints,
        ra: &Record,
        qb: &Joints,
        rb: &Record,
        cap_rad: f64,
    ) -> f64 {
        self.tube_piece(qa, &ra.d, qb, &rb.d, cap_rad, 0)
    }

    fn tube_piece(
        &self,
        qa: &Joints,
        da: &[f64; MAX_ENTRIES],
        qb: &Joints,
        db: &[f64; MAX_ENTRIES],
        cap: f64,
        depth: u32,
    ) -> f64 {
        // Entry x keeps its distance over the tube of half-width t if
        // da + db - r . (|dq| + 2t) >= 2 keep; `limit` is what any bisection could reach
        // (the piece next to the worse end).
        let (mut tube, mut limit) = (cap, cap);
        for (x, e) in self.entries.iter().enumerate() {
            let sum: f64 = e.r.iter().sum();
            let travel: f64 = (0..DOF).map(|c| e.r[c] * (qa[c] - qb[c]).abs()).sum();
            let spare = da[x] + db[x] - 2.0 * e.keep - travel;
            if sum <= 0.0 {
                // An entry no joint moves (a base capsule): its distance is constant.
                if spare < 0.0 {
                    return -1.0;
                }
                continue;
            }
            tube = tube.min(spare / (2.0 * sum));
            limit = limit.min((da[x].min(db[x]) - e.keep) / sum);
        }
        // Bisect only where it can widen the tube by more than a tenth.
        if tube >= cap || depth >= TUBE_BISECTIONS || limit <= 1.1 * tube.max(0.0) {
            return tube;
        }
        let qm: Joints = std::array::from_fn(|c| 0.5 * (qa[c] + qb[c]));
        let rec = self.record(&qm);
        if !self.free(&rec) {
            return tube;
        }
        let left = self.tube_piece(qa, da, &qm, &rec.d, cap, depth + 1);
        if left <= tube {
            return tube;
        }
        let right = self.tube_piece(&qm, &rec.d, qb, db, cap, depth + 1);
        tube.max(left.min(right))
    }

    /// Every entry of `q` closer than it may be, worst first (for error messages).
    pub fn contacts(&self, q: &Joints) -> Vec<Contact> {
        let mut segs = [(V3::zeros(), V3::zeros()); MAX_CAPSULES];
        self.segments(q, &mut segs);
        let mut out = Vec::new();
        let cap_name = |c: &Cap| {
            if c.link == 8 {
                format!("tool capsule {}", c.name)
            } else {
                format!("link {} capsule {}", c.link, c.name)
            }
        };
        if let Some(scene) = &self.scene {
            for &c in &self.env {
                let cap = &self.caps[c];
                for o in &scene.objects {
                    if !self.checked(cap, o) {
                        continue;
                    }
                    let d = self.object_distance(&segs[c], cap.r, cap.half_len, o);
                    if d < self.options.clearance_m {
                        out.push(Contact {
                            what: format!("{} and object \"{}\"", cap_name(cap), o.name),
                            distance_m: d,
                            keep_m: self.options.clearance_m,
                        });
                    }
                }
            }
        }
        for &(i, j) in &self.pairs {
            let (a, b) = &segs[i];
            let (p, q2) = &segs[j];
            let d = segment_segment_sq(a, b, p, q2).sqrt() - self.caps[i].r - self.caps[j].r;
            if d < self.options.self_margin_m {
                out.push(Contact {
                    what: format!(
                        "{} and {} (self-collision)",
                        cap_name(&self.caps[i]),
                        cap_name(&self.caps[j])
                    ),
                    distance_m: d,
                    keep_m: self.options.self_margin_m,
                });
            }
        }
        out.sort_by(|a, b| (a.distance_m - a.keep_m).total_cmp(&(b.distance_m - b.keep_m)));
        out
    }

    /// The smallest scene clearance and the smallest self distance of `q` (`None` where not
    /// checked), metres.
    pub fn minima(&self, q: &Joints) -> (Option<f64>, Option<f64>) {
        let rec = self.record(q);
        let v = rec.values();
        let ne = self.env.len();
        let m = |s: &[f64]| s.iter().copied().reduce(f64::min);
        (m(&v[..ne]), m(&v[ne..]))
    }
}

/// The closest approach along a sequence of configurations (a run's commands).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sweep {
    /// Smallest scene clearance, metres (`None` without a scene).
    pub min_scene_m: Option<f64>,
    /// Smallest self-collision distance, metres (`None` without self-collision checking).
    pub min_self_m: Option<f64>,
    /// Index of the configuration with the smallest margin over its required distances.
    pub worst_index: usize,
    /// What is closest there (entries closer than required; empty when all keep them).
    pub worst: Vec<String>,
    /// Configurations closer than required somewhere.
    pub below: usize,
    /// The smallest certified margin over the straight joint motions between consecutive
    /// configurations (the 1 kHz commands, linear in between), metres: every configuration of
    /// the whole motion keeps every required distance plus this (negative: not certified).
    pub certified_margin_m: Option<f64>,
}

impl Checker {
    /// The closest approach over `configs`.
    pub fn sweep<'a>(&self, configs: impl IntoIterator<Item = &'a Joints>) -> Sweep {
        let mut acc = SweepAcc::default();
        configs.into_iter().for_each(|q| acc.add(self, q));
        acc.finish(self, false)
    }

    /// [`Checker::sweep`] with the closest entries at the worst configuration named.
    pub fn sweep_named(&self, configs: &[Joints]) -> Sweep {
        let mut acc = SweepAcc::default();
        configs.iter().for_each(|q| acc.add(self, q));
        acc.finish(self, true)
    }
}

/// [`Checker::sweep`] over configurations seen one at a time (a run's commands read back
/// from a file): a few numbers and the worst configuration so far.
#[derive(Debug, Clone)]
pub struct SweepAcc {
    min_scene: f64,
    min_self: f64,
    worst_margin: f64,
    worst_index: usize,
    worst_q: Option<Joints>,
    below: usize,
    certified: f64,
    prev: Option<(Joints, f64)>,
    seen: usize,
}

impl Default for SweepAcc {
    fn default() -> Self {
        Self {
            min_scene: f64::INFINITY,
            min_self: f64::INFINITY,
            worst_margin: f64::INFINITY,
            worst_index: 0,
            worst_q: None,
            below: 0,
            certified: f64::INFINITY,
            prev: None,
            seen: 0,
        }
    }
}

impl SweepAcc {
    /// The next configuration, checked with `checker` (the same checker for every one).
    pub fn add(&mut self, checker: &Checker, q: &Joints) {
        let ne = checker.env.len();
        let rec = checker.record(q);
        let v = rec.values();
        let mut margin = f64::INFINITY;
        for (e, (d, entry)) in v.iter().zip(&checker.entries).enumerate() {
            if e < ne {
                self.min_scene = self.min_scene.min(*d);
            } else {
                self.min_self = self.min_self.min(*d);
            }
            margin = margin.min(d - entry.keep);
        }
        if margin < 0.0 {
            self.below += 1;
        }
        if margin < self.worst_margin {
            (self.worst_margin, self.worst_index) = (margin, self.seen);
            self.worst_q = Some(*q);
        } else if self.worst_q.is_none() {
            // Index 0 until a margin is smaller, as `worst_index` says.
            self.worst_q = Some(*q);
        }
        if let Some((pq, pm)) = &self.prev {
            self.certified = self
                .certified
                .min(checker.segment_margin(pq, *pm, q, margin));
        }
        self.prev = Some((*q, margin));
        self.seen += 1;
    }

    /// The sweep so far; `named`: with the closest entries at the worst configuration.
    pub fn finish(&self, checker: &Checker, named: bool) -> Sweep {
        let ne = checker.env.len();
        let worst = match (&self.worst_q, named) {
            (Some(q), true) => checker
                .contacts(q)
                .iter()
                .map(|c| {
                    format!(
                        "{} at {:.4} m (must keep {:.3} m)",
                        c.what, c.distance_m, c.keep_m
                    )
                })
                .collect(),
            _ => Vec::new(),
        };
        Sweep {
            min_scene_m: (ne > 0 && self.min_scene.is_finite()).then_some(self.min_scene),
            min_self_m: (!checker.pairs.is_empty() && self.min_self.is_finite())
                .then_some(self.min_self),
            worst_index: self.worst_index,
            worst,
            below: self.below,
            certified_margin_m: self.certified.is_finite().then_some(self.certified),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_bounds_agree_with_the_published_table_up_to_the_radius_convention() {
        // COLLISION.md section 5 (radius r0 + 0.03 included): c7a j = 1..7, hand_b j = 7.
        let m = RobotModel::panda();
        let caps = robot_capsules(&m).unwrap();
        let c7a = caps.iter().find(|c| c.name == "c7a").unwrap();
        let r = axis_distance_bounds(&m, c7a);
        let table = [1.031, 1.031, 0.787, 0.705, 0.238, 0.238, 0.070];
        for c in 0..7 {
            // Ours at r0 (the table's minus 0.03): the same triangle-inequality bound with the
            // first offset's axial part dropped, so never above the table's and within 10 cm.
            let t = table[c] - 0.03;
            assert!(
                r[c] <= t + 1e-3 && r[c] > t - 0.1,
                "joint {}: {} vs {t}",
                c + 1,
                r[c]
            );
        }
        assert!((r[6] - (table[6] - 0.03)).abs() < 1e-9);
    }

    #[test]
    fn every_configuration_in_the_widest_certified_tube_keeps_the_clearance() {
        use rand::{Rng, SeedableRng};
        let m = RobotModel::panda().with_tool_geometry_builtin("franka_hand");
        let text = "[[object]]\nname = \"block\"\nshape = \"box\"\ncenter = [0.55, 0.0, 0.35]\n\
                    half_extents = [0.08, 0.3, 0.08]\n";
        let scene = Scene::parse(text, "block.toml").unwrap();
        let checker = Checker::new(&m, Some(&scene), CollisionOptions::default()).unwrap();
        let lim = *m.limits();
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let (mut certified, mut wide, mut probes) = (0, 0, 0);
        while certified < 150 {
            let qa: Joints =
                std::array::from_fn(|c| rng.random_range(lim.q_min_rad[c]..lim.q_max_rad[c]));
            let qb: Joints = std::array::from_fn(|c| {
                (qa[c] + rng.random_range(-0.08..0.08)).clamp(lim.q_min_rad[c], lim.q_max_rad[c])
            });
            let (ra, rb) = (checker.record(&qa), checker.record(&qb));
            if !checker.free(&ra) || !checker.free(&rb) {
                continue;
            }
            let tube = checker.edge_tube_rad(&qa, &ra, &qb, &rb, 0.3);
            if tube < 0.0 {
                continue;
            }
            certified += 1;
            wide += usize::from(tube > 0.005);
            // The corners of the tube's boxes along the chord are where a capsule moves most.
            for _ in 0..60 {
                let u: f64 = rng.random_range(0.0..=1.0);
                let q: Joints = std::array::from_fn(|c| {
                    let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                    qa[c] + (qb[c] - qa[c]) * u + sign * tube * rng.random_range(0.9..=1.0)
                });
                let rec = checker.record(&q);
                probes += 1;
                assert!(
                    checker.free(&rec),
                    "q = {q:?} within {tube} rad of the chord from {qa:?} to {qb:?} is not free                      (margin {})",
                    checker.margin(&rec)
                );
            }
        }
        // Not vacuous: many edges get tubes ten times the planner's 0.5 mrad.
        assert!(
            wide > 10,
            "only {wide} of {certified} tubes wider than 5 mrad"
        );
        assert_eq!(probes, 150 * 60);
    }

    #[test]
    fn axis_bounds_hold_on_random_motions() {
        use rand::{Rng, SeedableRng};
        let m = RobotModel::panda().with_tool_geometry_builtin("franka_hand");
        let caps = robot_capsules(&m).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let lim = *m.limits();
        for _ in 0..2000 {
            let q: Joints =
                std::array::from_fn(|c| rng.random_range(lim.q_min_rad[c]..lim.q_max_rad[c]));
            let c = rng.random_range(0..7);
            let dq = rng.random_range(-0.05..0.05);
            let mut q2 = q;
            q2[c] += dq;
            let f1 = fk_frames(&m, &q);
            let f2 = fk_frames(&m, &q2);
            for cap in &caps {
                if cap.frame == 0 || (cap.frame as usize) < c + 1 {
                    continue;
                }
                let r = axis_distance_bounds(&m, cap)[c];
                let (t1, t2) = (
                    &f1.base_from_link[cap.frame as usize - 1],
                    &f2.base_from_link[cap.frame as usize - 1],
                );
                for s in 0..=10 {
                    let p = cap.a + (cap.b - cap.a) * (s as f64 / 10.0);
                    let moved = ((t1 * Point3::from(p)) - (t2 * Point3::from(p))).norm();
                    // The capsule's surface moves at most r |dq| (the axis point moves less).
                    assert!(
                        moved <= (r - cap.r) * dq.abs() + 1e-12,
                        "{} joint {}: moved {moved} > {}",
                        cap.name,
                        c + 1,
                        r * dq.abs()
                    );
                }
            }
        }
    }

    /// Heights above the base of Drake's iiwa link frames 0..7 and the flange with the arm
    /// straight up (q = 0), from `iiwa14_primitive_collision.urdf`'s joint origins
    /// (`shared/ARMS-MORE.md` 1.2): an independent placement of the links.
    const IIWA14_LINK_Z_M: [f64; 9] = [0.0, 0.1575, 0.36, 0.5645, 0.78, 0.9645, 1.18, 1.261, 1.306];

    #[test]
    fn kuka_capsules_sit_on_their_links_of_the_straight_arm() {
        for name in ["iiwa14", "iiwa7", "med7", "med14"] {
            let m = RobotModel::builtin_by_name(name).unwrap();
            let caps = robot_capsules(&m).unwrap();
            assert_eq!(caps.len(), 8, "{name}");
            let f = fk_frames(&m, &[0.0; 7]);
            // The 7 kg arms are 40 mm shorter below the elbow's joint 4 (d_bs 0.34, d_se 0.40).
            let short = if name.ends_with('7') { 0.04 } else { 0.0 };
            let z: Vec<f64> = IIWA14_LINK_Z_M
                .iter()
                .enumerate()
                .map(|(k, z)| match k {
                    0 | 1 => *z,
                    2 | 3 => z - 0.02,
                    _ => z - short,
                })
                .collect();
            for c in &caps {
                let k = c.link as usize;
                for p in [c.a, c.b] {
                    let w = if c.frame == 0 {
                        p
                    } else {
                        (f.base_from_link[c.frame as usize - 1] * Point3::from(p)).coords
                    };
                    // Within the link, between its frame's origin and the next one's (each
                    // end sphere's centre lies inside the mesh it encloses), and near the axis.
                    let (lo, hi) = (z[k] - 0.06, z[k + 1] + 0.06);
                    assert!(
                        w.z >= lo && w.z <= hi && w.xy().norm() < 0.06,
                        "{name} link {k}: end at {w:?}, outside z {lo:.3}..{hi:.3}"
                    );
                }
            }
            // The straight arm keeps every checked pair beyond the self-distance cutoff (5 cm:
            // farther distances are recorded as the cutoff), and only the base against the
            // wrist and hand (links 5-7) is checked.
            let checker = Checker::new(&m, None, CollisionOptions::default()).unwrap();
            let sweep = checker.sweep(&[[0.0; 7]]);
            assert!(sweep.min_self_m.unwrap() >= 0.05, "{name}: {sweep:?}");
            for &(i, j) in &checker.pairs {
                let (a, b) = (
                    caps[i].link.min(caps[j].link),
                    caps[i].link.max(caps[j].link),
                );
                assert!(
                    a == 0 && b >= 5,
                    "{name}: pair of links {a} and {b} checked"
                );
            }
            assert_eq!(checker.pairs.len(), 3, "{name}");
            // Folded back (joint 2 at 115 deg, joint 4 at -115 deg: the forearm over the
            // base), the hand comes within the cutoff of the base or into it.
            let folded = [0.0, 2.0, 0.0, -2.0, 0.0, 0.0, 0.0];
            let close = checker.sweep(&[folded]).min_self_m.unwrap();
            assert!(
                close < 0.05,
                "{name}: folded, the hand is {close} m from the base"
            );
        }
    }

    #[test]
    fn scenes_with_more_objects_than_the_checker_handles_are_refused() {
        let text: String = (0..=MAX_OBJECTS)
            .map(|k| format!("[[object]]\nname = \"b{k}\"\nshape = \"sphere\"\ncenter = [2, {k}, 0]\nradius = 0.1\n"))
            .collect();
        let scene = Scene::parse(&text, "many").unwrap();
        let e = Checker::new(
            &RobotModel::panda(),
            Some(&scene),
            CollisionOptions::default(),
        )
        .unwrap_err();
        assert_eq!(e, CheckerError::TooManyObjects(MAX_OBJECTS + 1));
    }

    #[test]
    fn records_round_down() {
        for d in [0.0, 0.03, 0.123456, 1.5, 2.7] {
            let e = encode(d);
            assert!(
                decode(e) <= d && d - decode(e) < RECORD_QUANTUM_M + 1e-12,
                "{d}"
            );
        }
    }

    #[test]
    fn a_sweep_names_the_configuration_that_comes_closest_wherever_it_is() {
        // The Panda against a box in front of it: the arm stretched towards the box comes
        // closer than required, the others do not.
        let m = RobotModel::panda();
        let text = "[[object]]\nname = \"block\"\nshape = \"box\"\ncenter = [0.75, 0.0, 0.35]\n\
                    half_extents = [0.08, 0.3, 0.08]\n";
        let scene = Scene::parse(text, "block.toml").unwrap();
        let checker = Checker::new(&m, Some(&scene), CollisionOptions::default()).unwrap();
        let far = [0.0, -0.6, 0.0, -2.4, 0.0, 1.8, 0.7];
        let near = [0.0, 0.6, 0.0, -1.2, 0.0, 1.8, 0.7];
        let mid: Joints = std::array::from_fn(|j| 0.5 * (far[j] + near[j]));
        let configs = [far, mid, near, mid, far];
        let s = checker.sweep_named(&configs);
        assert_eq!(s.worst_index, 2, "{s:?}");
        assert!(s.below >= 1 && !s.worst.is_empty(), "{s:?}");
        assert!(s.worst.iter().any(|w| w.contains("block")), "{s:?}");
        // The same configurations in another order: the same closest approach, named at its
        // new place; the unnamed sweep agrees on every number.
        let turned = [near, far, mid, far, mid];
        let t = checker.sweep_named(&turned);
        assert_eq!(t.worst_index, 0);
        assert_eq!(
            (t.worst.clone(), t.below, t.min_scene_m),
            (s.worst.clone(), s.below, s.min_scene_m)
        );
        let u = checker.sweep(&configs);
        assert!(u.worst.is_empty());
        assert_eq!(
            (u.worst_index, u.below, u.min_scene_m, u.certified_margin_m),
            (s.worst_index, s.below, s.min_scene_m, s.certified_margin_m)
        );
        // Every configuration clear: the first is named (with nothing closer than required).
        let clear = checker.sweep_named(&[far, far]);
        assert_eq!((clear.worst_index, clear.below), (0, 0));
        assert!(clear.worst.is_empty(), "{clear:?}");
    }
}
