//! The offline planner: the IK grid, the dynamic program over it, and the policy
//! (DESIGN.md sections 3-4, which are the specification).
//!
//! Node `(i, k, s)`: an IK solution of the adjusted pose `T_i(b_k)` with `s = (j, branch)`,
//! the redundancy parameter (q7, or psi for SRS arms) `= a_j`, inside the (margin-shrunk) limits and not near-singular. `L(i, k, s)` is the
//! largest step bound `t` for which, standing on the node, every offset sequence with
//! `|c_x - c_{x-1}| <= t` can be followed to the end when each offset is revealed only at its
//! sampling point. `d_max = max_s L(0, 0, s)`.
//!
//! [`plan`] runs three stages:
//! 1. **Backward pass** (`dp`): layer by layer from the end, evaluate the IK of layer `i`
//!    in parallel, compute `L` of its nodes from layer `i + 1`, keep only `L` (one byte per
//!    grid slot) and the joint vectors of two layers at a time.
//! 2. **Start**: the node at point 0, offset 0 with the largest `L` (or the one nearest
//!    `start_q`).
//! 3. **Forward pass** (`policy`): from the start, for every reachable node and every next
//!    offset within `d`, choose the successor (rule [`PolicyRule`]); only the joint vectors of
//!    the layer being expanded are recomputed. The nodes kept are exactly the closure that the
//!    executor can visit.

mod clash;
mod dp;
pub mod file;
mod grid;
mod policy;
mod stream;

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::collision::scene::{Scene, SceneError, SceneSpec};
use crate::collision::{Checker, CollisionOptions};
use crate::ik::{Branch, RedundantIk};
use crate::path::{Path, PathPoint};
use crate::robot::{PositionVelocityLimit, RobotModel, RobotSpec};
use crate::{Joints, DOF};

pub use clash::{check_nodes_against, PlanClash};
pub use file::{write_export, ExportNode, PlanExport};
pub use stream::{
    zero_offset_chain, Layer, Layers, NodeBlocks, PlanBlocks, PlanInMemory, PlanSource,
    StreamOptions, StreamedPlan,
};

/// Which IK branches become grid nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Branches {
    /// All eight branches are separate nodes (can only enlarge `d`).
    All,
    /// One fixed branch, as the paper's bijective mapping does.
    Single(#[serde(with = "branch_label")] Branch),
}

mod branch_label {
    use crate::ik::Branch;
    use serde::{Deserialize, Deserializer, Serializer};

    pub(super) fn serialize<S: Serializer>(b: &Branch, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(b.label())
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Branch, D::Error> {
        let s = String::deserialize(d)?;
        Branch::from_label(&s)
            .ok_or_else(|| serde::de::Error::custom(format!("unknown branch `{s}`")))
    }
}

/// How the successor is chosen among those that keep the guarantee (`L >= d`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyRule {
    /// The smallest weighted joint motion `sum_c (dq_c / qd_max_c)^2` (smoothest; default).
    #[default]
    MinMotion,
    /// The largest `L`, ties broken by the smallest motion (the paper's rule).
    MaxL,
    /// Closest to a smooth q7 schedule, ties (within a grid step) by the smallest motion: after
    /// the backward pass, the q7 band of the nodes that keep the guarantee at offset 0 is
    /// smoothed into one curve (see `policy::smooth_q7_target`), and every successor's cost is
    /// `((q7' - target) / spacing)^2 + motion`. The q7 a min-motion policy follows hugs an edge
    /// of that band and so turns where the edge turns; this one runs through it.
    SmoothQ7,
}

/// The grid: sampling interval, redundancy-parameter samples, offsets, and what counts as a node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    /// Sampling interval, seconds (default 0.01); the path is resampled at it.
    pub dt_s: f64,
    /// Number of samples `m` of the redundancy parameter (default 360): q7 over joint 7's
    /// full range for the Franka arms, psi around the circle (`2 pi / m` apart) for SRS arms.
    /// Files written before the parameter was generic call it `q7_samples`.
    #[serde(alias = "q7_samples")]
    pub param_samples: usize,
    /// Lower end of the offset range, metres (default -0.02).
    pub offset_min_m: f64,
    /// Upper end of the offset range, metres (default 0.02).
    pub offset_max_m: f64,
    /// Offset steps `o` on each side: `2o + 1` offsets (default 10).
    pub offset_steps: usize,
    /// Which IK branches become nodes (default all).
    pub branches: Branches,
    /// A node is dropped when any of its singularity factors is below this (Franka
    /// `|sin q2|`, `|cos q5|`, `|sin(q4 - gamma)|`; SRS `|sin q2|`, `|sin q6|`, `|sin q4|`;
    /// default 0.05; 0 disables).
    pub singularity_threshold: f64,
    /// Shrink the position limits by the braking distance `v^2 / (2 a_max)` (default true).
    pub braking_margins: bool,
    /// Factor (0, 1] on the velocity limits the DP enforces (default 1).
    pub velocity_scale: f64,
}

impl Default for GridSpec {
    fn default() -> Self {
        Self {
            dt_s: 0.01,
            param_samples: 360,
            offset_min_m: -0.02,
            offset_max_m: 0.02,
            offset_steps: 10,
            branches: Branches::All,
            singularity_threshold: 0.05,
            braking_margins: true,
            velocity_scale: 1.0,
        }
    }
}

