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

/// One capsule per link of a KUKA LBR arm, in the arm's *standard* DH frames (link, radius,
/// A, B): the enclosing capsules fitted to lbr-stack's collision meshes (`lbr_fri_ros2_stack`
/// `meshes/<arm>/collision/link_{0..7}.stl`; `shared/ARMS-MORE.md` section 1.5: every hull
/// vertex inside). Link 7's capsule is a sphere.
type KukaTable = [(f64, [f64; 3], [f64; 3]); 8];

const IIWA7_CAPSULES: KukaTable = [
    (0.1195, [-0.0387, -0.0072, 0.0662], [0.0, 0.0, 0.0593]),
    (0.0793, [0.0, 0.1417, -0.0003], [0.0, -0.0018, -0.0417]),
    (0.0794, [0.0, 0.0415, -0.0008], [0.0, 0.0003, 0.1439]),
    (0.0787, [0.0, -0.1754, 0.0], [0.0, 0.0017, -0.0404]),
    (0.0794, [0.0, -0.0415, -0.0008], [0.0, -0.0003, 0.144]),
    (0.0714, [0.0005, 0.0153, -0.0482], [0.0, 0.1933, 0.0]),
    (
        0.0791,
        [0.0039, -0.0021, 0.0251],
        [0.0001, -0.0012, -0.0162],
    ),
    (0.0523, [0.0, -0.0002, -0.038], [0.0, -0.0002, -0.038]),
];

const IIWA14_CAPSULES: KukaTable = [
    (0.1419, [-0.0255, 0.0, 0.0672], [-0.0111, -0.0009, 0.0537]),
    (0.0907, [0.0, -0.0011, -0.0305], [0.0, 0.1733, -0.0004]),
    (0.0941, [0.0, 0.0397, -0.0013], [0.0001, 0.0005, 0.14]),
    (0.0787, [0.0, -0.1759, 0.0], [0.0, 0.0012, -0.0404]),
    (0.0796, [0.0, -0.0412, -0.0013], [-0.0001, -0.0006, 0.1443]),
    (0.0714, [0.0, 0.1937, 0.0], [-0.0009, 0.0162, -0.0491]),
    (0.0793, [0.0017, -0.001, 0.0227], [-0.0012, 0.0003, -0.016]),
    (0.0523, [0.0, 0.0, -0.0385], [0.0, 0.0, -0.0385]),
];

const MED7_CAPSULES: KukaTable = [
    (0.1376, [-0.007, 0.0, 0.0484], [0.0068, 0.0, 0.048]),
    (0.0793, [0.0, 0.1422, -0.0003], [0.0, -0.0013, -0.0417]),
    (0.0789, [0.0, 0.0, 0.1769], [0.0, 0.0402, -0.0012]),
    (0.0793, [0.0, -0.1422, -0.0003], [0.0, 0.0013, -0.0417]),
    (0.0789, [0.0, -0.0402, -0.0012], [0.0, 0.0, 0.1769]),
    (0.0685, [-0.0027, 0.0148, -0.0545], [0.0, 0.1746, 0.0]),
    (0.0779, [0.0, -0.0021, -0.0197], [-0.0008, -0.0028, 0.0325]),
    (0.0515, [0.0, 0.0, -0.0325], [0.0, 0.0, -0.0325]),
];

const MED14_CAPSULES: KukaTable = [
    (0.1388, [-0.0051, 0.0, 0.0482], [0.005, 0.0, 0.0479]),
    (0.0907, [0.0, -0.0011, -0.0305], [0.0, 0.1732, -0.0004]),
    (0.0938, [0.0, 0.0394, -0.0012], [0.0, 0.0, 0.1727]),
    (0.0793, [0.0, 0.0013, -0.0418], [0.0, -0.1417, -0.0003]),
    (0.0789, [0.0, -0.0402, -0.0012], [0.0, 0.0, 0.1769]),
    (0.0685, [-0.0027, 0.0147, -0.0541], [0.0, 0.1741, 0.0]),
    (0.0790, [0.0018, 0.0002, -0.017], [-0.0035, -0.0023, 0.0321]),
    (0.0515, [0.0, 0.0, -0.0325], [0.0, 0.0, -0.0325]),
];

