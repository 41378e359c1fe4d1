//! `view.html`: a standalone 3D view of a plan or a run (the arm, the path and its offset
//! band, the commanded and the expected flange, the scene), one file that opens with a double
//! click: three.js is inlined, the data is inlined, nothing is loaded from the network.
//!
//! The page gets every pose precomputed here (the DH frames of each shown moment, from the
//! robot model's forward kinematics), so it draws any robot flexpath knows without a second
//! copy of the kinematics in JavaScript.

use std::path::Path as FsPath;

use flexpath_core::collision::geometry::{box_corners, Polytope};
use flexpath_core::collision::scene::{SceneSpec, ShapeSpec};
use flexpath_core::kinematics::fk_frames;
use flexpath_core::path::PathSegment;
use flexpath_core::plan::{PlanHead, PlanSource};
use flexpath_core::{Joints, RobotModel};
use nalgebra::{Rotation3, Vector3};
use serde::Serialize;

use crate::{Error, Result};

const TEMPLATE: &str = include_str!("../assets/view.html");
const THREE_JS: &str = include_str!("../assets/three/three.min.js");

/// The first statement of three.js r159's UMD build, a console notice that the build is
/// deprecated (replaced by `void 0` so that the page's console stays clean).
const THREE_NOTICE: &str = "console.warn('Scripts \"build/three.js\" and \"build/three.min.js\" are deprecated with r150+, and will be removed with r160. Please use ES Modules or alternatives: https://threejs.org/docs/index.html#manual/en/introduction/Installation')";

/// At most this many moments per second of the shown motion (the readout gives the exact
/// values of the moments shown).
pub const VIEW_RATE_HZ: f64 = 50.0;

/// Radius of the links drawn for robots without collision capsules, metres.
const PLAIN_LINK_RADIUS_M: f64 = 0.06;

/// One moment to show.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewMoment {
    /// Time of the moment, seconds.
    pub t_s: f64,
    /// The commanded joints.
    pub q: Joints,
    /// Path time (which point of the path the arm is at), seconds.
    pub s_s: f64,
    /// The offset along the normal, metres.
    pub offset_m: f64,
    /// Force following: the contact force (the tissue's in simulation, else the measured
    /// one), N; NaN otherwise.
    pub force_n: f64,
    /// Simulated tissue: where the undeformed skin lies along the normal, metres; NaN
    /// otherwise.
    pub surface_m: f64,
}

#[derive(Serialize)]
pub(crate) struct Capsule {
    pub(crate) link: u8,
    pub(crate) a: [f32; 3],
    pub(crate) b: [f32; 3],
    pub(crate) r: f32,
}

#[derive(Serialize)]
pub(crate) struct ToolPart {
    pub(crate) a: [f32; 3],
    pub(crate) b: [f32; 3],
    pub(crate) r: f32,
    pub(crate) contact: bool,
}

#[derive(Serialize)]
pub(crate) struct RobotView {
    name: String,
    /// Plain links (no collision capsules): one colour.
    plain: bool,
    color: u32,
    joint_color: u32,
    pub(crate) capsules: Vec<Capsule>,
    pub(crate) tool: Vec<ToolPart>,
}

#[derive(Serialize)]
#[serde(tag = "shape", rename_all = "snake_case")]
pub(crate) enum SceneObject {
    Sphere {
        name: String,
        touch: bool,
        center: [f32; 3],
        radius: f32,
    },
    Capsule {
        name: String,
        touch: bool,
        a: [f32; 3],
        b: [f32; 3],
        radius: f32,
    },
    Cylinder {
        name: String,
        touch: bool,
        a: [f32; 3],
        b: [f32; 3],
        radius: f32,
    },
    Triangles {
        name: String,
        touch: bool,
        positions: Vec<f32>,
    },
}

#[derive(Serialize)]
struct PathView {
    nominal: Vec<[f32; 3]>,
    lower: Vec<[f32; 3]>,
    upper: Vec<[f32; 3]>,
}