impl GridSpec {
    /// Offset of index `k` (`-o..=o`), metres: `b_k = y_min + (k + o)(y_max - y_min) / 2o`.
    pub fn offset_m(&self, k: i32) -> f64 {
        let o = self.offset_steps as f64;
        self.offset_min_m + (f64::from(k) + o) * (self.offset_max_m - self.offset_min_m) / (2.0 * o)
    }

    /// All `2o + 1` offsets, index 0 is `k = -o`.
    pub fn offsets_m(&self) -> Vec<f64> {
        let o = self.offset_steps as i32;
        (-o..=o).map(|k| self.offset_m(k)).collect()
    }

    /// The parameter samples `a_j` (see [`crate::ik::Parameter::samples`]): for q7
    /// `q7_min + j (q7_max - q7_min) / (m - 1)`, for psi `-pi + j 2 pi / m`. Empty for a robot
    /// no closed-form IK fits.
    pub fn param_values_rad(&self, model: &RobotModel) -> Vec<f64> {
        crate::ik::ArmIk::new(model)
            .map(|ik| ik.parameter().samples(self.param_samples))
            .unwrap_or_default()
    }

    fn validate(&self) -> Result<(), PlanError> {
        let bad =
            |field: &'static str, reason: String| Err(PlanError::InvalidSpec { field, reason });
        if self.param_samples < 2 || self.param_samples > 65_535 {
            return bad(
                "samples",
                format!("{} must be in 2..=65535", self.param_samples),
            );
        }
        if self.offset_steps < 1 || self.offset_steps > 60 {
            return bad(
                "offset_steps",
                format!("{} must be in 1..=60", self.offset_steps),
            );
        }
        if !(self.offset_min_m.is_finite()
            && self.offset_max_m.is_finite()
            && self.offset_min_m < self.offset_max_m)
        {
            return bad(
                "offset_range",
                format!(
                    "[{}, {}] must be finite with min < max",
                    self.offset_min_m, self.offset_max_m
                ),
            );
        }
        if !(self.velocity_scale > 0.0 && self.velocity_scale <= 1.0) {
            return bad(
                "velocity_scale",
                format!("{} must be in (0, 1]", self.velocity_scale),
            );
        }
        if !(self.singularity_threshold >= 0.0 && self.singularity_threshold < 1.0) {
            return bad(
                "singularity_threshold",
                format!("{} must be in [0, 1)", self.singularity_threshold),
            );
        }
        Ok(())
    }
}

/// Everything the planner takes besides the robot and the path.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlanConfig {
    /// The grid.
    pub grid: GridSpec,
    /// The successor rule.
    pub policy: PolicyRule,
    /// If given, the start is the node at point 0, offset 0 nearest this configuration.
    pub start_q: Option<Joints>,
    /// Collision checking (none: joint limits only, as in the paper).
    pub collision: Option<CollisionSetup>,
    /// Bytes of the backward pass's finished layers kept in memory (`None`:
    /// [`DEFAULT_LAYER_MEMORY_BYTES`]); the layers beyond it go to an anonymous temporary file
    /// and are read back by the forward pass. The plan does not depend on it (bit for bit).
    pub layer_memory_bytes: Option<u64>,
}

/// The default memory budget of the backward pass's finished layers: 256 MiB (H, the headline
/// configuration, has about 400 MiB of them and spills 193 MiB; a 60 s path at the same
/// resolution has about 2.4 GiB). What goes beyond is written once and read once: 0.2-0.4 s
/// for H's 312 MiB with a 64 MiB budget here. (512 MiB until the plan was written block by
/// block, when the plan itself made most of a long path's memory.)
pub const DEFAULT_LAYER_MEMORY_BYTES: usize = 256 << 20;

impl PlanConfig {
    /// The budget of the backward pass's layers in memory, bytes.
    pub fn layer_budget(&self) -> usize {
        self.layer_memory_bytes
            .map_or(DEFAULT_LAYER_MEMORY_BYTES, |b| {
                usize::try_from(b).unwrap_or(usize::MAX)
            })
    }
}

/// What a plan is checked against besides the joint limits.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionSetup {
    /// The scene (none: self-collision only).
    pub scene: Option<Scene>,
    /// Clearance, self-collision, tube.
    pub options: CollisionOptions,
}

impl CollisionSetup {
    /// What the planning options ask of `robot`: `scene`, and self-collision if
    /// `self_collision` and the robot has collision geometry; `None` when nothing is checked.
    ///
    /// # Errors
    /// [`PlanError::InvalidSpec`] for a scene with a robot without collision geometry.
    pub fn for_robot(
        robot: &RobotModel,
        scene: Option<Scene>,
        clearance_m: f64,
        self_collision: bool,
        tube_rad: f64,
    ) -> Result<Option<Self>, PlanError> {
        let self_collision = self_collision && robot.spec().geometry.is_some();
        if scene.is_none() && !self_collision {
            return Ok(None);
        }
        if robot.spec().geometry.is_none() {
            return Err(PlanError::InvalidSpec {
                field: "scene",
                reason: format!(
                    "a scene needs the robot's collision geometry, but robot `{}` has none (add a [geometry] table with capsules to its robot file; `flexpath robot` prints the built-in one)",
                    robot.name()
                ),
            });
        }
        Ok(Some(Self {
            scene,
            options: CollisionOptions {
                clearance_m,
                self_collision,
                tube_rad,
                ..CollisionOptions::default()
            },
        }))
    }

