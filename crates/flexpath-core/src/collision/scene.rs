//! Scene files: the objects around the robot, in the robot's base frame, metres.
//!
//! ```toml
//! [[object]]
//! name = "bed"
//! shape = "box"             # box | sphere | capsule | cylinder | halfspace | convex | mesh
//! center = [0.6, 0.0, -0.07]
//! half_extents = [0.3, 0.5, 0.05]
//! rpy = [0.0, 0.0, 0.0]     # optional, radians (box, cylinder, convex)
//! touch = false             # optional: the tool's contact part may touch it (the patient)
//! ignore_links = [0, 1]     # optional: links never checked against it (a mounting surface)
//! ```
//!
//! `sphere`: `center`, `radius`; `capsule`: `a`, `b`, `radius`; `cylinder`: `center`, `axis`,
//! `half_length`, `radius`; `halfspace`: `normal`, `offset` (the solid is `normal . x <=
//! offset`); `convex`: `points` (their hull; optional `center` and `rpy` place them); `mesh`:
//! `file` (STL, binary or ASCII, or OBJ; relative to the scene file) or inline `vertices` and
//! `triangles`, placed by the optional `scale`, `rpy`, then `center` (see [`super::mesh`]: a
//! closed mesh is a solid, any other a surface). Every error names the file, the object and
//! the field; unknown fields are errors. What a mesh's cleaning changed or found is in
//! [`Scene::warnings`].

use std::sync::Arc;

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::geometry::{box_corners, cylinder_prism, Polytope};
use super::mesh::{self, MeshShape};

type V3 = Vector3<f64>;

/// One object's shape, as written in the file (the canonical form kept in plan files).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case")]
pub enum ShapeSpec {
    /// An oriented box.
    Box {
        /// Centre, metres.
        center: [f64; 3],
        /// Half side lengths, metres.
        half_extents: [f64; 3],
        /// Roll, pitch, yaw (extrinsic x, y, z), radians.
        rpy: [f64; 3],
    },
    /// A ball.
    Sphere {
        /// Centre, metres.
        center: [f64; 3],
        /// Radius, metres.
        radius: f64,
    },
    /// The points within `radius` of the segment `a`-`b`.
    Capsule {
        /// First end, metres.
        a: [f64; 3],
        /// Second end, metres.
        b: [f64; 3],
        /// Radius, metres.
        radius: f64,
    },
    /// A solid cylinder (planned against as the 16-sided prism around it).
    Cylinder {
        /// Centre, metres.
        center: [f64; 3],
        /// Axis direction (any length > 0), before `rpy`.
        axis: [f64; 3],
        /// Half length along the axis, metres.
        half_length: f64,
        /// Radius, metres.
        radius: f64,
        /// Rotation applied to the axis, radians.
        rpy: [f64; 3],
    },
    /// The solid `normal . x <= offset`.
    Halfspace {
        /// Outward normal (any length > 0; normalised).
        normal: [f64; 3],
        /// Offset along the unit normal, metres.
        offset: f64,
    },
    /// The convex hull of points (placed by `rpy`, then `center`).
    Convex {
        /// The points, metres.
        points: Vec<[f64; 3]>,
        /// Translation applied after the rotation, metres.
        center: [f64; 3],
        /// Rotation, radians.
        rpy: [f64; 3],
    },
    /// A triangle mesh, kept placed (in the base frame, metres) and cleaned
    /// ([`mesh::clean`]): what the planner and the verifier both read.
    Mesh {
        /// The file it was read from, as the scene file names it (empty: given inline).
        file: String,
        /// Vertices, metres.
        vertices: Vec<[f64; 3]>,
        /// Triangles (indices into `vertices`).
        triangles: Vec<[u32; 3]>,
    },
}

/// One object of a scene file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectSpec {
    /// Name (unique in the scene).
    pub name: String,
    /// The shape.
    #[serde(flatten)]
    pub shape: ShapeSpec,
    /// The tool's contact part may touch this object.
    pub touch: bool,
    /// Links (0..=8, 8 = the tool) never checked against this object.
    pub ignore_links: Vec<u8>,
}