#[derive(Serialize)]
struct Readout {
    offset_m: Vec<f32>,
    /// The contact force, N (null without force following).
    force_n: Vec<Option<f32>>,
    /// Where the skin is along the normal, m (null without simulated tissue).
    surface_m: Vec<Option<f32>>,
    distance_m: Vec<f32>,
    limit_joint: Vec<u8>,
    limit_use: Vec<f32>,
}

#[derive(Serialize)]
struct CameraView {
    target: [f32; 3],
    distance: f32,
}

#[derive(Serialize)]
struct ViewData {
    title: String,
    band_mm: String,
    robot: RobotView,
    times: Vec<f32>,
    /// Per moment, 8 transforms (DH frames 1..7, the flange), each 9 rotation entries
    /// (row-major) and 3 translation entries.
    transforms: Vec<f32>,
    expected: Vec<[f32; 3]>,
    commanded: Vec<[f32; 3]>,
    /// Simulated tissue: the undeformed skin's point on the normal through the path point of
    /// each moment, and the normal (empty without tissue).
    skin: Vec<[f32; 3]>,
    skin_normal: Vec<[f32; 3]>,
    readout: Readout,
    path: PathView,
    scene: Vec<SceneObject>,
    camera: CameraView,
}

fn f3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn a3(v: &[f64; 3]) -> [f32; 3] {
    [v[0] as f32, v[1] as f32, v[2] as f32]
}

/// What the page draws of the robot: its collision capsules, or (without any) a plain
/// capsule from each DH frame's origin to the next.
pub(crate) fn robot_view(model: &RobotModel) -> RobotView {
    let spec = model.spec();
    let capsules = match &spec.geometry {
        Some(g) => g
            .capsules
            .iter()
            .map(|c| Capsule {
                link: c.link,
                a: a3(&c.a_m),
                b: a3(&c.b_m),
                r: c.radius_m as f32,
            })
            .collect(),
        None => {
            let dh = model.dh_modified();
            (0..8u8)
                .filter_map(|k| {
                    // The next frame's origin in frame k (the flange after frame 7).
                    let next = if (k as usize) < dh.len() {
                        let row = &dh[k as usize];
                        [
                            row.a_m,
                            -row.d_m * row.alpha_rad.sin(),
                            row.d_m * row.alpha_rad.cos(),
                        ]
                    } else {
                        [0.0, 0.0, model.flange_d_m()]
                    };
                    // Links of zero length (two axes through one point) draw nothing.
                    if next.iter().map(|v| v * v).sum::<f64>() <= 1e-12 {
                        return None;
                    }
                    // Link 0 is drawn in the base frame, DH frame 0 may lie elsewhere.
                    let (a, b) = match (k, model.base_from_dh0()) {
                        (0, Some(base)) => (
                            base.translation.vector.into(),
                            (base * nalgebra::Point3::from(next)).coords.into(),
                        ),
                        _ => ([0.0; 3], next),
                    };
                    Some(Capsule {
                        link: k,
                        a: a3(&a),
                        b: a3(&b),
                        r: PLAIN_LINK_RADIUS_M as f32,
                    })
                })
                .collect()
        }
    };
    let tool = model
        .tool_capsules()
        .iter()
        .map(|c| ToolPart {
            a: a3(&c.a_m),
            b: a3(&c.b_m),
            r: c.radius_m as f32,
            contact: c.contact,
        })
        .collect();
    let name = model.name().to_string();
    let (color, joint_color) = if name.starts_with("iiwa") {
        (0xf07a10, 0xd8d8d8)
    } else {
        (0xf4f4f4, 0x60656c)
    };
    RobotView {
        name,
        plain: spec.geometry.is_none(),
        color,
        joint_color,
        capsules,
        tool,
    }
}

fn triangles_of(p: &Polytope) -> Vec<f32> {
    p.triangles
        .iter()
        .flat_map(|(t, _)| t.iter().flat_map(f3))
        .collect()
}