    /// The checker for `model`.
    ///
    /// # Errors
    /// [`PlanError::InvalidSpec`] when the robot has no geometry or an option is invalid.
    pub fn checker(&self, model: &RobotModel) -> Result<Checker, PlanError> {
        Checker::new(model, self.scene.as_ref(), self.options).map_err(|e| PlanError::InvalidSpec {
            field: "collision",
            reason: e.to_string(),
        })
    }

    /// What a plan file records of it.
    pub fn record(&self) -> PlanCollision {
        PlanCollision {
            options: self.options,
            scene: self.scene.as_ref().map(|s| s.spec().clone()),
            scene_checksum: self.scene.as_ref().map(Scene::checksum),
        }
    }
}

/// The collision checking a plan was made with (kept in plan files).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanCollision {
    /// Clearance, self-collision, tube.
    pub options: CollisionOptions,
    /// The scene, as parsed.
    pub scene: Option<SceneSpec>,
    /// The scene's checksum ([`Scene::checksum`]).
    pub scene_checksum: Option<u32>,
}

impl PlanCollision {
    /// What a run of a plan made with this collision checking (`own`; `None` for a plan
    /// without) is guarded by when run among `scene` (`None`: the plan's own) with at least
    /// `clearance_m` (`None`: the plan's): the setup, and whether it is new to the plan, so
    /// that every node and edge of the plan must be checked against it first
    /// ([`check_nodes_against`], [`Plan::check_against`]). The same scene with no larger a
    /// clearance is not new. `None` when nothing is checked.
    ///
    /// # Errors
    /// The plan's own scene does not validate.
    pub fn for_run(
        own: Option<&Self>,
        scene: Option<Scene>,
        clearance_m: Option<f64>,
    ) -> Result<Option<(CollisionSetup, bool)>, SceneError> {
        let own = own.map(Self::setup).transpose()?;
        let Some(scene) = scene else {
            return Ok(own.map(|setup| (setup, false)));
        };
        let mut options = own
            .as_ref()
            .map_or_else(CollisionOptions::default, |o| o.options);
        if let Some(c) = clearance_m {
            options.clearance_m = c;
        }
        let same = own.as_ref().is_some_and(|o| {
            o.scene.as_ref().map(Scene::checksum) == Some(scene.checksum())
                && o.options.clearance_m >= options.clearance_m
        });
        Ok(Some((
            CollisionSetup {
                scene: Some(scene),
                options,
            },
            !same,
        )))
    }

    /// The setup again (the scene re-validated).
    ///
    /// # Errors
    /// The scene's error (a plan file whose scene does not validate).
    pub fn setup(&self) -> Result<CollisionSetup, SceneError> {
        let scene = match &self.scene {
            Some(spec) => Some(Scene::from_spec(spec.clone(), "the plan file's scene")?),
            None => None,
        };
        if let (Some(s), Some(c)) = (&scene, self.scene_checksum) {
            if s.checksum() != c {
                return Err(SceneError {
                    file: "the plan file's scene".into(),
                    place: "checksum".into(),
                    reason: format!("{:08x} recorded, {:08x} computed", c, s.checksum()),
                });
            }
        }
        Ok(CollisionSetup {
            scene,
            options: self.options,
        })
    }
}

/// How much of its velocity limit the grid lets a joint parameter move per step (see
/// [`param_velocity_use`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamVelocityUse {
    /// The parameter's joint, 0-based.
    pub joint: usize,
    /// Samples an edge may move the parameter by.
    pub window: usize,
    /// Spacing of the samples, rad.
    pub spacing_rad: f64,
    /// The joint's velocity step, `qd_max * dt`, rad.
    pub step_rad: f64,
    /// `window * spacing / step`: the share of the velocity limit an edge can use.
    pub share: f64,
    /// The sample count between half and twice the grid's that uses the most of it (the
    /// one nearest the grid's among equals).
    pub suggested_samples: usize,
    /// Its share.
    pub suggested_share: f64,
}

/// The share of the parameter's velocity limit that the grid's sampling lets an edge use,
/// for a parameter that is a joint (q7 of the Franka arms, a locked joint): an edge moves it
/// by a whole number of samples, at most `floor(qd_max dt / spacing)`, so a sample count whose
/// spacing falls just above a divisor of the step wastes speed (the Sawyer's 1.5 rad/s at 720
/// samples of q7 and 10 ms: 58 %). `None` for the arm angle psi, whose step the grid bounds
/// per offset row from the arm's geometry.
///
/// # Errors
/// The robot has no IK.
pub fn param_velocity_use(
    model: &RobotModel,
    spec: &GridSpec,
) -> Result<Option<ParamVelocityUse>, PlanError> {
    let param = crate::ik::ArmIk::new(model)?.parameter();
    let Some(joint) = param.joint() else {
        return Ok(None);
    };
    let step_rad = EnforcedLimits::new(model, spec).qd_max_rad_s[joint] * spec.dt_s;
    let use_at = |m: usize| {
        let v = param.samples(m);
        let spacing = v[1] - v[0];
        let w = grid::param_window(step_rad, spacing, param.wraps, v.len());
        (w, spacing, w as f64 * spacing / step_rad)
    };
    let m = spec.param_samples.max(2);
    let (window, spacing_rad, share) = use_at(m);
    let mut best = (m, share);
    for n in (m / 2).max(2)..=2 * m {
        let s = use_at(n).2;
        if s > best.1 + 1e-9 || ((s - best.1).abs() <= 1e-9 && n.abs_diff(m) < best.0.abs_diff(m)) {
            best = (n, s);
        }
    }
    Ok(Some(ParamVelocityUse {
        joint,
        window,
        spacing_rad,
        step_rad,
        share,
        suggested_samples: best.0,
        suggested_share: best.1,
    }))
}

