//! The robot's collision geometry as data: capsules per link, the pairs never checked, and the
//! tool's capsules (COLLISION.md sections 1-3).

use serde::{Deserialize, Serialize};

/// A capsule of the arm: the points within `radius_m` of the segment `a_m`-`b_m`, in the DH
/// frame of `link` (0 = the base, `link0`; 1..=7 = DH frames 1..7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkCapsule {
    /// Name, e.g. `"c5a"` (errors and reports name it).
    pub name: String,
    /// The link (DH frame) it is fixed to, 0..=7.
    pub link: u8,
    /// Centre of the first end sphere, metres, in the link frame.
    pub a_m: [f64; 3],
    /// Centre of the second end sphere, metres, in the link frame.
    pub b_m: [f64; 3],
    /// Radius, metres.
    pub radius_m: f64,
}

/// The arm's collision geometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmGeometry {
    /// Where the numbers come from.
    pub source: String,
    /// The capsules.
    pub capsules: Vec<LinkCapsule>,
    /// Link pairs never checked for self-collision (link 8 is the tool). Adjacent links are
    /// always ignored and need not be listed.
    #[serde(default)]
    pub ignore_pairs: Vec<[u8; 2]>,
}

/// A capsule of the tool, in the flange frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolCapsule {
    /// Name, e.g. `"tip"`.
    pub name: String,
    /// First end-sphere centre, metres, flange frame.
    pub a_m: [f64; 3],
    /// Second end-sphere centre, metres, flange frame.
    pub b_m: [f64; 3],
    /// Radius, metres.
    pub radius_m: f64,
    /// The contact part (a probe's tip): exempt against scene objects marked `touch`.
    #[serde(default)]
    pub contact: bool,
}

/// The tool's geometry: a built-in tool by name and/or capsules.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ToolGeometry {
    /// A built-in tool: `"franka_hand"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub builtin: Option<String>,
    /// Further capsules.
    #[serde(default)]
    pub capsules: Vec<ToolCapsule>,
}

/// Names of the built-in tools.
pub const BUILTIN_TOOLS: &[&str] = &["franka_hand"];

/// The capsules of a built-in tool in the flange frame, or `None` for an unknown name.
///
/// The Franka hand (franka_description 0.4.0 `end_effectors/common/franka_hand.xacro`): two
/// capsules in the hand frame, which is `flange * Rz(-pi/4)` (COLLISION.md sections 1-2).
pub fn builtin_tool(name: &str) -> Option<Vec<ToolCapsule>> {
    match name {
        "franka_hand" => {
            let (s, c) = (-std::f64::consts::FRAC_PI_4).sin_cos();
            let rot = |p: [f64; 3]| [c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]];
            let cap = |name: &str, a, b, r| ToolCapsule {
                name: name.into(),
                a_m: rot(a),
                b_m: rot(b),
                radius_m: r,
                contact: false,
            };
            Some(vec![
                cap("hand_a", [0.0, -0.05, 0.04], [0.0, 0.05, 0.04], 0.04),
                cap("hand_b", [0.0, -0.05, 0.10], [0.0, 0.05, 0.10], 0.02),
            ])
        }
        _ => None,
    }
}

/// Franka's published capsule model of the Panda / FR3 arm at the base radii `r0`
/// (franka_description 0.4.0 `robots/common/franka_arm.xacro`, the sphere centres; COLLISION.md
/// section 2), and the pair (link1, link3) that overlaps in 27 % of configurations and that
/// MoveIt marks "Never".
pub fn franka_arm_geometry() -> ArmGeometry {
    let cap = |name: &str, link: u8, a: [f64; 3], b: [f64; 3], r: f64| LinkCapsule {
        name: name.into(),
        link,
        a_m: a,
        b_m: b,
        radius_m: r,
    };
    ArmGeometry {
        source: "franka_description 0.4.0 robots/common/franka_arm.xacro (capsule sphere centres, base radii r0)".into(),
        capsules: vec![
            cap("c0", 0, [-0.06, 0.0, 0.06], [-0.09, 0.0, 0.06], 0.06),
            cap("c1", 1, [0.0, 0.0, -0.05], [0.0, 0.0, -0.333], 0.06),
            cap("c2", 2, [0.0, 0.0, 0.06], [0.0, 0.0, -0.06], 0.06),
            cap("c3", 3, [0.0, 0.0, -0.07], [0.0, 0.0, -0.22], 0.06),
            cap("c4", 4, [0.0, 0.0, 0.06], [0.0, 0.0, -0.06], 0.06),
            cap("c5a", 5, [0.0, 0.0, -0.21], [0.0, 0.0, -0.31], 0.06),
            cap("c5b", 5, [0.0, 0.08, -0.06], [0.0, 0.08, -0.20], 0.025),
            cap("c6", 6, [0.0, 0.0, 0.01], [0.0, 0.0, -0.07], 0.05),
            cap("c7a", 7, [0.0, 0.0, 0.08], [0.0, 0.0, -0.06], 0.04),
            cap(
                "c7b",
                7,
                [0.045962, 0.045962, 0.082],
                [0.038891, 0.038891, 0.082],
                0.03,
            ),
        ],
        ignore_pairs: vec![[1, 3]],
    }
}

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Checks the geometry's numbers; returns `(field, reason)` of the first problem.
pub(crate) fn validate(
    arm: Option<&ArmGeometry>,
    tool: Option<&ToolGeometry>,
) -> Result<(), (String, String)> {
    if let Some(arm) = arm {
        for (i, c) in arm.capsules.iter().enumerate() {
            let f = |n: &str| format!("geometry.capsules[{i}] ({}).{n}", c.name);
            if c.link > 7 {
                return Err((f("link"), format!("{} must be 0..=7", c.link)));
            }
            if !finite3(&c.a_m) {
                return Err((f("a_m"), "must be finite".into()));
            }
            if !finite3(&c.b_m) {
                return Err((f("b_m"), "must be finite".into()));
            }
            if !(c.radius_m.is_finite() && c.radius_m >= 0.0) {
                return Err((
                    f("radius_m"),
                    format!("{} must be finite and >= 0", c.radius_m),
                ));
            }
        }
        for (i, p) in arm.ignore_pairs.iter().enumerate() {
            if p[0] > 8 || p[1] > 8 {
                return Err((
                    format!("geometry.ignore_pairs[{i}]"),
                    format!("{p:?}: links are 0..=8 (8 = the tool)"),
                ));
            }
        }
    }
    if let Some(tool) = tool {
        if let Some(b) = &tool.builtin {
            if builtin_tool(b).is_none() {
                return Err((
                    "tool_geometry.builtin".into(),
                    format!(
                        "unknown tool `{b}` (built-in tools: {})",
                        BUILTIN_TOOLS.join(", ")
                    ),
                ));
            }
        }
        for (i, c) in tool.capsules.iter().enumerate() {
            let f = |n: &str| format!("tool_geometry.capsules[{i}] ({}).{n}", c.name);
            if !finite3(&c.a_m) {
                return Err((f("a_m"), "must be finite".into()));
            }
            if !finite3(&c.b_m) {
                return Err((f("b_m"), "must be finite".into()));
            }
            if !(c.radius_m.is_finite() && c.radius_m >= 0.0) {
                return Err((
                    f("radius_m"),
                    format!("{} must be finite and >= 0", c.radius_m),
                ));
            }
        }
    }
    Ok(())
}
