//! The robot as data: kinematic description, joint limits and tool.
//!
//! A [`RobotModel`] is built from a [`RobotSpec`], the plain serializable description that
//! robot files (TOML or JSON) hold. The built-ins are [`RobotModel::panda`] and
//! [`RobotModel::fr3`] (Franka, modified DH) and [`RobotModel::iiwa7`], [`RobotModel::iiwa14`],
//! [`RobotModel::med7`], [`RobotModel::med14`] (KUKA LBR, standard DH, `shared/ARMS.md`).

use nalgebra::{Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

pub mod chain;
pub mod geometry;

use crate::pose::Pose;
use crate::{Error, Joints, Result, DOF};
use geometry::{franka_arm_geometry, ArmGeometry, ToolCapsule, ToolGeometry};

/// One modified (Craig) Denavit-Hartenberg row: `T = RotX(alpha) TransX(a) RotZ(q + theta_offset) TransZ(d)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DhRow {
    /// Link length `a` along the previous x axis, in metres.
    pub a_m: f64,
    /// Link twist `alpha` about the previous x axis, in radians.
    pub alpha_rad: f64,
    /// Link offset `d` along the joint's z axis, in metres.
    pub d_m: f64,
    /// Constant added to the joint angle, in radians (default 0).
    #[serde(default)]
    pub theta_offset_rad: f64,
}

/// Joint limits, one entry per joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimits {
    /// Lower position limits, rad.
    pub q_min_rad: Joints,
    /// Upper position limits, rad.
    pub q_max_rad: Joints,
    /// Velocity limits (symmetric), rad/s.
    pub qd_max_rad_s: Joints,
    /// Acceleration limits (symmetric), rad/s^2.
    pub qdd_max_rad_s2: Joints,
    /// Jerk limits (symmetric), rad/s^3.
    pub qddd_max_rad_s3: Joints,
    /// Position-dependent velocity limits (libfranka's FR3 model), one per joint; `None`:
    /// the velocity limit is `qd_max_rad_s` everywhere.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qd_position_based: Option<[PositionVelocityLimit; DOF]>,
}

/// libfranka's position-dependent velocity limit of one joint (the FR3's
/// `<position_based_velocity_limits>`): near a position limit the allowed speed toward it
/// shrinks so that the joint can always brake in time,
///
/// ```text
/// upper(q) = min(qd_max, max(0, -velocity_offset + sqrt(max(0, 2 deceleration (q_upper - q)))))
/// lower(q) = max(-qd_max, min(0, velocity_offset - sqrt(max(0, 2 deceleration (q - q_lower)))))
/// ```
///
/// (`q_upper`, `q_lower` are the robot's own position limits, which may be a little wider
/// than the [`JointLimits`] a plan keeps to.) For joint 7 of the FR3:
/// `upper(q) = min(5.26, max(0, -0.35 + sqrt(34 (3.0196 - q))))`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionVelocityLimit {
    /// Lower position limit of the curve, rad.
    pub q_lower_rad: f64,
    /// Upper position limit of the curve, rad.
    pub q_upper_rad: f64,
    /// Velocity offset, rad/s.
    pub velocity_offset_rad_s: f64,
    /// Deceleration of the curve, rad/s^2.
    pub deceleration_rad_s2: f64,
}

impl PositionVelocityLimit {
    /// The largest allowed velocity at `q` (at most `qd_max`, at least 0), rad/s.
    pub fn upper_rad_s(&self, qd_max: f64, q: f64) -> f64 {
        let s = (2.0 * self.deceleration_rad_s2 * (self.q_upper_rad - q)).max(0.0);
        (s.sqrt() - self.velocity_offset_rad_s).max(0.0).min(qd_max)
    }

    /// The smallest allowed velocity at `q` (at least `-qd_max`, at most 0), rad/s.
    pub fn lower_rad_s(&self, qd_max: f64, q: f64) -> f64 {
        let s = (2.0 * self.deceleration_rad_s2 * (q - self.q_lower_rad)).max(0.0);
        (self.velocity_offset_rad_s - s.sqrt())
            .min(0.0)
            .max(-qd_max)
    }

    /// Whether velocity `v` is allowed at `q` by the curve (not by `qd_max`), without a square
    /// root: `v > 0` needs `(v + offset)^2 <= 2 deceleration (q_upper - q)`, and
    /// symmetrically for `v < 0`. False for NaN.
    #[inline]
    pub fn allows(&self, q: f64, v: f64) -> bool {
        if v > 0.0 {
            let s = v + self.velocity_offset_rad_s;
            s * s <= 2.0 * self.deceleration_rad_s2 * (self.q_upper_rad - q)
        } else if v < 0.0 {
            let s = -v + self.velocity_offset_rad_s;
            s * s <= 2.0 * self.deceleration_rad_s2 * (q - self.q_lower_rad)
        } else {
            v == 0.0
        }
    }

    /// The curve for velocities scaled by `scale` (`scale * upper(q)`): the offset scales by
    /// `scale`, the deceleration by `scale^2`.
    pub fn scaled(&self, scale: f64) -> Self {
        Self {
            velocity_offset_rad_s: self.velocity_offset_rad_s * scale,
            deceleration_rad_s2: self.deceleration_rad_s2 * scale * scale,
            ..*self
        }
    }
}

impl JointLimits {
    /// Maps a point of the unit cube `[0, 1]^7` to the position limits: `q_min + u (q_max - q_min)`.
    /// Feed it uniform random numbers to sample configurations uniformly in the limits.
    pub fn from_unit(&self, u: &Joints) -> Joints {
        std::array::from_fn(|i| self.q_min_rad[i] + u[i] * (self.q_max_rad[i] - self.q_min_rad[i]))
    }