/// The limits the DP actually enforces (after braking margins and velocity scaling).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EnforcedLimits {
    /// Lower position limits, rad.
    pub q_min_rad: Joints,
    /// Upper position limits, rad.
    pub q_max_rad: Joints,
    /// Velocity limits, rad/s.
    pub qd_max_rad_s: Joints,
    /// The robot's position-dependent velocity limits, scaled like `qd_max_rad_s`: every edge
    /// keeps its velocity inside them at both ends (absent for robots without them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qd_position_based: Option<[PositionVelocityLimit; DOF]>,
}

impl EnforcedLimits {
    /// The limits for `model` under `grid`'s margins and velocity scale.
    ///
    /// The braking margin of a joint keeps every node from where braking at the acceleration
    /// limit from the fastest allowed velocity could cross the position limit: `qd^2 / (2
    /// qdd_max)` with a constant velocity limit; with position-dependent limits, the margin
    /// that the curve leaves necessary (found on a 1e-4 rad scan), which is much smaller
    /// where the curve's deceleration is below the acceleration limit.
    pub fn new(model: &RobotModel, grid: &GridSpec) -> Self {
        let l = model.limits();
        let scale = grid.velocity_scale;
        let qd: Joints = std::array::from_fn(|c| l.qd_max_rad_s[c] * scale);
        let pb = l.qd_position_based.map(|pb| pb.map(|p| p.scaled(scale)));
        let mut q_min_rad = l.q_min_rad;
        let mut q_max_rad = l.q_max_rad;
        if grid.braking_margins {
            for c in 0..DOF {
                let a = l.qdd_max_rad_s2[c];
                match &pb {
                    None => {
                        let margin = qd[c] * qd[c] / (2.0 * a);
                        q_min_rad[c] += margin;
                        q_max_rad[c] -= margin;
                    }
                    Some(pb) => {
                        let (lo, hi) = (l.q_min_rad[c], l.q_max_rad[c]);
                        let steps = ((hi - lo) / 1e-4).ceil() as usize;
                        let at = |i: usize| lo + (hi - lo) * i as f64 / steps as f64;
                        // Upper: the largest q whose allowed speed cannot stop before q_max.
                        let brakes_up = |q: f64| {
                            let v = pb[c].upper_rad_s(qd[c], q);
                            v * v / (2.0 * a) <= hi - q
                        };
                        let brakes_down = |q: f64| {
                            let v = pb[c].lower_rad_s(qd[c], q);
                            v * v / (2.0 * a) <= q - lo
                        };
                        if let Some(i) = (0..=steps).rev().find(|&i| !brakes_up(at(i))) {
                            q_max_rad[c] = at(i) - 1e-4;
                        }
                        if let Some(i) = (0..=steps).find(|&i| !brakes_down(at(i))) {
                            q_min_rad[c] = at(i) + 1e-4;
                        }
                    }
                }
            }
        }
        Self {
            q_min_rad,
            q_max_rad,
            qd_max_rad_s: qd,
            qd_position_based: pb,
        }
    }

    /// Whether `q` lies inside the position limits.
    pub fn contains(&self, q: &Joints) -> bool {
        (0..DOF).all(|c| q[c] >= self.q_min_rad[c] && q[c] <= self.q_max_rad[c])
    }

    /// Whether the velocity of joint `c` on an edge from `a` to `b` taking `dt_s` lies inside
    /// the position-dependent velocity limits at both ends (always true without them; the
    /// constant limit `qd_max_rad_s` is checked separately).
    #[inline]
    pub fn edge_in_position_based(&self, c: usize, a: f64, b: f64, dt_s: f64) -> bool {
        match &self.qd_position_based {
            None => true,
            Some(pb) => {
                let v = (b - a) / dt_s;
                pb[c].allows(a, v) && pb[c].allows(b, v)
            }
        }
    }
}

/// One node of a plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanNode {
    /// Sampling point index `0..=n`.
    pub i: u32,
    /// Offset index `-o..=o`.
    pub k: i32,
    /// Parameter sample index `0..m` (q7 or psi).
    pub j: u32,
    /// IK branch id ([`Branch::id`]).
    pub branch: u8,
    /// The node's `L`.
    pub l: i8,
    /// Joint angles, rad.
    pub q: Joints,
}

/// Marks a missing successor in [`Plan::next`].
pub const NO_NODE: u32 = u32::MAX;

/// Everything about a plan but its nodes: the robot, the grid, the path, `d` and the start.
/// What an executor, a run's report or a view needs besides the nodes it looks up; a
/// [`Plan`] dereferences to it, and so does a plan read through a window of layers
/// ([`StreamedPlan`]).
#[derive(Debug, Clone, PartialEq)]
pub struct PlanHead {
    /// The robot description planned for.
    pub robot: RobotSpec,
    /// The grid.
    pub grid: GridSpec,
    /// The successor rule used.
    pub policy: PolicyRule,
    /// The limits the DP enforced.
    pub limits: EnforcedLimits,
    /// The resampled path, `n + 1` points.
    pub path: Vec<PathPoint>,
    /// The redundancy parameter's samples, rad (q7 or psi: see [`PlanHead::parameter`]).
    pub param_values_rad: Vec<f64>,
    /// The guaranteed step bound of this plan (offset indices per sampling step).
    pub d: i32,
    /// The best `L` over all start nodes (equals `d` unless `start_q` chose another start).
    pub d_max: i32,
    /// Index of the start node in the plan's nodes.
    pub start: u32,
    /// The collision checking it was made with (none: joint limits only).
    pub collision: Option<PlanCollision>,
}