/// Added to every radius of the KUKA tables: their numbers are rounded to 0.1 mm, and the
/// meshes' farthest vertices lie up to 0.087 mm outside the rounded capsules
/// (`scripts/check_kuka_capsules.py`); with this, every vertex is inside.
const KUKA_ROUNDING_M: f64 = 1e-4;

/// The twist `alpha` of the KUKA LBR's standard DH rows 1..7 (ARMS.md section 1).
const KUKA_ALPHA_RAD: [f64; 7] = {
    const H: f64 = std::f64::consts::FRAC_PI_2;
    [-H, H, H, -H, -H, H, 0.0]
};

/// The collision geometry of a KUKA LBR arm (`"iiwa7"`, `"iiwa14"`, `"med7"`, `"med14"`), or
/// `None` for another name.
///
/// Capsules: one per link, enclosing lbr-stack's collision meshes (fitted:
/// `shared/ARMS-MORE.md` 1.5). They are given in the standard DH frames and stored in the frames the checker uses (joint `k`'s
/// axis as z: standard frame `k` is that frame turned by `Rx(alpha_k)`, since every `a` is 0),
/// so a point `p` of link `k` is stored as `Rx(alpha_k) p`.
///
/// Self-collision pairs: those lbr-stack's MoveIt configuration checks (`lbr_moveit/srdf/
/// <arm>.srdf`, from MoveIt's sampling of the meshes): the base (link 0) against links 5, 6
/// and 7; every other pair of links is "Never" in collision there and is not checked. The tool
/// (link 8) is checked against links 0-5: not against 7 (adjacent) nor 6, from which only joint
/// 7 separates it. Joint 7's axis is the flange axis and runs along link 6's capsule, so their
/// distance depends on q7 alone (for a tool symmetric about the flange axis it is a constant:
/// planning cannot change it; the tool's design must keep it). With the fitted link-6 capsule
/// reaching 0.10 m from the wrist centre and the flange 0.126 m away, any tool part wider than
/// 2.4 cm right at the flange would otherwise rule out every configuration.
pub fn kuka_arm_geometry(name: &str) -> Option<ArmGeometry> {
    let table = match name {
        "iiwa7" => &IIWA7_CAPSULES,
        "iiwa14" => &IIWA14_CAPSULES,
        "med7" => &MED7_CAPSULES,
        "med14" => &MED14_CAPSULES,
        _ => return None,
    };
    let capsules = table
        .iter()
        .enumerate()
        .map(|(link, (r, a, b))| {
            let to_checker = |p: &[f64; 3]| -> [f64; 3] {
                if link == 0 {
                    return *p;
                }
                let (s, c) = KUKA_ALPHA_RAD[link - 1].sin_cos();
                [p[0], c * p[1] - s * p[2], s * p[1] + c * p[2]]
            };
            LinkCapsule {
                name: format!("l{link}"),
                link: link as u8,
                a_m: to_checker(a),
                b_m: to_checker(b),
                radius_m: r + KUKA_ROUNDING_M,
            }
        })
        .collect();
    let mut ignore_pairs = Vec::new();
    for i in 0..8u8 {
        for j in i + 2..8u8 {
            if !(i == 0 && j >= 5) {
                ignore_pairs.push([i, j]);
            }
        }
    }
    ignore_pairs.push([6, 8]);
    Some(ArmGeometry {
        source: format!(
            "{name}: capsules enclosing lbr-stack lbr_fri_ros2_stack meshes/{name}/collision/link_0..7.stl \
             (fitted, shared/ARMS-MORE.md 1.5; given in standard DH frames, stored in joint-axis \
             frames), self-collision pairs of lbr_moveit/srdf/{name}.srdf (link 0 against 5, 6, 7; the tool against 0-5)"
        ),
        capsules,
        ignore_pairs,
    })
}