    /// The largest allowed velocity of joint `c` at position `q`, rad/s.
    pub fn qd_upper_rad_s(&self, c: usize, q: f64) -> f64 {
        match &self.qd_position_based {
            Some(pb) => pb[c].upper_rad_s(self.qd_max_rad_s[c], q),
            None => self.qd_max_rad_s[c],
        }
    }

    /// The smallest allowed velocity of joint `c` at position `q`, rad/s.
    pub fn qd_lower_rad_s(&self, c: usize, q: f64) -> f64 {
        match &self.qd_position_based {
            Some(pb) => pb[c].lower_rad_s(self.qd_max_rad_s[c], q),
            None => -self.qd_max_rad_s[c],
        }
    }

    /// Whether every joint of `q` lies within `[q_min - tol, q_max + tol]`.
    pub fn contains(&self, q: &Joints, tol_rad: f64) -> bool {
        (0..DOF).all(|i| q[i] >= self.q_min_rad[i] - tol_rad && q[i] <= self.q_max_rad[i] + tol_rad)
    }
}

/// A fixed transform from the flange to a tool frame, as stored in robot files.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolSpec {
    /// Tool origin in flange coordinates, metres.
    pub translation_m: [f64; 3],
    /// Tool orientation in flange coordinates, unit quaternion `[w, x, y, z]`.
    pub rotation_wxyz: [f64; 4],
}

impl ToolSpec {
    /// The transform as a pose (the quaternion normalized).
    pub fn to_pose(&self) -> Pose {
        let [w, x, y, z] = self.rotation_wxyz;
        let q = UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z));
        Pose::from_parts(
            Translation3::from(Vector3::from(self.translation_m)),
            q.to_rotation_matrix(),
        )
    }

    /// The transform of `pose` (its rotation as a unit quaternion `[w, x, y, z]`).
    pub fn from_pose(pose: &Pose) -> Self {
        let q = UnitQuaternion::from_rotation_matrix(&pose.rotation);
        Self {
            translation_m: pose.translation.vector.into(),
            rotation_wxyz: [q.w, q.i, q.j, q.k],
        }
    }
}

/// Which Denavit-Hartenberg convention the rows of a [`RobotSpec`] use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DhConvention {
    /// Modified (Craig): `T_i = RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(q_i) TransZ(d_i)`, row `i`
    /// holding `(a_{i-1}, alpha_{i-1}, d_i)` (the Franka documentation's table).
    #[default]
    Modified,
    /// Standard: `A_i = RotZ(q_i) TransZ(d_i) TransX(a_i) RotX(alpha_i)` (the KUKA tables of
    /// `shared/ARMS.md`). Converted exactly into modified rows when the model is built (row 7
    /// must have `a = 0` and `alpha = 0`: the flange then lies along z7, use `flange_d_m` and
    /// `tool` beyond it).
    Standard,
}

impl DhConvention {
    fn is_modified(&self) -> bool {
        *self == Self::Modified
    }
}

/// The serializable description of a robot (the schema of robot files).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// Name, e.g. `"panda"`; plan files record it so that a plan is not run on another robot.
    pub name: String,
    /// The convention of `dh` (default `modified`).
    #[serde(default, skip_serializing_if = "DhConvention::is_modified")]
    pub dh_convention: DhConvention,
    /// Seven DH rows, base to joint 7 (modified DH unless `dh_convention = "standard"`).
    pub dh: [DhRow; DOF],
    /// Where DH frame 0 lies in the robot's base frame (absent: they are one frame). An
    /// imported URDF needs it when its first joint's axis does not fit modified DH row 1 (an
    /// axis that is not perpendicular to the base's x axis or does not meet it). Paths, scenes
    /// and the capsules of link 0 are in the base frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<ToolSpec>,
    /// Where the joint acceleration and jerk limits come from, for robots whose maker
    /// publishes none (shown by `flexpath robot`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub limits_source: Option<String>,
    /// Distance from DH frame 7 to the flange along z7, metres (0.107 for the Franka arms).
    pub flange_d_m: f64,
    /// Joint limits.
    pub limits: JointLimits,
    /// Optional tool: paths are then given for the tool frame instead of the flange.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool: Option<ToolSpec>,
    /// The arm's collision capsules (built in for the Franka arms; none: no collision checks).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geometry: Option<ArmGeometry>,
    /// The tool's collision geometry: a built-in tool (`builtin = "franka_hand"`) and/or
    /// capsules in the flange frame, one part of which may be the contact part (a probe tip).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool_geometry: Option<ToolGeometry>,
    /// The IK solver (absent: the closed form that fits, see [`crate::ik::ArmIk::new`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ik: Option<IkSpec>,
}

/// A robot file's choice of IK solver (`[ik]` in TOML).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IkSpec {
    /// Lock this joint (1..7) as the redundancy parameter and solve the other six by
    /// subproblems ([`crate::ik::LockedIk`]), or numerically where no closed form fits.
    pub locked_joint: usize,
    /// Solve the other six numerically ([`crate::ik::NumericIk`]) even where a closed form
    /// fits (for cross-checks; the closed forms are exact and faster).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub numeric: bool,
}

/// Precomputed constants of one DH row (the trigonometry of `alpha` done once).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Link {
    pub(crate) a_m: f64,
    pub(crate) d_m: f64,
    pub(crate) cos_alpha: f64,
    pub(crate) sin_alpha: f64,
    pub(crate) theta_offset_rad: f64,
}