/// A scene file's content.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    /// The objects.
    pub object: Vec<ObjectSpec>,
}

/// Why a scene file cannot be used: names the file, the object and the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("scene {file}: {place}: {reason}")]
pub struct SceneError {
    /// The file (or `"<scene>"`).
    pub file: String,
    /// `object 2 ("bed"), field half_extents`, or the parser's location.
    pub place: String,
    /// What is wrong.
    pub reason: String,
}

/// A validated scene, with each object's shape prepared for distance queries.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    spec: SceneSpec,
    pub(crate) objects: Vec<Object>,
    checksum: u32,
    warnings: Vec<String>,
}

/// A prepared object.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Object {
    pub(crate) name: String,
    pub(crate) touch: bool,
    /// Bit `l` set: link `l` is not checked against it.
    pub(crate) ignore_mask: u16,
    pub(crate) shape: Shape,
    /// A ball enclosing the object (`radius` infinite for a half-space).
    pub(crate) bound_center: V3,
    pub(crate) bound_radius: f64,
}

/// A shape prepared for the planner's distances.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Shape {
    Sphere { c: V3, r: f64 },
    Capsule { a: V3, b: V3, r: f64 },
    Halfspace { n: V3, h: f64 },
    Poly(Box<Polytope>),
    Mesh(Arc<MeshShape>),
}

fn rotation(rpy: &[f64; 3]) -> Matrix3<f64> {
    Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).into_inner()
}

struct Ctx<'a> {
    file: &'a str,
}

impl Ctx<'_> {
    fn err(&self, place: impl Into<String>, reason: impl Into<String>) -> SceneError {
        SceneError {
            file: self.file.to_string(),
            place: place.into(),
            reason: reason.into(),
        }
    }
}

impl Scene {
    /// Reads a scene file's text; `file` names it in errors. TOML, or JSON when the text
    /// starts with `{`.
    ///
    /// # Errors
    /// [`SceneError`] naming the object and field.
    pub fn parse(text: &str, file: &str) -> Result<Self, SceneError> {
        let cx = Ctx { file };
        let value: Value = if text.trim_start().starts_with('{') {
            serde_json::from_str(text).map_err(|e| cx.err("JSON", e.to_string()))?
        } else {
            toml::from_str(text).map_err(|e| cx.err("TOML", e.to_string()))?
        };
        let spec = spec_from_value(&cx, &value)?;
        Self::from_spec(spec, file)
    }

    /// Validates a spec (as stored in a plan file).
    ///
    /// # Errors
    /// [`SceneError`] naming the object and field.
    pub fn from_spec(mut spec: SceneSpec, file: &str) -> Result<Self, SceneError> {
        let cx = Ctx { file };
        let mut objects = Vec::with_capacity(spec.object.len());
        let mut warnings = Vec::new();
        for i in 0..spec.object.len() {
            // A mesh is cleaned here, once (a scene file's as read, a plan file's again:
            // idempotent), and the spec keeps the cleaned one, so that the verifier reads what
            // the planner uses.
            let mut mesh_shape = None;
            let o_place = format!("object {} (\"{}\")", i + 1, spec.object[i].name);
            if let ShapeSpec::Mesh {
                vertices,
                triangles,
                file,
            } = &mut spec.object[i].shape
            {
                let (field, from) = if file.is_empty() {
                    ("triangles", String::new())
                } else {
                    ("file", format!(", {file}"))
                };
                let c = mesh::clean(vertices, triangles)
                    .map_err(|r| cx.err(format!("{o_place}, field {field}"), r))?;
                warnings.extend(c.notes.iter().map(|n| format!("{o_place}{from}: {n}")));
                mesh_shape = Some(Shape::Mesh(Arc::new(MeshShape::new(&c))));
                *vertices = c.vertices;
                *triangles = c.triangles;
            }
            let o = &spec.object[i];
            let place = |field: &str| format!("object {} (\"{}\"), field {field}", i + 1, o.name);
            if spec.object[..i].iter().any(|p| p.name == o.name) {
                return Err(cx.err(place("name"), "two objects have this name"));
            }
            let mut ignore_mask = 0u16;
            for &l in &o.ignore_links {
                if l > 8 {
                    return Err(cx.err(
                        place("ignore_links"),
                        format!("{l}: links are 0..=8 (8 = the tool)"),
                    ));
                }
                ignore_mask |= 1 << l;
            }
            let shape = match mesh_shape {
                Some(m) => m,
                None => prepare(&o.shape).map_err(|(f, r)| cx.err(place(f), r))?,
            };
            let (bound_center, bound_radius) = bound(&shape);
            objects.push(Object {
                name: o.name.clone(),
                touch: o.touch,
                ignore_mask,
                shape,
                bound_center,
                bound_radius,
            });
        }
        let canonical = serde_json::to_vec(&spec).unwrap_or_default();
        Ok(Self {
            checksum: crc32fast::hash(&canonical),
            spec,
            objects,
            warnings,
        })
    }