/// A computed plan: the path, the grid, `d` ([`PlanHead`], which it dereferences to), and the
/// policy over the reachable nodes.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Everything but the nodes.
    pub head: PlanHead,
    /// The nodes reachable from the start under the policy, layer by layer.
    pub nodes: Vec<PlanNode>,
    /// Successors: node `x` of a layer before the last has `2d + 1` entries starting at
    /// `x * (2d + 1)`, for `k' = k - d ..= k + d`; [`NO_NODE`] where `k'` is outside `-o..=o`.
    pub next: Vec<u32>,
}

impl std::ops::Deref for Plan {
    type Target = PlanHead;
    fn deref(&self) -> &PlanHead {
        &self.head
    }
}

impl std::ops::DerefMut for Plan {
    fn deref_mut(&mut self) -> &mut PlanHead {
        &mut self.head
    }
}

impl PlanHead {
    /// The robot's closed-form IK and its redundancy parameter (`None` for a robot description
    /// no solver fits, which a valid plan never has).
    pub fn ik(&self) -> Option<crate::ik::ArmIk> {
        let model = RobotModel::new(self.robot.clone()).ok()?;
        crate::ik::ArmIk::new(&model).ok()
    }

    /// The redundancy parameter the plan's grid samples (q7 if the robot fits no solver).
    pub fn parameter(&self) -> crate::ik::Parameter {
        use crate::ik::RedundantIk;
        self.ik().map_or(
            crate::ik::Parameter {
                name: "q7",
                min_rad: self.param_values_rad.first().copied().unwrap_or(0.0),
                max_rad: self.param_values_rad.last().copied().unwrap_or(0.0),
                wraps: false,
            },
            |ik| ik.parameter(),
        )
    }

    /// Number of sampling intervals `n`.
    pub fn n(&self) -> usize {
        self.path.len() - 1
    }

    /// Offset indices per side `o`.
    pub fn o(&self) -> i32 {
        self.grid.offset_steps as i32
    }

    /// `d` in metres per sampling step.
    pub fn d_m_per_step(&self) -> f64 {
        f64::from(self.d) * (self.grid.offset_max_m - self.grid.offset_min_m)
            / (2.0 * self.grid.offset_steps as f64)
    }
}

impl Plan {
    /// The successor of node `x` for the next offset index `k_next` (which must lie within
    /// `d` of the node's `k` and inside `-o..=o`); `None` otherwise or at the last layer.
    pub fn successor(&self, x: u32, k_next: i32) -> Option<u32> {
        let node = self.nodes.get(x as usize)?;
        let d = self.d;
        if (k_next - node.k).abs() > d || k_next.abs() > self.o() || node.i as usize >= self.n() {
            return None;
        }
        let w = (2 * d + 1) as usize;
        let at = x as usize * w + (k_next - node.k + d) as usize;
        self.next.get(at).copied().filter(|&s| s != NO_NODE)
    }
}

/// Sort key of a successor candidate (smaller is better).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub(crate) struct PlanRuleKey(pub(crate) i32, pub(crate) f64);

/// Why planning failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    /// A grid parameter is out of range.
    #[error("invalid grid parameter {field}: {reason}")]
    InvalidSpec {
        /// The parameter.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The path could not be resampled.
    #[error(transparent)]
    Path(#[from] crate::path::PathError),
    /// The IK cannot handle this robot.
    #[error(transparent)]
    Model(#[from] crate::Error),
    /// `start_q` is not a valid configuration.
    #[error("start_q: {0}")]
    StartQ(String),
    /// The temporary file of the layers beyond the memory budget failed.
    #[error("cannot use the temporary file for the planner's layers beyond its memory budget (--max-memory): {0}")]
    Spill(String),
    /// The plan file could not be written ([`plan_to_file`]).
    #[error("cannot write the plan file: {0}")]
    Write(String),
    /// [`Progress::cancelled`] asked planning to stop.
    #[error("planning was interrupted")]
    Cancelled,
    /// A bug: an invariant of the dynamic program did not hold.
    #[error("internal planner error (please report): {0}")]
    Internal(String),
    /// Some sampling point has no node at some offset.
    #[error(
        "no IK node at sampling point {i} (t = {t_s:.3} s), offset index {k} ({offset_mm:+.2} mm): \
         {reason}.{detail}\n  Try: {hint}\n  See `flexpath map` for where IK exists over (t, parameter) and (t, y, parameter)."
    )]
    NoNode {
        /// Sampling point.
        i: usize,
        /// Its time.
        t_s: f64,
        /// Offset index.
        k: i32,
        /// Offset, mm.
        offset_mm: f64,
        /// Which filter removed every solution.
        reason: NoNodeReason,
        /// For collisions: what blocks the cell closest to free (empty otherwise).
        detail: String,
        /// What to change.
        hint: &'static str,
    },
    /// No start node can follow the path even at constant offset (`d_max = -1`).
    #[error(
        "no plan exists (d_max = -1): at offset 0, no node of sampling point {i} (t = {t_s:.3} s) \
         has a velocity-feasible successor at point {} among {nodes_here} node(s) reachable from \
         the start and {nodes_next} node(s) there.{collision}\n  Try: more samples of the redundancy \
         parameter (`--samples`; the chain moves it by whole samples, and one sample's step in one \
         interval must keep the velocity limits: on a slow path a coarse grid fails where a finer \
         one, or a longer `--dt`, plans), a lower speed along the path (longer path timing), a \
         velocity scale closer to 1, or turning off braking margins.\n  See `flexpath map` for \
         where IK exists.",
        i + 1
    )]
    NoPlan {
        /// The last point reachable at offset 0.
        i: usize,
        /// Its time.
        t_s: f64,
        /// Nodes of point `i` reachable from the start at offset 0.
        nodes_here: usize,
        /// Nodes of point `i + 1` at offset 0.
        nodes_next: usize,
        /// With collision checking: how many velocity-feasible edges the certificate rejected
        /// there (empty otherwise).
        collision: String,
    },
}