/// A validated robot description, ready for kinematics.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    spec: RobotSpec,
    /// `spec.dh` in modified DH (a copy for modified specs, the exact conversion otherwise).
    dh_modified: [DhRow; DOF],
    pub(crate) links: [Link; DOF],
    flange_from_tool: Option<Pose>,
    base_from_dh0: Option<Pose>,
    tool_capsules: Vec<ToolCapsule>,
}

/// Franka Emika Panda geometry (modified DH, DESIGN.md section 1; Franka's documentation).
const FRANKA_DH: [DhRow; DOF] = {
    const H: f64 = std::f64::consts::FRAC_PI_2;
    const fn row(a_m: f64, alpha_rad: f64, d_m: f64) -> DhRow {
        DhRow {
            a_m,
            alpha_rad,
            d_m,
            theta_offset_rad: 0.0,
        }
    }
    [
        row(0.0, 0.0, 0.333),
        row(0.0, -H, 0.0),
        row(0.0, H, 0.316),
        row(0.0825, H, 0.0),
        row(-0.0825, -H, 0.384),
        row(0.0, H, 0.0),
        row(0.088, H, 0.0),
    ]
};

/// The FR3's position-dependent velocity limits: `(lower, upper, velocity_offset,
/// deceleration)` per joint from the `<limit>` and `<position_based_velocity_limits>` of the FR3
/// URDF (libfranka's test model; libfranka's `computeUpperLimitsJointVelocity` hardcodes the
/// same curves, e.g. `34 = 2 * 17` for joint 7).
const FR3_POSITION_VELOCITY_LIMITS: [PositionVelocityLimit; DOF] = {
    const fn pv(q_lower_rad: f64, q_upper_rad: f64, off: f64, dec: f64) -> PositionVelocityLimit {
        PositionVelocityLimit {
            q_lower_rad,
            q_upper_rad,
            velocity_offset_rad_s: off,
            deceleration_rad_s2: dec,
        }
    }
    [
        pv(-2.7501, 2.7501, 0.30, 6.0),
        pv(-1.7918, 1.7918, 0.20, 2.585),
        pv(-2.9065, 2.9065, 0.20, 3.5),
        pv(-3.0481, -0.1458, 0.30, 4.0),
        pv(-2.8101, 2.8101, 0.35, 17.0),
        pv(0.54092, 4.5205, 0.35, 5.5),
        pv(-3.0196, 3.0196, 0.35, 17.0),
    ]
};

/// Joint velocity limits of the iiwa 7 / Med 7, deg/s (lbr_fri_ros2_stack `joint_limits.yaml`).
const KUKA_7_VELOCITY_DEG_S: [f64; DOF] = [98.0, 98.0, 100.0, 130.0, 140.0, 180.0, 180.0];
/// Joint velocity limits of the iiwa 14 / Med 14, deg/s (the same source; Drake quotes them
/// from KUKA's brochure).
const KUKA_14_VELOCITY_DEG_S: [f64; DOF] = [85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0];
/// Position limits of all four KUKA arms, deg.
const KUKA_POSITION_DEG: [f64; DOF] = [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0];
/// Joint accelerations of Drake's iiwa model, rad/s^2 (averages measured on a robot, Chalmers
/// MSc thesis 2019; approximate for the 14). KUKA publishes none.
const KUKA_ACCELERATION_RAD_S2: [f64; DOF] = [8.57, 8.57, 8.74, 11.36, 12.23, 15.72, 15.72];
/// The jerk limit as a multiple of the acceleration limit: full acceleration in 2 ms, the
/// ratio of Franka's published limits (KUKA publishes none; its controller interpolates).
const KUKA_JERK_PER_ACCELERATION_S: f64 = 500.0;
const KUKA_LIMITS_SOURCE: &str = "positions and velocities: KUKA data sheet values as \
    lbr_fri_ros2_stack joint_limits.yaml quotes them; accelerations: Drake's iiwa model \
    (measured averages, Chalmers MSc thesis 2019; approximate for the 14); jerk: chosen by \
    flexpath as 500 x the acceleration (full acceleration in 2 ms, Franka's ratio), KUKA \
    publishes none";

/// Where the xArm7's limits come from.
pub const XARM7_LIMITS_SOURCE: &str = "positions: xarm7.urdf (xarm_ros2, as example-robot-data \
    6.0.0 ships it), joints 1, 3, 5, 7 narrowed from +-2 pi to +-pi (the IK returns one \
    representative of each angle); velocities: the URDF's 3.14 rad/s; accelerations: \
    xarm_moveit_config's joint_limits.yaml (20 rad/s^2); jerk: chosen by flexpath as 500 x \
    the acceleration (full acceleration in 2 ms, Franka's ratio), UFACTORY publishes none";

/// Where the Gen3's limits come from.
pub const GEN3_LIMITS_SOURCE: &str = "positions and velocities: Kinova's gen3_macro.xacro \
    (ros2_kortex @1fdbef3, 7 DoF; continuous joints 1, 3, 5, 7 taken as +-pi, the IK returns \
    one representative of each angle); accelerations: chosen by flexpath as 10 rad/s^2 for \
    every joint, the wrist value of ros2_kortex's MoveIt joint_limits.yaml (which gives 1 \
    rad/s^2 for joints 1-4, too little to brake within the joint ranges at full speed; Kinova \
    publishes none that flexpath found: replace them with your arm's); jerk: chosen by \
    flexpath as 500 x the acceleration (full acceleration in 2 ms, Franka's ratio)";