    /// What reading and cleaning the scene's meshes changed or found (dropped triangles, an
    /// open surface, millimetres?), each naming its object. Empty without meshes.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// The scene as parsed (what plan files keep).
    pub fn spec(&self) -> &SceneSpec {
        &self.spec
    }

    /// CRC-32 of the canonical JSON of the spec: two scenes with the same objects have the
    /// same checksum whatever their file's formatting.
    pub fn checksum(&self) -> u32 {
        self.checksum
    }

    /// Number of objects.
    pub fn len(&self) -> usize {
        self.objects.len()
    }

    /// Whether there are no objects.
    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }

    /// The objects' names.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.objects.iter().map(|o| o.name.as_str())
    }
}

fn check_vec(v: &[f64; 3], field: &'static str) -> Result<V3, (&'static str, String)> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(V3::from(*v))
    } else {
        Err((field, format!("{v:?} must be finite")))
    }
}

fn check_pos(x: f64, field: &'static str) -> Result<f64, (&'static str, String)> {
    if x.is_finite() && x > 0.0 {
        Ok(x)
    } else {
        Err((field, format!("{x} must be finite and positive")))
    }
}

fn check_dir(v: &[f64; 3], field: &'static str) -> Result<V3, (&'static str, String)> {
    let d = check_vec(v, field)?;
    if d.norm() < 1e-9 {
        return Err((field, format!("{v:?} must not be zero")));
    }
    Ok(d.normalize())
}

fn prepare(s: &ShapeSpec) -> Result<Shape, (&'static str, String)> {
    Ok(match s {
        ShapeSpec::Box {
            center,
            half_extents,
            rpy,
        } => {
            let c = check_vec(center, "center")?;
            let h = check_vec(half_extents, "half_extents")?;
            if h.iter().any(|&x| x <= 0.0) {
                return Err(("half_extents", format!("{half_extents:?} must be positive")));
            }
            check_vec(rpy, "rpy")?;
            let corners = box_corners(&c, &rotation(rpy), &h);
            Shape::Poly(Box::new(
                Polytope::hull(&corners).map_err(|e| ("half_extents", e.to_string()))?,
            ))
        }
        ShapeSpec::Sphere { center, radius } => Shape::Sphere {
            c: check_vec(center, "center")?,
            r: check_pos(*radius, "radius")?,
        },
        ShapeSpec::Capsule { a, b, radius } => Shape::Capsule {
            a: check_vec(a, "a")?,
            b: check_vec(b, "b")?,
            r: check_pos(*radius, "radius")?,
        },
        ShapeSpec::Cylinder {
            center,
            axis,
            half_length,
            radius,
            rpy,
        } => {
            let c = check_vec(center, "center")?;
            check_vec(rpy, "rpy")?;
            let axis = rotation(rpy) * check_dir(axis, "axis")?;
            let hl = check_pos(*half_length, "half_length")?;
            let r = check_pos(*radius, "radius")?;
            Shape::Poly(Box::new(
                Polytope::hull(&cylinder_prism(&c, &axis, hl, r))
                    .map_err(|e| ("radius", e.to_string()))?,
            ))
        }
        ShapeSpec::Halfspace { normal, offset } => {
            let n = check_dir(normal, "normal")?;
            if !offset.is_finite() {
                return Err(("offset", format!("{offset} must be finite")));
            }
            Shape::Halfspace { n, h: *offset }
        }
        ShapeSpec::Convex {
            points,
            center,
            rpy,
        } => {
            let c = check_vec(center, "center")?;
            check_vec(rpy, "rpy")?;
            let r = rotation(rpy);
            let mut pts = Vec::with_capacity(points.len());
            for p in points {
                pts.push(c + r * check_vec(p, "points")?);
            }
            Shape::Poly(Box::new(
                Polytope::hull(&pts).map_err(|e| ("points", e.to_string()))?,
            ))
        }
        // Prepared in `Scene::from_spec` (it cleans the mesh first).
        ShapeSpec::Mesh { .. } => return Err(("triangles", "not prepared".into())),
    })
}