/// Which filter removed every IK solution of a grid cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoNodeReason {
    /// The pose is unreachable for every parameter sample (and branch).
    NoIk,
    /// Solutions exist but all lie outside the margin-shrunk limits.
    OutsideLimits,
    /// Solutions inside the limits exist but all are near-singular.
    NearSingular,
    /// Solutions exist only on branches excluded by `--branches single`.
    OtherBranch,
    /// Every remaining solution collides with the scene or itself.
    Collision,
}

impl std::fmt::Display for NoNodeReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::NoIk => {
                "no IK solution at any sample of the redundancy parameter (the pose is out of reach)"
            }
            Self::OutsideLimits => {
                "IK solutions exist only outside the joint limits shrunk by the braking margins"
            }
            Self::NearSingular => "IK solutions inside the limits exist only near singularities",
            Self::OtherBranch => "IK solutions exist only on branches other than the selected one",
            Self::Collision => {
                "every remaining IK solution comes closer to the scene than the clearance or collides with itself"
            }
        })
    }
}

/// Receives progress from long stages (a progress bar in the CLI). Called from one thread.
pub trait Progress {
    /// A stage with `total` steps begins.
    fn start(&mut self, stage: &'static str, total: u64);
    /// `done` steps of the current stage are complete.
    fn advance(&mut self, done: u64);
    /// The current stage has ended.
    fn finish(&mut self);
    /// Planning should stop ([`PlanError::Cancelled`]): asked after every sampling point (a
    /// Ctrl-C handler's flag, say). Never, by default.
    fn cancelled(&self) -> bool {
        false
    }
}

/// A [`Progress`] that ignores everything.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoProgress;

impl Progress for NoProgress {
    fn start(&mut self, _: &'static str, _: u64) {}
    fn advance(&mut self, _: u64) {}
    fn finish(&mut self) {}
}

/// What planning cost.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct PlanStats {
    /// Grid slots `(n + 1) (2o + 1) m`.
    pub grid_cells: u64,
    /// IK calls made in the backward pass.
    pub ik_calls: u64,
    /// Nodes built (IK solutions that passed the limits and singularity filters).
    pub nodes_built: u64,
    /// Nodes with `L >= 0`.
    pub nodes_live: u64,
    /// Nodes kept in the plan (the policy's closure).
    pub nodes_kept: u64,
    /// IK calls made again in the forward pass.
    pub ik_calls_forward: u64,
    /// Time of the backward pass (IK and DP), seconds.
    pub backward_s: f64,
    /// Of which evaluating the grid's IK, seconds (summed over threads / thread count).
    pub ik_s: f64,
    /// Of which computing `L` (the dynamic program proper), seconds.
    pub dp_s: f64,
    /// Of which keeping the live nodes' joint vectors, seconds.
    pub store_s: f64,
    /// Time of the forward pass (policy), seconds.
    pub forward_s: f64,
    /// Collision checking: configurations whose distances were computed.
    pub collision_records: u64,
    /// Collision checking: edges that needed the full test (entry by entry, bisection).
    pub edges_full: u64,
    /// Collision checking: time in the full edge tests, seconds summed over threads / thread
    /// count (the quick tests are counted, not timed: a few nanoseconds each).
    pub edge_full_s: f64,
    /// Total, seconds.
    pub total_s: f64,
    /// Largest half-width of the parameter window in samples: a node's successors are searched
    /// at most this many samples away (q7: joint 7's velocity step; psi: a bound from the
    /// shoulder's velocity steps and the motion of the wrist point, per offset change).
    pub param_window: u64,
    /// Edges the dynamic program tested against the velocity limits (with collision
    /// checking, then certified): the successors it visited. Each node's scan stops at the
    /// first successor good enough and skips what cannot pass (psi: outside the node's own
    /// window; the SRS arms: a branch whose joint sign no step can change).
    pub edges_tested: u64,
    /// Bytes of finished layers written to the temporary file (beyond the memory budget).
    pub spilled_bytes: u64,
}

impl PlanStats {
    /// Total planning time over the IK evaluation's (NaN when no IK was timed).
    pub fn ik_ratio(&self) -> f64 {
        if self.ik_s > 0.0 {
            self.total_s / self.ik_s
        } else {
            f64::NAN
        }
    }
}

/// What a plan is, in a few numbers (`flexpath plan --json` and the Python package's
/// `Plan.summary`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanSummary {
    /// The robot's name.
    pub robot: String,
    /// Sampling points, `n + 1`.
    pub path_points: usize,
    /// Sampling interval, seconds.
    pub dt_s: f64,
    /// The redundancy parameter: `"q7"` or `"psi"`.
    pub param: &'static str,
    /// Parameter samples.
    pub param_samples: usize,
    /// Offset steps `o` on each side of 0.
    pub offset_steps: usize,
    /// One offset step, millimetres.
    pub offset_step_mm: f64,
    /// `"all"` or `"single LABEL"`.
    pub branches: String,
    /// The successor rule.
    pub policy: PolicyRule,
    /// The guaranteed step.
    pub d: i32,
    /// The largest `L` of any start node.
    pub d_max: i32,
    /// `d` in millimetres per sampling step.
    pub d_mm_per_step: f64,
    /// `d` in millimetres per second.
    pub d_mm_per_s: f64,
    /// `d = 2o`: any jump across the whole range.
    pub saturated: bool,
}