/// A KUKA LBR arm in standard DH from `[d_bs, d_se, d_ew, d_wf]` (ARMS.md section 1).
fn kuka_spec(name: &str, d: [f64; 4], velocity_deg_s: [f64; DOF]) -> RobotSpec {
    const H: f64 = std::f64::consts::FRAC_PI_2;
    let row = |alpha_rad: f64, d_m: f64| DhRow {
        a_m: 0.0,
        alpha_rad,
        d_m,
        theta_offset_rad: 0.0,
    };
    let [d_bs, d_se, d_ew, d_wf] = d;
    RobotSpec {
        name: name.into(),
        dh_convention: DhConvention::Standard,
        base: None,
        dh: [
            row(-H, d_bs),
            row(H, 0.0),
            row(H, d_se),
            row(-H, 0.0),
            row(-H, d_ew),
            row(H, 0.0),
            row(0.0, d_wf),
        ],
        flange_d_m: 0.0,
        limits: JointLimits {
            q_min_rad: KUKA_POSITION_DEG.map(|v| -v.to_radians()),
            q_max_rad: KUKA_POSITION_DEG.map(f64::to_radians),
            qd_max_rad_s: velocity_deg_s.map(f64::to_radians),
            qdd_max_rad_s2: KUKA_ACCELERATION_RAD_S2,
            qddd_max_rad_s3: KUKA_ACCELERATION_RAD_S2.map(|a| a * KUKA_JERK_PER_ACCELERATION_S),
            qd_position_based: None,
        },
        tool: None,
        geometry: geometry::kuka_arm_geometry(name),
        tool_geometry: None,
        ik: None,
        limits_source: Some(KUKA_LIMITS_SOURCE.into()),
    }
}

/// The rows of `spec` in modified DH. Standard rows regroup exactly:
/// `A_1 A_2 ... A_7 = [Rz(q1) Tz(d1)] [Rx(alpha1) Tx(a1) Rz(q2) Tz(d2)] ... [Tx(a7) Rx(alpha7)]`
/// (`Tx` and `Rx` commute), so modified row `i` is `(a_{i-1}, alpha_{i-1}, d_i)` and the last
/// factor must be the identity.
fn to_modified(spec: &RobotSpec) -> Result<[DhRow; DOF]> {
    match spec.dh_convention {
        DhConvention::Modified => Ok(spec.dh),
        DhConvention::Standard => {
            let last = &spec.dh[DOF - 1];
            if last.a_m != 0.0 || last.alpha_rad != 0.0 {
                return Err(invalid(
                    "dh[6]",
                    "with dh_convention = \"standard\" the last row needs a_m = 0 and \
                     alpha_rad = 0 (put what lies beyond frame 7 into flange_d_m or tool)",
                ));
            }
            Ok(std::array::from_fn(|i| {
                let (a_m, alpha_rad) = if i == 0 {
                    (0.0, 0.0)
                } else {
                    (spec.dh[i - 1].a_m, spec.dh[i - 1].alpha_rad)
                };
                DhRow {
                    a_m,
                    alpha_rad,
                    d_m: spec.dh[i].d_m,
                    theta_offset_rad: spec.dh[i].theta_offset_rad,
                }
            }))
        }
    }
}

impl RobotModel {
    /// Validates a description and builds the model.
    ///
    /// # Errors
    /// [`Error::InvalidModel`] naming the first bad field.
    pub fn new(spec: RobotSpec) -> Result<Self> {
        validate(&spec)?;
        let dh_modified = to_modified(&spec)?;
        let links = dh_modified.map(|r| Link {
            a_m: r.a_m,
            d_m: r.d_m,
            cos_alpha: r.alpha_rad.cos(),
            sin_alpha: r.alpha_rad.sin(),
            theta_offset_rad: r.theta_offset_rad,
        });
        let flange_from_tool = spec.tool.as_ref().map(ToolSpec::to_pose);
        let base_from_dh0 = spec.base.as_ref().map(ToolSpec::to_pose);
        let mut tool_capsules = Vec::new();
        if let Some(t) = &spec.tool_geometry {
            if let Some(b) = &t.builtin {
                tool_capsules.extend(geometry::builtin_tool(b).unwrap_or_default());
            }
            tool_capsules.extend(t.capsules.iter().cloned());
        }
        Ok(Self {
            spec,
            dh_modified,
            links,
            flange_from_tool,
            base_from_dh0,
            tool_capsules,
        })
    }

    /// The tool's capsules in the flange frame (a built-in tool's included).
    pub fn tool_capsules(&self) -> &[ToolCapsule] {
        &self.tool_capsules
    }

    /// This robot with `tool_geometry` replaced.
    ///
    /// # Errors
    /// [`Error::InvalidModel`] for bad geometry.
    pub fn with_tool_geometry(&self, tool_geometry: Option<ToolGeometry>) -> Result<Self> {
        let mut spec = self.spec.clone();
        spec.tool_geometry = tool_geometry;
        Self::new(spec)
    }

    /// This robot carrying a built-in tool (see [`geometry::BUILTIN_TOOLS`]).
    ///
    /// # Panics
    /// For an unknown name (a programming error; files go through [`RobotModel::with_tool_geometry`]).
    pub fn with_tool_geometry_builtin(&self, name: &str) -> Self {
        match self.with_tool_geometry(Some(ToolGeometry {
            builtin: Some(name.into()),
            capsules: Vec::new(),
        })) {
            Ok(m) => m,
            Err(e) => panic!("built-in tool `{name}`: {e}"),
        }
    }