pub(crate) fn scene_objects(spec: &SceneSpec) -> Vec<SceneObject> {
    let mut out = Vec::new();
    for o in &spec.object {
        let (name, touch) = (o.name.clone(), o.touch);
        let rot = |rpy: &[f64; 3]| Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]);
        let obj = match &o.shape {
            ShapeSpec::Sphere { center, radius } => SceneObject::Sphere {
                name,
                touch,
                center: a3(center),
                radius: *radius as f32,
            },
            ShapeSpec::Capsule { a, b, radius } => SceneObject::Capsule {
                name,
                touch,
                a: a3(a),
                b: a3(b),
                radius: *radius as f32,
            },
            ShapeSpec::Cylinder {
                center,
                axis,
                half_length,
                radius,
                rpy,
            } => {
                let c = Vector3::from(*center);
                let ax = (rot(rpy) * Vector3::from(*axis)).normalize() * *half_length;
                SceneObject::Cylinder {
                    name,
                    touch,
                    a: f3(&(c - ax)),
                    b: f3(&(c + ax)),
                    radius: *radius as f32,
                }
            }
            ShapeSpec::Box {
                center,
                half_extents,
                rpy,
            } => {
                let corners = box_corners(
                    &Vector3::from(*center),
                    rot(rpy).matrix(),
                    &Vector3::from(*half_extents),
                );
                match Polytope::hull(&corners) {
                    Ok(p) => SceneObject::Triangles {
                        name,
                        touch,
                        positions: triangles_of(&p),
                    },
                    Err(_) => continue,
                }
            }
            ShapeSpec::Convex {
                points,
                center,
                rpy,
            } => {
                let r = rot(rpy);
                let c = Vector3::from(*center);
                let pts: Vec<Vector3<f64>> =
                    points.iter().map(|p| r * Vector3::from(*p) + c).collect();
                match Polytope::hull(&pts) {
                    Ok(p) => SceneObject::Triangles {
                        name,
                        touch,
                        positions: triangles_of(&p),
                    },
                    Err(_) => continue,
                }
            }
            ShapeSpec::Mesh {
                vertices,
                triangles,
                ..
            } => SceneObject::Triangles {
                name,
                touch,
                positions: triangles
                    .iter()
                    .flat_map(|t| t.iter().flat_map(|&i| a3(&vertices[i as usize])))
                    .collect(),
            },
            ShapeSpec::Halfspace { normal, offset } => {
                // Its boundary: a 2 m square about the point nearest the base.
                let n = Vector3::from(*normal).normalize();
                let p0 = n * *offset;
                let u = if n.x.abs() < 0.9 {
                    Vector3::x()
                } else {
                    Vector3::y()
                };
                let u = (u - n * n.dot(&u)).normalize();
                let v = n.cross(&u);
                let c = |a: f64, b: f64| f3(&(p0 + u * a + v * b));
                let (p, q, r, s) = (c(-1.0, -1.0), c(1.0, -1.0), c(1.0, 1.0), c(-1.0, 1.0));
                SceneObject::Triangles {
                    name,
                    touch,
                    positions: [p, q, r, p, r, s].iter().flatten().copied().collect(),
                }
            }
        };
        out.push(obj);
    }
    out
}

/// Index of the last moment not after `t`, for subsampling to [`VIEW_RATE_HZ`]: every
/// moment at least `1 / rate` after the previous kept one, and the last.
pub fn subsample(times: &[f64]) -> Vec<usize> {
    let mut keep = Vec::new();
    let mut pick = Subsampler::default();
    for (i, &t) in times.iter().enumerate() {
        if pick.keep(t) {
            keep.push(i);
        }
    }
    if let (Some(&last), Some(n)) = (keep.last(), times.len().checked_sub(1)) {
        if last != n {
            keep.push(n);
        }
    }
    keep
}

/// [`subsample`] one moment at a time, for a log read as it goes: whether the moment at `t`
/// is kept (the last moment is kept too: the caller adds it if this did not).
#[derive(Debug, Clone, Copy)]
pub struct Subsampler {
    next: f64,
}

impl Default for Subsampler {
    fn default() -> Self {
        Self {
            next: f64::NEG_INFINITY,
        }
    }
}

impl Subsampler {
    /// Whether the moment at `t` (seconds, not before the previous one) is kept.
    pub fn keep(&mut self, t: f64) -> bool {
        let kept = t >= self.next;
        if kept {
            self.next = t + 1.0 / VIEW_RATE_HZ - 1e-9;
        }
        kept
    }
}