impl PlanHead {
    /// The plan in a few numbers.
    pub fn summary(&self) -> PlanSummary {
        let g = &self.grid;
        let step_mm = (g.offset_max_m - g.offset_min_m) / (2.0 * g.offset_steps as f64) * 1e3;
        PlanSummary {
            robot: self.robot.name.clone(),
            path_points: self.path.len(),
            dt_s: g.dt_s,
            param: self.parameter().name,
            param_samples: g.param_samples,
            offset_steps: g.offset_steps,
            offset_step_mm: step_mm,
            branches: match g.branches {
                Branches::All => "all".into(),
                Branches::Single(b) => format!("single {b}"),
            },
            policy: self.policy,
            d: self.d,
            d_max: self.d_max,
            d_mm_per_step: f64::from(self.d) * step_mm,
            d_mm_per_s: f64::from(self.d) * step_mm / g.dt_s,
            saturated: self.d == 2 * g.offset_steps as i32,
        }
    }
}

/// Plans `path` for `model`: the largest guaranteed step `d` and its policy.
///
/// # Errors
/// [`PlanError`] naming the first sampling point, offset and reason when no plan exists.
pub fn plan(
    model: &RobotModel,
    path: &Path,
    config: &PlanConfig,
    progress: &mut dyn Progress,
) -> Result<(Plan, PlanStats), PlanError> {
    plan_with(model, path, config, progress, None)
}

/// [`plan`] straight into a plan file: the nodes go to `out` block by block as the forward
/// pass finishes them (through an anonymous temporary file in `$TMPDIR`, since the file's
/// header, written first, counts them), so the plan is never held in memory. The bytes are
/// those of [`Plan::write_to`] of [`plan`]'s plan. Returns the plan's head, the statistics
/// and the file's length in bytes.
///
/// # Errors
/// As [`plan`]; [`PlanError::Write`] if the temporary file or `out` fails.
pub fn plan_to_file(
    model: &RobotModel,
    path: &Path,
    config: &PlanConfig,
    progress: &mut dyn Progress,
    out: impl std::io::Write,
) -> Result<(PlanHead, PlanStats, u64), PlanError> {
    let write_error = |e: std::io::Error| PlanError::Write(e.to_string());
    // `d` is known only after the backward pass: the sink is made there (see `plan_with`).
    let mut sink = None;
    let (plan, stats) = plan_with(model, path, config, progress, Some(&mut sink))?;
    let sink =
        sink.ok_or_else(|| PlanError::Internal("the plan's block sink was not made".into()))?;
    let mut counted = CountingWriter {
        inner: out,
        bytes: 0,
    };
    sink.finish(&plan.head, &mut counted).map_err(write_error)?;
    Ok((plan.head, stats, counted.bytes))
}

/// Counts what passes through.
struct CountingWriter<W> {
    inner: W,
    bytes: u64,
}