fn bound(s: &Shape) -> (V3, f64) {
    match s {
        Shape::Sphere { c, r } => (*c, *r),
        Shape::Capsule { a, b, r } => ((a + b) * 0.5, (b - a).norm() * 0.5 + r),
        Shape::Halfspace { .. } => (V3::zeros(), f64::INFINITY),
        Shape::Mesh(m) => {
            let (lo, hi) = m.aabb();
            ((lo + hi) * 0.5, (hi - lo).norm() * 0.5)
        }
        Shape::Poly(p) => {
            let n = p.vertices.len() as f64;
            let c = p.vertices.iter().sum::<V3>() / n;
            let r = p
                .vertices
                .iter()
                .map(|v| (v - c).norm())
                .fold(0.0, f64::max);
            (c, r)
        }
    }
}

/// The fields each shape takes (beyond `name`, `shape`, `touch`, `ignore_links`).
fn shape_fields(shape: &str) -> Option<(&'static [&'static str], &'static [&'static str])> {
    // (required, optional)
    Some(match shape {
        "box" => (&["center", "half_extents"], &["rpy"]),
        "sphere" => (&["center", "radius"], &[]),
        "capsule" => (&["a", "b", "radius"], &[]),
        "cylinder" => (&["center", "axis", "half_length", "radius"], &["rpy"]),
        "halfspace" => (&["normal", "offset"], &[]),
        "convex" => (&["points"], &["center", "rpy"]),
        "mesh" => (
            &[],
            &["file", "vertices", "triangles", "scale", "center", "rpy"],
        ),
        _ => return None,
    })
}