    /// The Franka Emika Panda (FER), limits of DESIGN.md section 1.
    pub fn panda() -> Self {
        Self::builtin(RobotSpec {
            name: "panda".into(),
            dh: FRANKA_DH,
            base: None,
            flange_d_m: 0.107,
            limits: JointLimits {
                q_min_rad: [
                    -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
                ],
                q_max_rad: [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
                qd_max_rad_s: [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100],
                qdd_max_rad_s2: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0],
                qddd_max_rad_s3: [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0],
                qd_position_based: None,
            },
            tool: None,
            geometry: Some(franka_arm_geometry()),
            tool_geometry: None,
            ik: None,
            dh_convention: DhConvention::Modified,
            limits_source: None,
        })
    }

    /// The Franka Research 3: Panda geometry, FR3 limits: positions from Franka's FR3
    /// datasheet, velocity, acceleration and jerk as libfranka checks them for the FR3
    /// (`kMaxJointAcceleration`, `kMaxJointJerk`), and the position-dependent velocity limits
    /// of every joint with the constants of the FR3 URDF that libfranka reads
    /// (`<position_based_velocity_limits>`; see [`PositionVelocityLimit`]).
    pub fn fr3() -> Self {
        Self::builtin(RobotSpec {
            name: "fr3".into(),
            dh: FRANKA_DH,
            base: None,
            flange_d_m: 0.107,
            limits: JointLimits {
                q_min_rad: [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159],
                q_max_rad: [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159],
                qd_max_rad_s: [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26],
                qdd_max_rad_s2: [10.0; DOF],
                qddd_max_rad_s3: [5000.0; DOF],
                qd_position_based: Some(FR3_POSITION_VELOCITY_LIMITS),
            },
            tool: None,
            geometry: Some(franka_arm_geometry()),
            tool_geometry: None,
            ik: None,
            dh_convention: DhConvention::Modified,
            limits_source: None,
        })
    }

    /// KUKA LBR iiwa 7 R800 (`shared/ARMS.md`: standard DH, limits of KUKA's data sheet as
    /// lbr_fri_ros2_stack quotes them; accelerations Drake's measured averages, jerk chosen).
    pub fn iiwa7() -> Self {
        Self::builtin(kuka_spec(
            "iiwa7",
            [0.340, 0.400, 0.400, 0.126],
            KUKA_7_VELOCITY_DEG_S,
        ))
    }

    /// KUKA LBR iiwa 14 R820 (see [`RobotModel::iiwa7`] for the sources).
    pub fn iiwa14() -> Self {
        Self::builtin(kuka_spec(
            "iiwa14",
            [0.360, 0.420, 0.400, 0.126],
            KUKA_14_VELOCITY_DEG_S,
        ))
    }

    /// KUKA LBR Med 7 R800: the iiwa 7's kinematics and limits.
    pub fn med7() -> Self {
        Self::builtin(kuka_spec(
            "med7",
            [0.340, 0.400, 0.400, 0.126],
            KUKA_7_VELOCITY_DEG_S,
        ))
    }

    /// KUKA LBR Med 14 R820: the iiwa 14's limits, `d_bs` 0.5 mm lower (0.3595 m, from
    /// lbr_fri_ros2_stack only).
    pub fn med14() -> Self {
        Self::builtin(kuka_spec(
            "med14",
            [0.3595, 0.420, 0.400, 0.126],
            KUKA_14_VELOCITY_DEG_S,
        ))
    }

    /// UFACTORY xArm7: the kinematics of its URDF (`xarm7.urdf` of xarm_ros2 as
    /// example-robot-data 6.0.0 ships it, with `pi / 2` where the file rounds it to 1.5708),
    /// in modified DH; limits as [`XARM7_LIMITS_SOURCE`] says; capsules fitted to its meshes
    /// ([`geometry::xarm7_arm_geometry`]). Its IK is the locked-joint solver with q7 locked
    /// (a spherical shoulder, axes 5 and 6 meeting).
    // The URDF's velocity limit is 3.14 rad/s, a number of its own, not pi.
    #[allow(clippy::approx_constant)]
    pub fn xarm7() -> Self {
        const H: f64 = std::f64::consts::FRAC_PI_2;
        let row = |a_m: f64, alpha_rad: f64, d_m: f64| DhRow {
            a_m,
            alpha_rad,
            d_m,
            theta_offset_rad: 0.0,
        };
        let pi = std::f64::consts::PI;
        Self::builtin(RobotSpec {
            name: "xarm7".into(),
            base: None,
            dh: [
                row(0.0, 0.0, 0.267),
                row(0.0, -H, 0.0),
                row(0.0, H, 0.293),
                row(0.0525, H, 0.0),
                row(0.0775, H, 0.3425),
                row(0.0, H, 0.0),
                row(0.076, -H, 0.097),
            ],
            flange_d_m: 0.0,
            limits: JointLimits {
                q_min_rad: [-pi, -2.059, -pi, -0.19198, -pi, -1.69297, -pi],
                q_max_rad: [pi, 2.0944, pi, 3.927, pi, pi, pi],
                qd_max_rad_s: [3.14; DOF],
                qdd_max_rad_s2: [20.0; DOF],
                qddd_max_rad_s3: [20.0 * KUKA_JERK_PER_ACCELERATION_S; DOF],
                qd_position_based: None,
            },
            tool: None,
            geometry: Some(geometry::xarm7_arm_geometry()),
            tool_geometry: None,
            ik: Some(IkSpec {
                locked_joint: 7,
                numeric: false,
            }),
            dh_convention: DhConvention::Modified,
            limits_source: Some(XARM7_LIMITS_SOURCE.into()),
        })
    }