/// The UFACTORY xArm7's collision geometry: capsules enclosing the meshes its URDF uses for
/// collision (example-robot-data 6.0.0 `xarm_description/meshes/xarm7/visual/
/// {link_base, link1..7}.stl`; fitted by `scripts/fit_xarm7_capsules.py`: one per link, two
/// for the L-shaped links 2 and 4 and for the base with its connector, where two take less
/// than 0.7 of one's volume; every vertex inside after rounding, the farthest 0.04-0.11 mm
/// inside). The URDF's link frames are the built-in's
/// modified DH frames (joint k's axis as z; the script checks the joint origins), the frames
/// the checker uses, so the numbers need no turning.
///
/// Self-collision pairs: those the URDF's MoveIt configuration checks (`xarm_description/srdf/
/// xarm7.srdf` of the same package: every pair but the adjacent ones and those marked
/// "Never": 0-2, 0-3, 1-3, 1-4, 3-5, 3-6, 3-7, 4-6, 4-7, 5-7). The tool (link 8) is checked
/// against links 0-5, not 6: joint 7's axis runs out of link 6's capsule 1.5 cm before the
/// flange, so their distance depends on q7 alone (as for the KUKA arms).
pub fn xarm7_arm_geometry() -> ArmGeometry {
    // (link, radius, a, b) in the link's DH frame, metres.
    #[rustfmt::skip]
    const CAPSULES: &[(u8, f64, [f64; 3], [f64; 3])] = &[
        (0, 0.0270, [-0.0662, -0.0031, 0.0141], [-0.0730, 0.0113, 0.0155]),
        (0, 0.0656, [0.0000, 0.0000, 0.0189], [0.0000, 0.0000, 0.1097]),
        (1, 0.0753, [0.0000, 0.0170, 0.0000], [-0.0014, 0.0013, -0.0551]),
        (2, 0.0629, [0.0000, -0.1452, 0.0000], [0.0001, -0.1045, 0.0193]),
        (2, 0.0523, [0.0000, -0.1089, 0.0761], [-0.0014, -0.0039, 0.0836]),
        (3, 0.0761, [0.0524, -0.0040, 0.0000], [0.0085, 0.0041, -0.0456]),
        (4, 0.0582, [0.0778, -0.1292, 0.0000], [0.0779, -0.0822, 0.0148]),
        (4, 0.0475, [0.0778, -0.0826, 0.0687], [0.0016, -0.0037, 0.0755]),
        (5, 0.0558, [-0.0012, 0.0089, -0.1511], [0.0000, 0.0460, 0.0000]),
        (6, 0.0610, [0.0760, 0.0206, 0.0000], [0.0172, 0.0087, 0.0175]),
        (7, 0.0398, [-0.0005, -0.0126, -0.0141], [0.0000, 0.0000, -0.0140]),
    ];
    ArmGeometry {
        capsules: fitted_capsules(CAPSULES),
        source: "xarm7: capsules enclosing example-robot-data 6.0.0 xarm_description/meshes/xarm7/visual/\
                 {link_base,link1..7}.stl (fitted, scripts/fit_xarm7_capsules.py), self-collision pairs of \
                 xarm_description/srdf/xarm7.srdf (the tool against links 0-5)"
            .into(),
        ignore_pairs: vec![
            [0, 2],
            [0, 3],
            [1, 3],
            [1, 4],
            [3, 5],
            [3, 6],
            [3, 7],
            [4, 6],
            [4, 7],
            [5, 7],
            [6, 8],
        ],
    }
}

/// Capsules from a fitted table of `(link, radius, a, b)` (metres, the link's DH frame), named
/// `l<link>`, or `l<link>a`, `l<link>b`, ... where a link has several.
fn fitted_capsules(table: &[(u8, f64, [f64; 3], [f64; 3])]) -> Vec<LinkCapsule> {
    let mut capsules: Vec<LinkCapsule> = Vec::new();
    for (link, r, a, b) in table {
        let nth = capsules.iter().filter(|c| c.link == *link).count();
        let several = table.iter().filter(|c| c.0 == *link).count() > 1;
        capsules.push(LinkCapsule {
            name: if several {
                format!("l{link}{}", (b'a' + nth as u8) as char)
            } else {
                format!("l{link}")
            },
            link: *link,
            a_m: *a,
            b_m: *b,
            radius_m: *r,
        });
    }
    capsules
}