impl<W: std::io::Write> std::io::Write for CountingWriter<W> {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(b)?;
        self.bytes += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

fn plan_with(
    model: &RobotModel,
    path: &Path,
    config: &PlanConfig,
    progress: &mut dyn Progress,
    sink: Option<&mut Option<file::BlockSink>>,
) -> Result<(Plan, PlanStats), PlanError> {
    let t0 = Instant::now();
    config.grid.validate()?;
    if let Some(q) = &config.start_q {
        if let Some(c) = q.iter().position(|v| !v.is_finite()) {
            return Err(PlanError::StartQ(format!("q[{c}] is not finite")));
        }
    }
    let path = path.resample(config.grid.dt_s)?;
    let checker = match &config.collision {
        Some(c) => Some(c.checker(model)?),
        None => None,
    };
    let ctx = grid::GridContext::new(model, &path, &config.grid, checker)?;
    let mut stats = PlanStats {
        grid_cells: (ctx.n_points * ctx.n_offsets * ctx.m) as u64,
        param_window: ctx.windows.iter().copied().max().unwrap_or(0) as u64,
        ..PlanStats::default()
    };
    let backward = dp::backward(&ctx, progress, &mut stats, true, config.layer_budget())?;
    stats.backward_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let sink = match sink {
        Some(slot) => {
            let last = (ctx.n_points - 1) as u32;
            let made = file::BlockSink::new(last).map_err(|e| {
                PlanError::Write(format!(
                    "the temporary file for its node blocks in {} ($TMPDIR): {e}",
                    std::env::temp_dir().display()
                ))
            })?;
            Some(slot.insert(made))
        }
        None => None,
    };
    let plan = policy::forward(&ctx, backward, config, progress, &mut stats, sink)?;
    stats.forward_s = t1.elapsed().as_secs_f64();
    {
        use std::sync::atomic::Ordering::Relaxed;
        let threads = rayon::current_num_threads().max(1) as f64;
        let c = &ctx.cost;
        stats.collision_records = c.records.load(Relaxed);
        stats.edges_full = c.edges_full.load(Relaxed);
        stats.edge_full_s = c.edge_full_ns.load(Relaxed) as f64 * 1e-9 / threads;
    }
    stats.total_s = t0.elapsed().as_secs_f64();
    Ok((plan, stats))
}

/// Seconds as a `Duration` (for display helpers).
pub fn secs(s: f64) -> Duration {
    Duration::from_secs_f64(s.max(0.0))
}

/// Where nodes exist over the grid (the paper's Figs. 3 and 4), and optionally their `L`.
#[derive(Debug, Clone, PartialEq)]
pub struct FeasibilityMap {
    /// Sampling times, seconds (`n + 1`).
    pub times_s: Vec<f64>,
    /// Offsets, metres (`2o + 1`, index 0 is `k = -o`).
    pub offsets_m: Vec<f64>,
    /// Parameter samples (q7 or psi), rad (`m`).
    pub param_values_rad: Vec<f64>,
    /// The parameter's name, `"q7"` or `"psi"`.
    pub param_name: &'static str,
    /// Number of node branches per cell, indexed `(i * (2o + 1) + kk) * m + j`.
    pub branch_count: Vec<u8>,
    /// Largest `L` over the cell's branches (`-1`: no node or no guarantee), same indexing;
    /// present when requested.
    pub max_l: Option<Vec<i8>>,
    /// Cells without a node whose IK solutions passed every other filter but collide (same
    /// indexing; all false without collision checking).
    pub collision_removed: Vec<bool>,
}

impl FeasibilityMap {
    /// Index of cell `(i, kk, j)`.
    pub fn cell(&self, i: usize, kk: usize, j: usize) -> usize {
        (i * self.offsets_m.len() + kk) * self.param_values_rad.len() + j
    }
}

/// Computes the feasibility map of `path` on the grid `spec` (the grid's filters apply:
/// margin-shrunk limits, singularity threshold, branches). With `with_l`, the backward pass
/// runs too and each cell gets its best `L`. Never fails for lack of nodes: the map is how
/// one sees where they are missing.
///
/// # Errors
/// Invalid grid parameters, a path the interval does not fit, or a robot the IK cannot handle.
pub fn feasibility_map(
    model: &RobotModel,
    path: &Path,
    spec: &GridSpec,
    collision: Option<&CollisionSetup>,
    with_l: bool,
    progress: &mut dyn Progress,
) -> Result<FeasibilityMap, PlanError> {
    spec.validate()?;
    let path = path.resample(spec.dt_s)?;
    let checker = match collision {
        Some(c) => Some(c.checker(model)?),
        None => None,
    };
    let ctx = grid::GridContext::new(model, &path, spec, checker)?;
    let cells = ctx.n_offsets * ctx.m;
    let mut branch_count = Vec::with_capacity(ctx.n_points * cells);
    let mut collision_removed = Vec::with_capacity(ctx.n_points * cells);
    let mut max_l = None;
    if with_l {
        let mut stats = PlanStats::default();
        let mut bw = dp::backward(
            &ctx,
            progress,
            &mut stats,
            false,
            DEFAULT_LAYER_MEMORY_BYTES,
        )?;
        let mut l_cells = Vec::with_capacity(ctx.n_points * cells);
        for i in 0..ctx.n_points {
            let record = bw.store.take(i)?;
            let layer = &record.l;
            for c in 0..cells {
                let l = &layer[c * grid::B..(c + 1) * grid::B];
                l_cells.push(l.iter().copied().max().unwrap_or(-1));
            }
        }
        max_l = Some(l_cells);
    }
    let mut layer = grid::Layer::new(&ctx);
    // The previous point's layer seeds a numeric IK (closed forms ignore it).
    let mut prev = ctx.ik.uses_seeds().then(|| grid::Layer::new(&ctx));
    progress.start("feasibility map", ctx.n_points as u64);
    for i in 0..ctx.n_points {
        match prev.as_mut() {
            Some(p) if i > 0 => {
                layer.eval_from(&ctx, i, Some(p));
            }
            _ => {
                layer.eval(&ctx, i);
            }
        }
        if let Some(p) = prev.as_mut() {
            p.raw.copy_from_slice(&layer.raw);
        }
        branch_count.extend(layer.mask.iter().map(|m| m.count_ones() as u8));
        collision_removed.extend(layer.class.iter().map(|c| *c == grid::CellClass::Collision));
        progress.advance((i + 1) as u64);
        if progress.cancelled() {
            progress.finish();
            return Err(PlanError::Cancelled);
        }
    }
    progress.finish();
    Ok(FeasibilityMap {
        times_s: ctx.points.iter().map(|p| p.t_s).collect(),
        offsets_m: ctx.offsets_m.clone(),
        param_values_rad: ctx.param_values.clone(),
        param_name: ctx.param.name,
        branch_count,
        max_l,
        collision_removed,
    })
}