fn spec_from_value(cx: &Ctx<'_>, value: &Value) -> Result<SceneSpec, SceneError> {
    let Some(top) = value.as_object() else {
        return Err(cx.err("top level", "must be a table with an `object` list"));
    };
    if let Some(k) = top.keys().find(|k| *k != "object") {
        return Err(cx.err(
            "top level",
            format!("unknown key `{k}` (a scene has only [[object]] entries)"),
        ));
    }
    let Some(list) = top.get("object") else {
        return Ok(SceneSpec::default());
    };
    let Some(list) = list.as_array() else {
        return Err(cx.err("object", "must be a list of tables ([[object]])"));
    };
    let mut objects = Vec::with_capacity(list.len());
    for (i, o) in list.iter().enumerate() {
        let Some(map) = o.as_object() else {
            return Err(cx.err(format!("object {}", i + 1), "must be a table"));
        };
        let name = match map.get("name") {
            Some(Value::String(s)) if !s.trim().is_empty() => s.clone(),
            Some(_) => {
                return Err(cx.err(
                    format!("object {}, field name", i + 1),
                    "must be a non-empty string",
                ))
            }
            None => return Err(cx.err(format!("object {}", i + 1), "missing field `name`")),
        };
        let place = |field: &str| format!("object {} (\"{name}\"), field {field}", i + 1);
        let shape = match map.get("shape") {
            Some(Value::String(s)) => s.clone(),
            Some(_) => return Err(cx.err(place("shape"), "must be a string")),
            None => {
                return Err(cx.err(
                    place("shape"),
                    "missing (box | sphere | capsule | cylinder | halfspace | convex | mesh)",
                ))
            }
        };
        let Some((required, optional)) = shape_fields(&shape) else {
            return Err(cx.err(
                place("shape"),
                format!("unknown shape `{shape}` (box | sphere | capsule | cylinder | halfspace | convex | mesh)"),
            ));
        };
        for k in map.keys() {
            let known = ["name", "shape", "touch", "ignore_links"].contains(&k.as_str())
                || required.contains(&k.as_str())
                || optional.contains(&k.as_str());
            if !known {
                let mut all: Vec<&str> = required.iter().chain(optional).copied().collect();
                all.extend(["touch", "ignore_links"]);
                return Err(cx.err(
                    place(k),
                    format!(
                        "unknown field for a {shape} (its fields: {})",
                        all.join(", ")
                    ),
                ));
            }
        }
        for k in required {
            if !map.contains_key(*k) {
                return Err(cx.err(
                    place(k),
                    format!("missing (a {shape} needs {})", required.join(", ")),
                ));
            }
        }
        let num = |k: &str| -> Result<f64, SceneError> {
            map.get(k)
                .and_then(Value::as_f64)
                .ok_or_else(|| cx.err(place(k), "must be a number"))
        };
        let vec3 = |k: &str| -> Result<[f64; 3], SceneError> {
            let bad = || cx.err(place(k), "must be a list of 3 numbers");
            let a = map.get(k).and_then(Value::as_array).ok_or_else(bad)?;
            if a.len() != 3 {
                return Err(bad());
            }
            let mut out = [0.0; 3];
            for (o, v) in out.iter_mut().zip(a) {
                *o = v.as_f64().ok_or_else(bad)?;
            }
            Ok(out)
        };
        let opt3 = |k: &str| -> Result<[f64; 3], SceneError> {
            if map.contains_key(k) {
                vec3(k)
            } else {
                Ok([0.0; 3])
            }
        };
        let touch = match map.get("touch") {
            None => false,
            Some(Value::Bool(b)) => *b,
            Some(_) => return Err(cx.err(place("touch"), "must be true or false")),
        };
        let ignore_links = match map.get("ignore_links") {
            None => Vec::new(),
            Some(Value::Array(a)) => {
                let mut out = Vec::with_capacity(a.len());
                for v in a {
                    match v.as_u64() {
                        Some(l) if l <= 8 => out.push(l as u8),
                        _ => {
                            return Err(cx.err(
                                place("ignore_links"),
                                format!("{v} is not a link number 0..=8 (8 = the tool)"),
                            ))
                        }
                    }
                }
                out
            }
            Some(_) => return Err(cx.err(place("ignore_links"), "must be a list of link numbers")),
        };
        let shape = match shape.as_str() {
            "box" => ShapeSpec::Box {
                center: vec3("center")?,
                half_extents: vec3("half_extents")?,
                rpy: opt3("rpy")?,
            },
            "sphere" => ShapeSpec::Sphere {
                center: vec3("center")?,
                radius: num("radius")?,
            },
            "capsule" => ShapeSpec::Capsule {
                a: vec3("a")?,
                b: vec3("b")?,
                radius: num("radius")?,
            },
            "cylinder" => ShapeSpec::Cylinder {
                center: vec3("center")?,
                axis: vec3("axis")?,
                half_length: num("half_length")?,
                radius: num("radius")?,
                rpy: opt3("rpy")?,
            },
            "halfspace" => ShapeSpec::Halfspace {
                normal: vec3("normal")?,
                offset: num("offset")?,
            },
            "mesh" => {
                let scale = if map.contains_key("scale") {
                    num("scale")?
                } else {
                    1.0
                };
                if !(scale.is_finite() && scale > 0.0) {
                    return Err(cx.err(
                        place("scale"),
                        format!("{scale} must be finite and positive"),
                    ));
                }
                let (center, rpy) = (opt3("center")?, opt3("rpy")?);
                for (k, v) in [("center", center), ("rpy", rpy)] {
                    if !v.iter().all(|x| x.is_finite()) {
                        return Err(cx.err(place(k), format!("{v:?} must be finite")));
                    }
                }
                let (file, raw) =
                    match (
                        map.get("file"),
                        map.contains_key("vertices") || map.contains_key("triangles"),
                    ) {
                        (Some(_), true) => {
                            return Err(cx.err(
                                place("file"),
                                "give either `file` or inline `vertices` and `triangles`, not both",
                            ))
                        }
                        (None, false) => return Err(cx.err(
                            place("file"),
                            "missing (a mesh needs `file`, or inline `vertices` and `triangles`)",
                        )),
                        (Some(Value::String(f)), false) => (
                            f.clone(),
                            read_mesh_file(cx, f).map_err(|r| cx.err(place("file"), r))?,
                        ),
                        (Some(_), false) => {
                            return Err(cx.err(
                                place("file"),
                                "must be a string (a path relative to the scene file)",
                            ))
                        }
                        (None, true) => (
                            String::new(),
                            inline_mesh(map).map_err(|(k, r)| cx.err(place(k), r))?,
                        ),
                    };
                let r = rotation(&rpy);
                let c = V3::from(center);
                let placed: Vec<[f64; 3]> = raw
                    .vertices
                    .iter()
                    .map(|p| (c + r * (V3::from(*p) * scale)).into())
                    .collect();
                // Cleaned (and checked) in `Scene::from_spec`.
                ShapeSpec::Mesh {
                    file,
                    vertices: placed,
                    triangles: raw.triangles,
                }
            }
            _ => {
                let bad = || cx.err(place("points"), "must be a list of [x, y, z] points");
                let a = map
                    .get("points")
                    .and_then(Value::as_array)
                    .ok_or_else(bad)?;
                let mut points = Vec::with_capacity(a.len());
                for p in a {
                    let p = p.as_array().filter(|p| p.len() == 3).ok_or_else(bad)?;
                    let mut out = [0.0; 3];
                    for (o, v) in out.iter_mut().zip(p) {
                        *o = v.as_f64().ok_or_else(bad)?;
                    }
                    points.push(out);
                }
                ShapeSpec::Convex {
                    points,
                    center: opt3("center")?,
                    rpy: opt3("rpy")?,
                }
            }
        };
        objects.push(ObjectSpec {
            name,
            shape,
            touch,
            ignore_links,
        });
    }
    Ok(SceneSpec { object: objects })
}