    /// Kinova Gen3 7-DoF (no vision module offsets) from the classic DH table of Kinova's
    /// user guide (as `KinovaGen3_DH.m` of mattking-smith/Denavit-Hartenberg-Kinematics
    /// transcribes it): the base flipped (`alpha = pi`), `d = -0.2848, -0.0118, -0.4208,
    /// -0.0128, -0.3143, 0, -0.1674` m, joint offsets `pi` on joints 2 to 7, an exactly
    /// spherical wrist. The flange is DH frame 7; the tool frame is Kinova's end-effector
    /// frame, turned by pi about x (a probe's own transform composes onto it in a robot file).
    /// Limits: see [`GEN3_LIMITS_SOURCE`]. Collision capsules fitted to Kinova's meshes
    /// ([`geometry::gen3_arm_geometry`]). Its IK is the locked-joint solver with q3 locked (axes 1 and 2 meet, a spherical
    /// wrist), the parameter nearest the KUKA arms' elbow joint.
    pub fn gen3() -> Self {
        const H: f64 = std::f64::consts::FRAC_PI_2;
        let pi = std::f64::consts::PI;
        let row = |alpha_rad: f64, d_m: f64, theta_offset_rad: f64| DhRow {
            a_m: 0.0,
            alpha_rad,
            d_m,
            theta_offset_rad,
        };
        Self::builtin(RobotSpec {
            name: "gen3".into(),
            base: None,
            dh: [
                row(pi, -(0.1564 + 0.1284), 0.0),
                row(H, -(0.0054 + 0.0064), pi),
                row(H, -(0.2104 + 0.2104), pi),
                row(H, -(0.0064 + 0.0064), pi),
                row(H, -(0.2084 + 0.1059), pi),
                row(H, 0.0, pi),
                row(H, -(0.1059 + 0.0615), pi),
            ],
            flange_d_m: 0.0,
            limits: JointLimits {
                q_min_rad: [-pi, -2.24, -pi, -2.57, -pi, -2.09, -pi],
                q_max_rad: [pi, 2.24, pi, 2.57, pi, 2.09, pi],
                qd_max_rad_s: [1.3963, 1.3963, 1.3963, 1.3963, 1.2218, 1.2218, 1.2218],
                qdd_max_rad_s2: [10.0; DOF],
                qddd_max_rad_s3: [10.0 * KUKA_JERK_PER_ACCELERATION_S; DOF],
                qd_position_based: None,
            },
            // RotX(pi): the quaternion [w, x, y, z] = [0, 1, 0, 0].
            tool: Some(ToolSpec {
                translation_m: [0.0; 3],
                rotation_wxyz: [0.0, 1.0, 0.0, 0.0],
            }),
            geometry: Some(geometry::gen3_arm_geometry()),
            tool_geometry: None,
            ik: Some(IkSpec {
                locked_joint: 3,
                numeric: false,
            }),
            dh_convention: DhConvention::Modified,
            limits_source: Some(GEN3_LIMITS_SOURCE.into()),
        })
    }

    /// The names [`RobotModel::builtin_by_name`] knows.
    pub const BUILTIN_NAMES: [&'static str; 8] = [
        "panda", "fr3", "iiwa7", "iiwa14", "med7", "med14", "xarm7", "gen3",
    ];

    /// A built-in model by name (`"panda"` (or `"fer"`), `"fr3"`, `"iiwa7"`, `"iiwa14"`,
    /// `"med7"`, `"med14"`, `"xarm7"`, `"gen3"`).
    pub fn builtin_by_name(name: &str) -> Option<Self> {
        match name {
            "panda" | "fer" => Some(Self::panda()),
            "fr3" => Some(Self::fr3()),
            "iiwa7" => Some(Self::iiwa7()),
            "iiwa14" => Some(Self::iiwa14()),
            "med7" => Some(Self::med7()),
            "med14" => Some(Self::med14()),
            "xarm7" => Some(Self::xarm7()),
            "gen3" => Some(Self::gen3()),
            _ => None,
        }
    }

    /// A built-in model by name, or else the robot file of that path (`.toml`, or JSON by the
    /// `.json` extension): what `--robot NAME|FILE` and the Python package's `Robot(...)` take.
    ///
    /// # Errors
    /// [`Error::UnknownRobot`] (neither a name nor an existing file),
    /// [`Error::ReadRobotFile`], or [`Error::RobotFile`] wrapping the parse or validation error.
    pub fn load(name_or_file: &str) -> Result<Self> {
        if let Some(m) = Self::builtin_by_name(name_or_file) {
            return Ok(m);
        }
        let path = std::path::Path::new(name_or_file);
        if !path.exists() {
            return Err(Error::UnknownRobot {
                name: name_or_file.into(),
                builtin: Self::BUILTIN_NAMES.join(", "),
            });
        }
        let text = std::fs::read_to_string(path).map_err(|e| Error::ReadRobotFile {
            file: path.display().to_string(),
            message: e.to_string(),
        })?;
        let is_json = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"));
        let model = if is_json {
            Self::from_json_str(&text)
        } else {
            Self::from_toml_str(&text)
        };
        model.map_err(|e| Error::RobotFile {
            file: path.display().to_string(),
            reason: Box::new(e),
        })
    }

    fn builtin(spec: RobotSpec) -> Self {
        match Self::new(spec) {
            Ok(m) => m,
            // The built-in constants are validated by the test suite.
            Err(e) => unreachable!("built-in robot model is invalid: {e}"),
        }
    }

