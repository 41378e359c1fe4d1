//! The JSON-lines protocol of `flexpath fk` and `flexpath ik`: request and response schemas
//! and their handlers (a library module, so that the fuzz targets and the corpus replay call
//! exactly what the binary calls).

use flexpath_core::ik::{ArmIk, IkSolution, RedundantIk};
use flexpath_core::kinematics::{
    fk_frames, fk_tool, jacobian, manipulability, sigma_min_j6, SingularityFactors,
};
use flexpath_core::pose::{pose_from_row_major, pose_to_row_major};
use flexpath_core::{Joints, RobotModel};
use serde::{Deserialize, Serialize};

/// `{"q":[7 numbers], "frames": false}`
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FkRequest {
    /// Joint angles, rad.
    pub q: Joints,
    /// Also return the DH frames' poses.
    #[serde(default)]
    pub frames: bool,
}

#[derive(Debug, Serialize)]
/// Singularity factors: shoulder `|sin q2|`, wrist, elbow.
pub struct Factors {
    shoulder: f64,
    wrist: f64,
    elbow: f64,
}

impl From<SingularityFactors> for Factors {
    fn from(f: SingularityFactors) -> Self {
        Self {
            shoulder: f.shoulder,
            wrist: f.wrist,
            elbow: f.elbow,
        }
    }
}

#[derive(Debug, Serialize)]
/// The answer to an [`FkRequest`].
pub struct FkResponse {
    /// Flange pose, row-major 4x4.
    pose: [f64; 16],
    /// Tool pose, row-major 4x4, when the robot has a tool.
    #[serde(skip_serializing_if = "Option::is_none")]
    tool_pose: Option<[f64; 16]>,
    /// 6x7 geometric Jacobian at the flange, row-major, linear rows first, base axes.
    jacobian: Vec<f64>,
    manipulability: f64,
    sigma_min_j6: f64,
    singularity_factors: Factors,
    /// The configuration's redundancy parameter (q7 or psi, see `param_name`), rad.
    #[serde(skip_serializing_if = "Option::is_none")]
    param: Option<f64>,
    /// `"q7"` (Franka) or `"psi"` (KUKA LBR).
    #[serde(skip_serializing_if = "Option::is_none")]
    param_name: Option<&'static str>,
    /// The configuration's IK branch label.
    #[serde(skip_serializing_if = "Option::is_none")]
    branch: Option<&'static str>,
    /// Poses of DH frames 1..7, when requested.
    #[serde(skip_serializing_if = "Option::is_none")]
    frames: Option<Vec<[f64; 16]>>,
}

/// `{"pose":[16 numbers, row-major], "param": x, "q1_ref": x (optional)}`; `"q7"` instead of
/// `"param"` for the Franka arms.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IkRequest {
    /// The flange (or tool) pose, row-major 4x4.
    pub pose: [f64; 16],
    /// The redundancy parameter (q7 or psi), rad.
    #[serde(default)]
    pub param: Option<f64>,
    /// q7, rad (the Franka arms' name for the parameter).
    #[serde(default)]
    pub q7: Option<f64>,
    /// Reference for q1 at the shoulder singularity, rad.
    #[serde(default)]
    pub q1_ref: f64,
}

#[derive(Debug, Serialize)]
/// One IK solution in an [`IkResponse`].
pub struct IkSolutionOut {
    q: Joints,
    branch: &'static str,
    branch_id: u8,
    singularity_factors: Factors,
    /// Names of the set flags: `clamped`, `shoulder_singular`, `near_shoulder`, `near_wrist`,
    /// `near_elbow`.
    flags: Vec<&'static str>,
}

impl From<&IkSolution> for IkSolutionOut {
    fn from(s: &IkSolution) -> Self {
        let flags = s.flags.names();
        Self {
            q: s.q,
            branch: s.branch.label(),
            branch_id: s.branch.id(),
            singularity_factors: s.factors.into(),
            flags,
        }
    }
}

#[derive(Debug, Serialize)]
/// The answer to an [`IkRequest`].
pub struct IkResponse {
    /// The solutions.
    pub solutions: Vec<IkSolutionOut>,
}

/// Validates a joint vector given by a user.
fn check_joints(q: &Joints) -> Result<(), String> {
    if let Some(i) = q.iter().position(|v| !v.is_finite()) {
        return Err(format!("q[{i}] is not finite"));
    }
    Ok(())
}

/// Forward kinematics, Jacobian and measures of one request.
///
/// # Errors
/// A message for a non-finite joint angle.
pub fn fk(model: &RobotModel, ik: Option<&ArmIk>, req: FkRequest) -> Result<FkResponse, String> {
    check_joints(&req.q)?;
    let (pose, j) = jacobian(model, &req.q);
    Ok(FkResponse {
        pose: pose_to_row_major(&pose),
        tool_pose: model
            .flange_from_tool()
            .map(|_| pose_to_row_major(&fk_tool(model, &req.q))),
        jacobian: j.transpose().iter().copied().collect(),
        manipulability: manipulability(&j),
        sigma_min_j6: sigma_min_j6(&j),
        singularity_factors: ik
            .map_or_else(
                || SingularityFactors::of(&req.q, -0.467_002),
                |ik| ik.factors_of(&req.q),
            )
            .into(),
        param: ik.map(|ik| ik.param_of(&req.q)),
        param_name: ik.map(|ik| ik.parameter().name),
        branch: ik.map(|ik| ik.branch_of(&req.q).label()),
        frames: req.frames.then(|| {
            fk_frames(model, &req.q)
                .base_from_link
                .iter()
                .map(pose_to_row_major)
                .collect()
        }),
    })
}

/// Every IK solution of one request.
///
/// # Errors
/// A message for a pose that is not a rigid transform, a missing or doubled parameter, or a
/// pose the IK refuses.
pub fn ik(solver: &ArmIk, req: IkRequest) -> Result<IkResponse, String> {
    let pose = pose_from_row_major(&req.pose).map_err(|e| e.to_string())?;
    let name = solver.parameter().name;
    let value = match (req.param, req.q7) {
        (Some(v), None) => v,
        (None, Some(v)) if name == "q7" => v,
        (None, Some(_)) => {
            return Err(format!(
                "`q7` is the Franka arms' parameter; this robot's is {name}: give \"param\""
            ))
        }
        (Some(_), Some(_)) => return Err("give either \"param\" or \"q7\", not both".into()),
        (None, None) => return Err(format!("missing \"param\" (this robot's {name}, rad)")),
    };
    let sols = solver
        .solve_near(&pose, value, req.q1_ref)
        .map_err(|e| e.to_string())?;
    Ok(IkResponse {
        solutions: sols.iter().map(IkSolutionOut::from).collect(),
    })
}

/// One line of `flexpath fk`'s input, answered as the batch mode answers it: the response's
/// JSON, or the message of the error line.
///
/// # Errors
/// A malformed request or [`fk`]'s error.
pub fn fk_line(model: &RobotModel, ik: Option<&ArmIk>, line: &str) -> Result<String, String> {
    let req: FkRequest = serde_json::from_str(line).map_err(|e| e.to_string())?;
    serde_json::to_string(&fk(model, ik, req)?).map_err(|e| e.to_string())
}

/// One line of `flexpath ik`'s input (see [`fk_line`]).
///
/// # Errors
/// A malformed request or [`ik`]'s error.
pub fn ik_line(solver: &ArmIk, line: &str) -> Result<String, String> {
    let req: IkRequest = serde_json::from_str(line).map_err(|e| e.to_string())?;
    serde_json::to_string(&ik(solver, req)?).map_err(|e| e.to_string())
}