/// The Kinova Gen3 7-DoF's capsules: one per link enclosing the collision meshes of
/// Kinovarobotics/ros2_kortex @1fdbef3 `kortex_description/arms/gen3/7dof/meshes/` (both the
/// `.dae` the URDF uses and the `.STL` of the same geometry; the bracelet with and without
/// the vision module), fitted by `scripts/fit_gen3_capsules.py` in the DH frames of the
/// built-in `gen3` (each radius includes how far the URDF's and the DH table's chains place
/// the mesh apart, up to 1.2 mm at the bracelet). Self-collision pairs: those that
/// `kinova_gen3_7dof_robotiq_2f_85_moveit_config/config/gen3.srdf` does not disable (the base
/// against links 5-7, links 1 and 2 against 6 and 7); the tool against links 0-5.
pub fn gen3_arm_geometry() -> ArmGeometry {
    // (link, radius, a, b) in the link's DH frame, metres.
    #[rustfmt::skip]
    const CAPSULES: &[(u8, f64, [f64; 3], [f64; 3])] = &[
        (0, 0.0528, [-0.0045, 0.0000, 0.0149], [0.0001, 0.0000, 0.1445]),
        (1, 0.0534, [0.0000, 0.0000, 0.0958], [0.0000, -0.0078, 0.0000]),
        (2, 0.0476, [0.0000, -0.0038, -0.0127], [0.0000, 0.2129, 0.0001]),
        (3, 0.0521, [0.0000, 0.0000, 0.1806], [0.0000, -0.0043, -0.0051]),
        (4, 0.0476, [0.0000, -0.0034, -0.0137], [0.0002, 0.1887, 0.0003]),
        (5, 0.0434, [0.0000, -0.0129, 0.0000], [0.0001, -0.0008, 0.0771]),
        (6, 0.0395, [0.0000, 0.0010, -0.0197], [0.0000, 0.1006, -0.0003]),
        (7, 0.0485, [0.0000, 0.0003, 0.0256], [0.0000, -0.0532, 0.0067]),
    ];
    ArmGeometry {
        source: "gen3: capsules enclosing Kinovarobotics/ros2_kortex @1fdbef3 kortex_description/arms/gen3/\
                 7dof/meshes (fitted, scripts/fit_gen3_capsules.py), self-collision pairs of \
                 kinova_gen3_7dof_robotiq_2f_85_moveit_config/config/gen3.srdf (the tool against links 0-5)"
            .into(),
        capsules: fitted_capsules(CAPSULES),
        ignore_pairs: vec![
            [0, 2],
            [0, 3],
            [0, 4],
            [1, 3],
            [1, 4],
            [1, 5],
            [2, 4],
            [2, 5],
            [3, 5],
            [3, 6],
            [3, 7],
            [4, 6],
            [4, 7],
            [5, 7],
            [6, 8],
        ],
    }
}

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// A capsule's ends and radius; `field` names a field of it for the error.
fn check_capsule(
    field: impl Fn(&str) -> String,
    a: &[f64; 3],
    b: &[f64; 3],
    radius_m: f64,
) -> Result<(), (String, String)> {
    if !finite3(a) {
        return Err((field("a_m"), "must be finite".into()));
    }
    if !finite3(b) {
        return Err((field("b_m"), "must be finite".into()));
    }
    if !(radius_m.is_finite() && radius_m >= 0.0) {
        return Err((
            field("radius_m"),
            format!("{radius_m} must be finite and >= 0"),
        ));
    }
    Ok(())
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
            check_capsule(f, &c.a_m, &c.b_m, c.radius_m)?;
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
            check_capsule(f, &c.a_m, &c.b_m, c.radius_m)?;
        }
    }
    Ok(())
}