    /// Parses and validates a robot file in TOML.
    ///
    /// # Errors
    /// [`Error::ModelParse`] (with line and field) or [`Error::InvalidModel`].
    pub fn from_toml_str(text: &str) -> Result<Self> {
        let spec: RobotSpec = toml::from_str(text).map_err(|e| Error::ModelParse {
            format: "TOML",
            message: e.to_string(),
        })?;
        Self::new(spec)
    }

    /// Parses and validates a robot file in JSON.
    ///
    /// # Errors
    /// [`Error::ModelParse`] (with line and column) or [`Error::InvalidModel`].
    pub fn from_json_str(text: &str) -> Result<Self> {
        let spec: RobotSpec = serde_json::from_str(text).map_err(|e| Error::ModelParse {
            format: "JSON",
            message: e.to_string(),
        })?;
        Self::new(spec)
    }

    /// The DH rows in the modified convention (the frames [`crate::kinematics::fk_frames`]
    /// returns, which the collision capsules are attached to).
    pub fn dh_modified(&self) -> &[DhRow; DOF] {
        &self.dh_modified
    }

    /// The description this model was built from.
    pub fn spec(&self) -> &RobotSpec {
        &self.spec
    }

    /// The robot's name.
    pub fn name(&self) -> &str {
        &self.spec.name
    }

    /// The joint limits.
    pub fn limits(&self) -> &JointLimits {
        &self.spec.limits
    }

    /// Distance from DH frame 7 to the flange, metres.
    pub fn flange_d_m(&self) -> f64 {
        self.spec.flange_d_m
    }

    /// The tool transform, if one is configured.
    pub fn flange_from_tool(&self) -> Option<&Pose> {
        self.flange_from_tool.as_ref()
    }

    /// Where DH frame 0 lies in the base frame, if not at the base (see [`RobotSpec::base`]).
    pub fn base_from_dh0(&self) -> Option<&Pose> {
        self.base_from_dh0.as_ref()
    }

    /// A copy of this model with another tool (or none).
    pub fn with_tool(&self, tool: Option<ToolSpec>) -> Result<Self> {
        let mut spec = self.spec.clone();
        spec.tool = tool;
        Self::new(spec)
    }
}

