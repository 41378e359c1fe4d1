//! Scene files: the objects around the robot, in the robot's base frame, metres.
//!
//! ```toml
//! [[object]]
//! name = "bed"
//! shape = "box"             # box | sphere | capsule | cylinder | halfspace | convex
//! center = [0.6, 0.0, -0.07]
//! half_extents = [0.3, 0.5, 0.05]
//! rpy = [0.0, 0.0, 0.0]     # optional, radians (box, cylinder, convex)
//! touch = false             # optional: the tool's contact part may touch it (the patient)
//! ignore_links = [0, 1]     # optional: links never checked against it (a mounting surface)
//! ```
//!
//! `sphere`: `center`, `radius`; `capsule`: `a`, `b`, `radius`; `cylinder`: `center`, `axis`,
//! `half_length`, `radius`; `halfspace`: `normal`, `offset` (the solid is `normal . x <=
//! offset`); `convex`: `points` (their hull; optional `center` and `rpy` place them). Every
//! error names the file, the object and the field; unknown fields are errors.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::geometry::{box_corners, cylinder_prism, Polytope};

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
    pub fn from_spec(spec: SceneSpec, file: &str) -> Result<Self, SceneError> {
        let cx = Ctx { file };
        let mut objects = Vec::with_capacity(spec.object.len());
        for (i, o) in spec.object.iter().enumerate() {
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
            let shape = prepare(&o.shape).map_err(|(f, r)| cx.err(place(f), r))?;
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
        })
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
    })
}

fn bound(s: &Shape) -> (V3, f64) {
    match s {
        Shape::Sphere { c, r } => (*c, *r),
        Shape::Capsule { a, b, r } => ((a + b) * 0.5, (b - a).norm() * 0.5 + r),
        Shape::Halfspace { .. } => (V3::zeros(), f64::INFINITY),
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
                    "missing (box | sphere | capsule | cylinder | halfspace | convex)",
                ))
            }
        };
        let Some((required, optional)) = shape_fields(&shape) else {
            return Err(cx.err(
                place("shape"),
                format!("unknown shape `{shape}` (box | sphere | capsule | cylinder | halfspace | convex; a mesh is not supported: model it as convex pieces)"),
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
                BED.replace("shape = \"box\"", "shape = \"mesh\""),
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
}