/// Writes `view.html` for `moments` of a motion along `plan`'s path (already subsampled:
/// see [`subsample`]), with the scene's objects if given. Returns the file's size in bytes.
///
/// # Errors
/// [`Error::Io`], or [`Error::Draw`] for an empty motion.
pub fn write_view(
    path: &FsPath,
    title: &str,
    model: &RobotModel,
    plan: &PlanHead,
    scene: Option<&SceneSpec>,
    moments: &[ViewMoment],
) -> Result<u64> {
    if moments.is_empty() || plan.path.len() < 2 {
        return Err(Error::Draw {
            path: path.to_path_buf(),
            message: "nothing to show (no moments or a path of one point)".into(),
        });
    }
    let n_seg = plan.path.len() - 1;
    let dt = plan.grid.dt_s;
    let lim = model.limits();
    let mut data = ViewData {
        title: title.to_string(),
        band_mm: format!(
            "{:+.0}..{:+.0} mm",
            plan.grid.offset_min_m * 1e3,
            plan.grid.offset_max_m * 1e3
        ),
        robot: robot_view(model),
        times: Vec::with_capacity(moments.len()),
        transforms: Vec::with_capacity(moments.len() * 96),
        expected: Vec::with_capacity(moments.len()),
        commanded: Vec::with_capacity(moments.len()),
        skin: Vec::new(),
        skin_normal: Vec::new(),
        readout: Readout {
            offset_m: Vec::new(),
            force_n: Vec::new(),
            surface_m: Vec::new(),
            distance_m: Vec::new(),
            limit_joint: Vec::new(),
            limit_use: Vec::new(),
        },
        path: PathView {
            nominal: Vec::new(),
            lower: Vec::new(),
            upper: Vec::new(),
        },
        scene: scene.map(scene_objects).unwrap_or_default(),
        camera: CameraView {
            target: [0.0; 3],
            distance: 1.7,
        },
    };
    for m in moments {
        let frames = fk_frames(model, &m.q);
        for pose in frames
            .base_from_link
            .iter()
            .chain(std::iter::once(&frames.base_from_flange))
        {
            let r = pose.rotation.matrix();
            for row in 0..3 {
                for col in 0..3 {
                    data.transforms.push(r[(row, col)] as f32);
                }
            }
            data.transforms.extend(f3(&pose.translation.vector));
        }
        let x = (m.s_s / dt).clamp(0.0, n_seg as f64);
        let i = (x.floor() as usize).min(n_seg - 1);
        let (p, nrm) = PathSegment::new(&plan.path, i).position_normal(x - i as f64);
        let expected = p + nrm * m.offset_m;
        let tool = flexpath_core::kinematics::fk_tool(model, &m.q)
            .translation
            .vector;
        data.times.push(m.t_s as f32);
        data.expected.push(f3(&expected));
        data.commanded.push(f3(&tool));
        data.readout.offset_m.push(m.offset_m as f32);
        let finite = |v: f64| v.is_finite().then_some(v as f32);
        data.readout.force_n.push(finite(m.force_n));
        data.readout.surface_m.push(finite(m.surface_m));
        if m.surface_m.is_finite() {
            data.skin.push(f3(&(p + nrm * m.surface_m)));
            data.skin_normal.push(f3(&nrm));
        }
        data.readout
            .distance_m
            .push((tool - expected).norm() as f32);
        let (joint, used) = (0..7)
            .map(|c| {
                let half = 0.5 * (lim.q_max_rad[c] - lim.q_min_rad[c]);
                let mid = 0.5 * (lim.q_max_rad[c] + lim.q_min_rad[c]);
                (c, ((m.q[c] - mid) / half).abs())
            })
            .fold((0, -1.0), |best, x| if x.1 > best.1 { x } else { best });
        data.readout.limit_joint.push(joint as u8);
        data.readout.limit_use.push(used as f32);
    }
    let step = (plan.path.len() / 1000).max(1);
    let mut centroid = Vector3::zeros();
    for p in plan.path.iter().step_by(step) {
        let x = p.base_from_target.translation.vector;
        centroid += x;
        data.path.nominal.push(f3(&x));
        data.path
            .lower
            .push(f3(&(x + p.normal * plan.grid.offset_min_m)));
        data.path
            .upper
            .push(f3(&(x + p.normal * plan.grid.offset_max_m)));
    }
    centroid /= data.path.nominal.len() as f64;
    // Look at the middle between the path and the robot's shoulder.
    let target = (centroid + Vector3::new(0.0, 0.0, 0.35)) * 0.5;
    data.camera.target = f3(&target);
    let json = serde_json::to_string(&data).map_err(|e| Error::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    // Inside a <script> element, `</` would end it; JSON never needs it.
    let json = json.replace("</", "<\\/");
    let three = THREE_JS.replacen(THREE_NOTICE, "void 0", 1);
    let page = TEMPLATE
        .replacen("__TITLE__", &html_escape(title), 1)
        .replacen("__DATA__", &json, 1)
        .replacen("__THREE__", &three, 1);
    std::fs::write(path, &page).map_err(|e| Error::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    Ok(page.len() as u64)
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// The moments of a plan's zero-offset policy: from the start node along the successors for
/// offset 0, one per sampling point, subsampled to [`VIEW_RATE_HZ`].
pub fn plan_moments<P: PlanSource + ?Sized>(plan: &P) -> Vec<ViewMoment> {
    let chain = flexpath_core::plan::zero_offset_chain(plan);
    let plan = plan.head();
    let dt = plan.grid.dt_s;
    let times: Vec<f64> = (0..chain.len()).map(|i| i as f64 * dt).collect();
    subsample(&times)
        .into_iter()
        .map(|i| {
            let nd = &chain[i];
            ViewMoment {
                t_s: times[i],
                q: nd.q,
                s_s: f64::from(nd.i) * dt,
                offset_m: plan.grid.offset_m(nd.k),
                force_n: f64::NAN,
                surface_m: f64::NAN,
            }
        })
        .collect()
}

/// The moments of a simulated or real run, subsampled to [`VIEW_RATE_HZ`] (each with the
/// exact values of its 1 kHz row).
pub fn run_moments(run: &flexpath_rt::sim::RunResult) -> Vec<ViewMoment> {
    let times: Vec<f64> = run.log.iter().map(|c| c.t_s).collect();
    subsample(&times)
        .into_iter()
        .map(|i| moment_of(&run.log[i]))
        .collect()
}

/// [`run_moments`] of a run's rows: a pass for the times (8 bytes a cycle), then the rows
/// the view shows.
///
/// # Errors
/// The rows could not be read.
pub fn run_moments_rows<R: crate::rows::RunRows + ?Sized>(
    rows: &R,
) -> std::result::Result<Vec<ViewMoment>, R::Error> {
    let mut times: Vec<f64> = Vec::with_capacity(rows.len());
    rows.visit(&mut |c, _| times.push(c.t_s))?;
    Ok(rows
        .pick(&subsample(&times))?
        .iter()
        .map(|(c, _)| moment_of(c))
        .collect())
}

fn moment_of(c: &flexpath_rt::sim::CycleLog) -> ViewMoment {
    ViewMoment {
        t_s: c.t_s,
        q: c.q,
        s_s: c.s_s,
        offset_m: c.offset_m,
        force_n: if c.force_true_n.is_finite() {
            c.force_true_n
        } else {
            c.force_n
        },
        surface_m: c.surface_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_three_notice_is_found_and_the_library_has_no_script_end() {
        assert!(THREE_JS.starts_with(THREE_NOTICE));
        assert!(!THREE_JS.contains("</script"));
        assert!(TEMPLATE.contains("__THREE__") && TEMPLATE.contains("__DATA__"));
    }

    #[test]
    fn subsampling_keeps_the_ends_and_the_rate() {
        let t: Vec<f64> = (0..=1000).map(|i| i as f64 * 0.001).collect();
        let k = subsample(&t);
        assert_eq!(k.first(), Some(&0));
        assert_eq!(k.last(), Some(&1000));
        assert_eq!(k.len(), 51);
    }
}