/// Writes a robot description as TOML (the format [`RobotModel::from_toml_str`] reads).
///
/// # Errors
/// [`Error::ModelParse`] if serialization fails (it does not for valid specs).
pub fn spec_to_toml(spec: &RobotSpec) -> Result<String> {
    toml::to_string(spec).map_err(|e| Error::ModelParse {
        format: "TOML",
        message: e.to_string(),
    })
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Error {
    Error::InvalidModel {
        field: field.into(),
        reason: reason.into(),
    }
}

fn validate(spec: &RobotSpec) -> Result<()> {
    if spec.name.trim().is_empty() {
        return Err(invalid("name", "must not be empty"));
    }
    if let Some(ik) = &spec.ik {
        if !(1..=DOF).contains(&ik.locked_joint) {
            return Err(invalid(
                "ik.locked_joint",
                format!("{} is not a joint (1 to 7)", ik.locked_joint),
            ));
        }
    }
    for (i, row) in spec.dh.iter().enumerate() {
        for (name, v) in [
            ("a_m", row.a_m),
            ("alpha_rad", row.alpha_rad),
            ("d_m", row.d_m),
            ("theta_offset_rad", row.theta_offset_rad),
        ] {
            if !v.is_finite() {
                return Err(invalid(format!("dh[{i}].{name}"), "must be finite"));
            }
        }
    }
    if !spec.flange_d_m.is_finite() {
        return Err(invalid("flange_d_m", "must be finite"));
    }
    let l = &spec.limits;
    for i in 0..DOF {
        let (lo, hi) = (l.q_min_rad[i], l.q_max_rad[i]);
        if !lo.is_finite() {
            return Err(invalid(format!("limits.q_min_rad[{i}]"), "must be finite"));
        }
        if !hi.is_finite() {
            return Err(invalid(format!("limits.q_max_rad[{i}]"), "must be finite"));
        }
        if lo >= hi {
            return Err(invalid(
                format!("limits.q_min_rad[{i}]"),
                format!("{lo} must be below limits.q_max_rad[{i}] = {hi}"),
            ));
        }
        for (name, v) in [
            ("qd_max_rad_s", l.qd_max_rad_s[i]),
            ("qdd_max_rad_s2", l.qdd_max_rad_s2[i]),
            ("qddd_max_rad_s3", l.qddd_max_rad_s3[i]),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(
                    format!("limits.{name}[{i}]"),
                    format!("{v} must be finite and positive"),
                ));
            }
        }
    }
    if let Some(pb) = &l.qd_position_based {
        for (i, p) in pb.iter().enumerate() {
            let field = |name: &str| format!("limits.qd_position_based[{i}].{name}");
            if !(p.q_lower_rad.is_finite()
                && p.q_upper_rad.is_finite()
                && p.q_lower_rad < p.q_upper_rad)
            {
                return Err(invalid(
                    field("q_lower_rad"),
                    format!(
                        "{} must be finite and below q_upper_rad = {}",
                        p.q_lower_rad, p.q_upper_rad
                    ),
                ));
            }
            if !(p.velocity_offset_rad_s.is_finite() && p.velocity_offset_rad_s >= 0.0) {
                return Err(invalid(
                    field("velocity_offset_rad_s"),
                    format!(
                        "{} must be finite and not negative",
                        p.velocity_offset_rad_s
                    ),
                ));
            }
            if !(p.deceleration_rad_s2.is_finite() && p.deceleration_rad_s2 > 0.0) {
                return Err(invalid(
                    field("deceleration_rad_s2"),
                    format!("{} must be finite and positive", p.deceleration_rad_s2),
                ));
            }
        }
    }
    geometry::validate(spec.geometry.as_ref(), spec.tool_geometry.as_ref())
        .map_err(|(f, r)| invalid(f, r))?;
    for (field, t) in [("tool", &spec.tool), ("base", &spec.base)] {
        let Some(t) = t else { continue };
        if !t.translation_m.iter().all(|v| v.is_finite()) {
            return Err(invalid(format!("{field}.translation_m"), "must be finite"));
        }
        let n = t.rotation_wxyz.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !n.is_finite() || (n - 1.0).abs() > 1e-6 {
            return Err(invalid(
                format!("{field}.rotation_wxyz"),
                format!("must be a unit quaternion [w, x, y, z] (norm {n}, allowed 1 +- 1e-6)"),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_are_valid_and_round_trip_through_files() {
        for name in RobotModel::BUILTIN_NAMES {
            let m = RobotModel::builtin_by_name(name).unwrap();
            let toml_text = toml::to_string(m.spec()).unwrap();
            assert_eq!(RobotModel::from_toml_str(&toml_text).unwrap(), m);
            let json_text = serde_json::to_string(m.spec()).unwrap();
            assert_eq!(RobotModel::from_json_str(&json_text).unwrap(), m);
        }
    }

    #[test]
    fn validation_names_the_field() {
        let mut spec = RobotModel::panda().spec().clone();
        spec.limits.q_min_rad[3] = 0.0;
        let e = RobotModel::new(spec).unwrap_err();
        assert!(e.to_string().contains("limits.q_min_rad[3]"), "{e}");

        let mut spec = RobotModel::panda().spec().clone();
        spec.limits.qd_max_rad_s[6] = -1.0;
        let e = RobotModel::new(spec).unwrap_err();
        assert!(e.to_string().contains("limits.qd_max_rad_s[6]"), "{e}");

        let mut spec = RobotModel::panda().spec().clone();
        spec.dh[4].d_m = f64::NAN;
        let e = RobotModel::new(spec).unwrap_err();
        assert!(e.to_string().contains("dh[4].d_m"), "{e}");

        let mut spec = RobotModel::panda().spec().clone();
        spec.tool = Some(ToolSpec {
            translation_m: [0.0, 0.0, 0.1],
            rotation_wxyz: [1.0, 0.1, 0.0, 0.0],
        });
        let e = RobotModel::new(spec).unwrap_err();
        assert!(e.to_string().contains("tool.rotation_wxyz"), "{e}");

        let mut spec = RobotModel::fr3().spec().clone();
        spec.limits.qd_position_based.as_mut().unwrap()[4].deceleration_rad_s2 = 0.0;
        let e = RobotModel::new(spec).unwrap_err();
        assert!(
            e.to_string()
                .contains("qd_position_based[4].deceleration_rad_s2"),
            "{e}"
        );
    }

    #[test]
    fn position_based_velocity_limits_follow_libfranka() {
        let l = *RobotModel::fr3().limits();
        // Joint 7 as libfranka writes it: min(5.26, max(0, -0.35 + sqrt(34 (3.0196 - q)))).
        for q in [-3.0f64, -1.0, 0.0, 2.0, 2.9, 3.0, 3.0159] {
            let want = (-0.35 + (34.0 * (3.0196 - q)).sqrt()).clamp(0.0, 5.26);
            assert!((l.qd_upper_rad_s(6, q) - want).abs() < 1e-12, "{q}");
            let want_lo = (0.35 - (34.0 * (3.0196 + q)).sqrt()).clamp(-5.26, 0.0);
            assert!((l.qd_lower_rad_s(6, -q) - (-want)).abs() < 1e-12, "{q}");
            assert!((l.qd_lower_rad_s(6, q) - want_lo).abs() < 1e-12, "{q}");
        }
        // `allows` agrees with the curves everywhere, for every joint.
        let pb = l.qd_position_based.unwrap();
        for c in 0..DOF {
            for i in 0..=200 {
                let q =
                    pb[c].q_lower_rad + (pb[c].q_upper_rad - pb[c].q_lower_rad) * i as f64 / 200.0;
                let (hi, lo) = (pb[c].upper_rad_s(1e9, q), pb[c].lower_rad_s(1e9, q));
                for v in [
                    hi * 0.999,
                    hi * 1.001 + 1e-9,
                    lo * 0.999,
                    lo * 1.001 - 1e-9,
                    0.0,
                ] {
                    assert_eq!(
                        pb[c].allows(q, v),
                        v <= hi && v >= lo,
                        "joint {c} q {q} v {v}"
                    );
                }
            }
        }
        // Scaling the curve scales the velocity.
        let s = pb[0].scaled(0.5);
        assert!((s.upper_rad_s(9.0, 1.0) - 0.5 * pb[0].upper_rad_s(9.0, 1.0)).abs() < 1e-12);
        // The Panda has none: the constant limit everywhere.
        let p = *RobotModel::panda().limits();
        assert_eq!(p.qd_upper_rad_s(6, 2.89), p.qd_max_rad_s[6]);
    }

    #[test]
    fn parse_errors_name_the_field() {
        let text = toml::to_string(RobotModel::panda().spec())
            .unwrap()
            .replace("flange_d_m", "flange_dd_m");
        let e = RobotModel::from_toml_str(&text).unwrap_err();
        assert!(e.to_string().contains("flange_dd_m"), "{e}");
        let e = RobotModel::from_json_str("{\"name\": \"x\"}").unwrap_err();
        assert!(e.to_string().contains("missing field"), "{e}");
    }
}