/// Reads a mesh file named in a scene file (relative to the scene file's folder).
fn read_mesh_file(cx: &Ctx<'_>, name: &str) -> Result<mesh::RawMesh, String> {
    let base = std::path::Path::new(cx.file)
        .parent()
        .unwrap_or(std::path::Path::new(""));
    let path = base.join(name);
    let shown = path.display();
    let meta = std::fs::metadata(&path).map_err(|e| format!("cannot read {shown}: {e}"))?;
    if !meta.is_file() {
        return Err(format!("{shown} is not a regular file"));
    }
    if meta.len() > mesh::MAX_FILE_BYTES {
        return Err(format!(
            "{shown} has {} bytes: at most {} (decimate the scan first)",
            meta.len(),
            mesh::MAX_FILE_BYTES
        ));
    }
    let bytes = std::fs::read(&path).map_err(|e| format!("cannot read {shown}: {e}"))?;
    mesh::read_mesh(&bytes, name).map_err(|e| format!("{shown}: {e}"))
}

/// An inline mesh: `vertices` (lists of 3 numbers) and `triangles` (lists of 3 indices).
fn inline_mesh(
    map: &serde_json::Map<String, Value>,
) -> Result<mesh::RawMesh, (&'static str, String)> {
    let list = |k: &'static str| -> Result<&Vec<Value>, (&'static str, String)> {
        map.get(k).and_then(Value::as_array).ok_or((
            k,
            "missing or not a list (an inline mesh needs vertices and triangles)".into(),
        ))
    };
    let mut out = mesh::RawMesh::default();
    for (x, v) in list("vertices")?.iter().enumerate() {
        let p = v
            .as_array()
            .filter(|p| p.len() == 3)
            .and_then(|p| Some([p[0].as_f64()?, p[1].as_f64()?, p[2].as_f64()?]))
            .ok_or(("vertices", format!("vertex {} must be [x, y, z]", x + 1)))?;
        out.vertices.push(p);
    }
    for (x, t) in list("triangles")?.iter().enumerate() {
        let tri = t
            .as_array()
            .filter(|p| p.len() == 3)
            .and_then(|p| {
                let i = |v: &Value| v.as_u64().and_then(|i| u32::try_from(i).ok());
                Some([i(&p[0])?, i(&p[1])?, i(&p[2])?])
            })
            .ok_or((
                "triangles",
                format!("triangle {} must be 3 vertex indices (from 0)", x + 1),
            ))?;
        out.triangles.push(tri);
    }
    if out.triangles.is_empty() {
        return Err(("triangles", "no triangles".into()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const BED: &str = r#"
[[object]]
name = "bed"
shape = "box"
center = [0.6, 0.0, -0.07]
half_extents = [0.3, 0.5, 0.05]

[[object]]
name = "lamp"
shape = "cylinder"
center = [0.0, 0.6, 0.5]
axis = [0, 0, 1]
half_length = 0.5
radius = 0.05
"#;

    #[test]
    fn parses_and_round_trips_through_json() {
        let s = Scene::parse(BED, "bed.toml").unwrap();
        assert_eq!(s.len(), 2);
        let json = serde_json::to_string(s.spec()).unwrap();
        let back: SceneSpec = serde_json::from_str(&json).unwrap();
        let s2 = Scene::from_spec(back, "plan").unwrap();
        assert_eq!(s2.checksum(), s.checksum());
    }

    #[test]
    fn errors_name_the_file_object_and_field() {
        let cases = [
            (
                BED.replace(
                    "half_extents = [0.3, 0.5, 0.05]",
                    "half_extents = [0.3, 0.5]",
                ),
                "object 1 (\"bed\"), field half_extents",
            ),
            (
                BED.replace("radius = 0.05", "radius = -0.05"),
                "object 2 (\"lamp\"), field radius",
            ),
            (
                BED.replace("radius = 0.05", "radius = 0.05\ncolour = 3"),
                "object 2 (\"lamp\"), field colour",
            ),
            (
                BED.replace("shape = \"box\"", "shape = \"cone\""),
                "object 1 (\"bed\"), field shape",
            ),
            (
                BED.replace("axis = [0, 0, 1]", "axis = [0, 0, 0]"),
                "object 2 (\"lamp\"), field axis",
            ),
            (
                BED.replace("name = \"lamp\"", "name = \"bed\""),
                "object 2 (\"bed\"), field name",
            ),
            (
                BED.replace("center = [0.6, 0.0, -0.07]\n", ""),
                "object 1 (\"bed\"), field center",
            ),
            (
                BED.replace("[0.6, 0.0, -0.07]", "[0.6, nan, -0.07]"),
                "object 1 (\"bed\"), field center",
            ),
        ];
        for (text, place) in cases {
            let e = Scene::parse(&text, "s.toml").unwrap_err();
            assert_eq!(e.file, "s.toml");
            assert_eq!(e.place, place, "{e}");
        }
        let flat = "[[object]]\nname = \"p\"\nshape = \"convex\"\npoints = [[0,0,0],[1,0,0],[0,1,0],[1,1,0]]\n";
        let e = Scene::parse(flat, "s.toml").unwrap_err();
        assert!(e.to_string().contains("coplanar"), "{e}");
    }

    const TETRA: &str = "[[object]]\nname = \"t\"\nshape = \"mesh\"\nvertices = [[0,0,0],[1,0,0],[0,1,0],[0,0,1]]\ntriangles = [[0,2,1],[0,1,3],[0,3,2],[1,2,3]]\n";

    #[test]
    fn meshes_parse_inline_and_from_files_and_keep_their_placed_cleaned_triangles() {
        let s = Scene::parse(TETRA, "s.toml").unwrap();
        assert!(s.warnings().is_empty(), "{:?}", s.warnings());
        // Placed: scale, then rpy, then center.
        let placed = TETRA.replace(
            "shape = \"mesh\"\n",
            "shape = \"mesh\"\nscale = 0.5\ncenter = [1, 2, 3]\n",
        );
        let p = Scene::parse(&placed, "s.toml").unwrap();
        let ShapeSpec::Mesh { vertices, .. } = &p.spec().object[0].shape else {
            panic!()
        };
        assert_eq!(vertices[1], [1.5, 2.0, 3.0]);
        // The spec round-trips (what plan files keep) with the same checksum.
        let json = serde_json::to_string(p.spec()).unwrap();
        let back = Scene::from_spec(serde_json::from_str(&json).unwrap(), "plan").unwrap();
        assert_eq!(back.checksum(), p.checksum());
        // From a file beside the scene file.
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("t.obj"),
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\n",
        )
        .unwrap();
        let scene_file = dir.path().join("scene.toml");
        let text = "[[object]]\nname = \"open\"\nshape = \"mesh\"\nfile = \"t.obj\"\n";
        let f = Scene::parse(text, &scene_file.display().to_string()).unwrap();
        assert!(
            f.warnings()
                .iter()
                .any(|w| w.contains("object 1 (\"open\"), t.obj: open surface")),
            "{:?}",
            f.warnings()
        );
        let ShapeSpec::Mesh { file, .. } = &f.spec().object[0].shape else {
            panic!()
        };
        assert_eq!(file, "t.obj");
    }

    #[test]
    fn bad_meshes_name_the_object_the_field_and_the_reason() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("empty.stl"), b"solid x\nendsolid x\n").unwrap();
        let scene_file = dir.path().join("scene.toml").display().to_string();
        let file_obj =
            |f: &str| format!("[[object]]\nname = \"body\"\nshape = \"mesh\"\nfile = \"{f}\"\n");
        let cases = [
            (file_obj("missing.stl"), "field file", "missing.stl"),
            (file_obj("empty.stl"), "field file", "no triangles"),
            (file_obj("."), "field file", "not a regular file"),
            (file_obj("body.ply"), "field file", "cannot read"),
            (
                TETRA.replace("[1,2,3]]", "[1,2,9]]"),
                "field triangles",
                "refers to vertex 10",
            ),
            (
                TETRA.replace("shape = \"mesh\"\n", "shape = \"mesh\"\nfile = \"x.stl\"\n"),
                "field file",
                "not both",
            ),
            (
                TETRA.replace("shape = \"mesh\"\n", "shape = \"mesh\"\nscale = -1\n"),
                "field scale",
                "positive",
            ),
            (
                "[[object]]\nname = \"body\"\nshape = \"mesh\"\n".into(),
                "field file",
                "missing",
            ),
            (
                TETRA.replace("[0,0,1]]", "[0,0]]"),
                "field vertices",
                "vertex 4",
            ),
        ];
        for (text, field, reason) in cases {
            let e = Scene::parse(&text, &scene_file).unwrap_err();
            assert!(e.place.contains(field), "{e}");
            assert!(e.to_string().contains(reason), "{e} (wanted {reason})");
        }
    }
}
