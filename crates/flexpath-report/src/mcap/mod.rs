//! MCAP files with ROS 2 messages (profile `ros2`, every channel `ros2msg` + `cdr`): a plan's
//! zero-offset policy or a run, for Foxglove, rerun, `ros2 bag play` and rosbags.
//!
//! Frames come from flexpath's own forward kinematics, so no URDF is needed: `/tf` holds the
//! DH frames `<robot>_link1..7` (each relative to the one before, from `<robot>_link0`, the
//! robot base, in which the path and the scene are given), `/tf_static` the flange
//! (`<robot>_flange`, on link 7) and the tool (`<robot>_tool`, on the flange). Timestamps are
//! the run's own clock (seconds from the start; header stamps equal log times).
//!
//! | topic | type | what |
//! |---|---|---|
//! | `/joint_states` | `sensor_msgs/msg/JointState` | commanded joints (position, velocity), 1 kHz |
//! | `/joint_states/measured` | `sensor_msgs/msg/JointState` | measured joints (`flexpath run`) |
//! | `/tf`, `/tf_static` | `tf2_msgs/msg/TFMessage` | link frames; flange and tool |
//! | `/flexpath/pose/commanded` | `geometry_msgs/msg/PoseStamped` | the target frame of the commands |
//! | `/flexpath/pose/expected` | `geometry_msgs/msg/PoseStamped` | the offset path at the cycle's path time |
//! | `/flexpath/path`, `/flexpath/band/lower`, `/flexpath/band/upper` | `nav_msgs/msg/Path` | the nominal path and the planned band's ends |
//! | `/flexpath/offset` | `std_msgs/msg/Float64` | the requested offset, m |
//! | `/flexpath/force` | `geometry_msgs/msg/WrenchStamped` | force following: the normal force along the path normal (base frame), N |
//! | `/flexpath/force/normal`, `/flexpath/force/target` | `std_msgs/msg/Float64` | the same as a number, and its target |
//! | `/flexpath/surface` | `std_msgs/msg/Float64` | simulated tissue: where the skin is along the normal, m |
//! | `/flexpath/events` | `std_msgs/msg/String` | start, stop requests, faults, contact, the end |
//! | `/flexpath/markers` | `visualization_msgs/msg/MarkerArray` | the arm's and the tool's capsules (on their link frames), the scene |
//! | `/flexpath/plan/joint_trajectory` | `trajectory_msgs/msg/JointTrajectory` | a plan's zero-offset policy |
//!
//! The static topics (`/tf_static`, the paths, the markers, the trajectory) are written once at
//! the start, with transient-local QoS metadata so that `ros2 bag play` latches them.

pub mod cdr;
pub mod schema;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use flexpath_core::collision::scene::SceneSpec;
use flexpath_core::kinematics::{fk_frames, fk_tool};
use flexpath_core::path::PathSegment;
use flexpath_core::plan::{PlanHead, PlanSource};
use flexpath_core::{Joints, Pose, RobotModel, DOF};
use flexpath_rt::sim::RunResult;
use nalgebra::{Rotation3, Translation3, Vector3};

use self::cdr::{Cdr, Rgba};
use self::schema::Schema;
use crate::run::{csv_columns, csv_row, CycleError};
use crate::view::{robot_view, scene_objects, SceneObject};
use crate::{Error, Result};

/// QoS of a latched topic (transient local, depth 1) in the portable integer form that Humble
/// reads and Jazzy detects (MCAP.md section 2.1).
const LATCHED_QOS: &str = "- history: 1\n  depth: 1\n  reliability: 1\n  durability: 1\n  \
deadline:\n    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: 1\n  \
liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n  avoid_ros_namespace_conventions: false";

/// The columns of a run's log, as `sim.csv` and `run.csv` hold them (see
/// [`crate::run::write_csv`]): read back from a file or made from a run in memory, so that
/// both give the same MCAP.
#[derive(Debug, Clone, PartialEq)]
pub struct RunTable {
    columns: Vec<String>,
    values: Vec<f64>,
}

impl RunTable {
    /// The table of a run in memory (the values of `sim.csv`, unrounded).
    pub fn from_run(run: &RunResult, errors: &[CycleError]) -> Self {
        let Ok(table) = Self::from_rows(&crate::rows::InMemory::new(&run.log, errors));
        table
    }

    /// The table of a run's rows (held whole: 528 bytes a cycle).
    ///
    /// # Errors
    /// The rows could not be read.
    pub fn from_rows<R: crate::rows::RunRows + ?Sized>(
        rows: &R,
    ) -> std::result::Result<Self, R::Error> {
        let columns = csv_columns().into_iter().map(|(n, _)| n).collect();
        let mut values = Vec::with_capacity(rows.len() * crate::run::CSV_COLUMNS);
        rows.visit(&mut |c, e| csv_row(c, e, &mut values))?;
        Ok(Self { columns, values })
    }

    /// Parses a run's CSV log (`file` names it in errors). Every row must have every column,
    /// each a number (`nan` allowed).
    ///
    /// # Errors
    /// [`Error::Input`] naming the line and the column.
    pub fn from_csv_str(text: &str, file: &Path) -> Result<Self> {
        let mut lines = text.lines();
        let columns = csv_header(lines.next().unwrap_or(""), file)?;
        let mut values = Vec::new();
        let mut row = Vec::with_capacity(columns.len());
        for (n, line) in lines.enumerate() {
            if csv_line(line, n + 2, &columns, file, &mut row)? {
                values.extend_from_slice(&row);
            }
        }
        if values.is_empty() {
            return Err(csv_error(file, "no rows".into()));
        }
        Ok(Self { columns, values })
    }

    /// Rows (cycles).
    pub fn rows(&self) -> usize {
        self.values.len() / self.columns.len().max(1)
    }
}

fn csv_error(file: &Path, message: String) -> Error {
    Error::Input {
        path: file.to_path_buf(),
        message,
    }
}

/// The columns of a run log's header line, with the ones the MCAP file needs checked.
fn csv_header(line: &str, file: &Path) -> Result<Vec<String>> {
    let columns: Vec<String> = line.split(',').map(|s| s.trim().to_string()).collect();
    let has = |n: &str| columns.iter().any(|c| c == n);
    for need in ["t", "s", "offset_m", "x", "y", "z"] {
        if !has(need) {
            return Err(csv_error(file, format!("no column `{need}` in the header")));
        }
    }
    for j in 1..=DOF {
        if !has(&format!("q{j}")) {
            return Err(csv_error(file, format!("no column `q{j}` in the header")));
        }
    }
    Ok(columns)
}

/// Parses line `number` of a run log into `row` (one value per column); `false` for a blank
/// line.
fn csv_line(
    line: &str,
    number: usize,
    columns: &[String],
    file: &Path,
    row: &mut Vec<f64>,
) -> Result<bool> {
    if line.trim().is_empty() {
        return Ok(false);
    }
    row.clear();
    for (c, field) in line.split(',').enumerate() {
        let v: f64 = field.trim().parse().map_err(|_| {
            csv_error(
                file,
                format!(
                    "line {number}: column `{}` is not a number: {field:?}",
                    columns.get(c).map_or("?", String::as_str)
                ),
            )
        })?;
        row.push(v);
    }
    if row.len() != columns.len() {
        return Err(csv_error(
            file,
            format!(
                "line {number}: {} values, the header has {} columns",
                row.len(),
                columns.len()
            ),
        ));
    }
    Ok(true)
}

/// Something that happened in a run, for `/flexpath/events`.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// When, seconds from the start.
    pub t_s: f64,
    /// What, in words.
    pub text: String,
}

/// The events that a run's `summary.json` records: a stop's request, a fault, the end (how the
/// run ended and when it was at rest).
pub fn events_of_summary(summary: &serde_json::Value) -> Vec<Event> {
    let mut out = Vec::new();
    let stop = &summary["stop"];
    let reason = stop["reason"].as_str().unwrap_or("").to_string();
    if let Some(t) = stop["requested_at_s"].as_f64() {
        out.push(Event {
            t_s: t,
            text: format!("stop requested: {reason}"),
        });
    }
    if let Some(f) = summary["fault"].as_str() {
        let t = stop["requested_at_s"]
            .as_f64()
            .or_else(|| stop["at_rest_s"].as_f64())
            .unwrap_or(0.0);
        out.push(Event {
            t_s: t,
            text: format!("fault: {f}"),
        });
    }
    if let Some(t) = stop["at_rest_s"].as_f64() {
        let how = if summary["finished"].as_bool() == Some(true) {
            "finished".to_string()
        } else {
            format!(
                "stopped ({}): {reason}",
                stop["mode"].as_str().unwrap_or("?")
            )
        };
        out.push(Event {
            t_s: t,
            text: format!("at rest, {how}"),
        });
    }
    out
}

/// What a file describes the motion of: the robot, the plan (its path and band) and the scene
/// to draw.
#[derive(Debug, Clone, Copy)]
pub struct McapSource<'a> {
    /// The robot (its kinematics give every frame).
    pub model: &'a RobotModel,
    /// The plan: the path, its normal and the offset band.
    pub plan: &'a PlanHead,
    /// The scene's objects, drawn as markers.
    pub scene: Option<&'a SceneSpec>,
}

/// What was written.
#[derive(Debug, Clone, PartialEq)]
pub struct McapStats {
    /// The file.
    pub path: PathBuf,
    /// Its size, bytes.
    pub bytes: u64,
    /// Messages written.
    pub messages: u64,
    /// The topics, in the order their channels were added.
    pub topics: Vec<String>,
    /// The time span of the messages, seconds.
    pub duration_s: f64,
}

/// Frame and joint names of a robot (`panda_link3`, `panda_joint3`, ...).
#[derive(Debug, Clone)]
struct Names {
    base: String,
    links: [String; DOF],
    flange: String,
    tool: String,
    joints: [String; DOF],
}

impl Names {
    fn of(model: &RobotModel) -> Self {
        let r = model.name();
        let flange = format!("{r}_flange");
        let tool = format!("{r}_tool");
        Self {
            base: format!("{r}_link0"),
            links: std::array::from_fn(|i| format!("{r}_link{}", i + 1)),
            flange,
            tool,
            joints: std::array::from_fn(|i| format!("{r}_joint{}", i + 1)),
        }
    }

    /// Frame `k` of the collision model's numbering (0 the base, 1..7 the DH frames).
    fn link(&self, k: u8) -> &str {
        match k {
            0 => &self.base,
            k => &self.links[(usize::from(k) - 1).min(DOF - 1)],
        }
    }
}

/// Seconds to nanoseconds (negative times clamp to 0).
fn ns(t_s: f64) -> u64 {
    (t_s.max(0.0) * 1e9).round() as u64
}

/// The MCAP writer with its channels and one reusable message buffer.
struct Out {
    w: mcap::Writer<BufWriter<File>>,
    cdr: Cdr,
    channels: BTreeMap<&'static str, u16>,
    topics: Vec<String>,
    messages: u64,
    first_ns: Option<u64>,
    last_ns: u64,
    path: PathBuf,
}

impl Out {
    fn err(&self, e: impl std::fmt::Display) -> Error {
        Error::Mcap {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    fn create(path: &Path) -> Result<Self> {
        let file = File::create(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let w = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("flexpath ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .create(BufWriter::new(file))
            .map_err(|e| Error::Mcap {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        Ok(Self {
            w,
            cdr: Cdr::new(),
            channels: BTreeMap::new(),
            topics: Vec::new(),
            messages: 0,
            first_ns: None,
            last_ns: 0,
            path: path.to_path_buf(),
        })
    }

    /// Adds a channel (once per topic).
    fn channel(&mut self, topic: &'static str, schema: &Schema, latched: bool) -> Result<u16> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let sid = self
            .w
            .add_schema(schema.name, "ros2msg", schema.text().as_bytes())
            .map_err(|e| self.err(e))?;
        let mut meta = BTreeMap::new();
        if latched {
            meta.insert("offered_qos_profiles".to_string(), LATCHED_QOS.to_string());
        }
        let id = self
            .w
            .add_channel(sid, topic, "cdr", &meta)
            .map_err(|e| self.err(e))?;
        self.channels.insert(topic, id);
        self.topics.push(topic.to_string());
        Ok(id)
    }

    /// Writes the message in the buffer on `topic` at `t_ns`.
    fn send(
        &mut self,
        topic: &'static str,
        schema: &Schema,
        latched: bool,
        t_ns: u64,
    ) -> Result<()> {
        let channel_id = self.channel(topic, schema, latched)?;
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: u32::try_from(self.messages).unwrap_or(u32::MAX),
            log_time: t_ns,
            publish_time: t_ns,
        };
        if let Err(e) = self.w.write_to_known_channel(&header, self.cdr.bytes()) {
            return Err(self.err(e));
        }
        self.messages += 1;
        self.first_ns.get_or_insert(t_ns);
        self.last_ns = self.last_ns.max(t_ns);
        Ok(())
    }

    fn finish(mut self) -> Result<McapStats> {
        self.w.finish().map_err(|e| self.err(e))?;
        let path = self.path.clone();
        let span = self.last_ns - self.first_ns.unwrap_or(0);
        let (messages, topics) = (self.messages, std::mem::take(&mut self.topics));
        // Flush and close the file before its size is read.
        let inner = self.w.into_inner();
        let file = inner.into_inner().map_err(|e| Error::Io {
            path: path.clone(),
            source: e.into_error(),
        })?;
        file.sync_all().map_err(|source| Error::Io {
            path: path.clone(),
            source,
        })?;
        let bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
        Ok(McapStats {
            path,
            bytes,
            messages,
            topics,
            duration_s: span as f64 * 1e-9,
        })
    }
}

/// A pose from a rotation and a position.
fn pose_at(r: Rotation3<f64>, p: Vector3<f64>) -> Pose {
    Pose::from_parts(Translation3::from(p), r)
}

/// The expected pose of the target frame: `position` on the offset path, oriented as the path
/// is at path time `s_s`.
fn expected_pose(plan: &PlanHead, s_s: f64, offset_m: f64, position: Option<Vector3<f64>>) -> Pose {
    let n_seg = plan.path.len().saturating_sub(1).max(1);
    let x = (s_s / plan.grid.dt_s).clamp(0.0, n_seg as f64);
    let i = (x.floor() as usize).min(n_seg - 1);
    let seg = PathSegment::new(&plan.path, i);
    let p = seg.adjusted_pose(x - i as f64, offset_m);
    match position {
        Some(v) => pose_at(p.rotation, v),
        None => p,
    }
}

/// One moment of a motion.
#[derive(Debug, Clone, Copy)]
struct Moment {
    t_s: f64,
    q: Joints,
    qd: Option<Joints>,
    s_s: f64,
    offset_m: f64,
    /// The expected target position (the log's), else computed from the path.
    expected: Option<Vector3<f64>>,
}

/// The colours of the markers.
const ARM: Rgba = [0.93, 0.93, 0.93, 1.0];
const TOOL: Rgba = [0.35, 0.55, 0.85, 1.0];
const PROBE: Rgba = [0.95, 0.75, 0.2, 1.0];
const OBSTACLE: Rgba = [0.8, 0.35, 0.3, 0.6];
const TOUCHED: Rgba = [0.45, 0.75, 0.45, 0.6];

/// Marker types of `visualization_msgs/Marker`.
const SPHERE: i32 = 2;
const CYLINDER: i32 = 3;
const TRIANGLE_LIST: i32 = 11;

/// One marker (add, never expiring), in `frame`.
struct MarkerSpec<'a> {
    frame: &'a str,
    ns: &'a str,
    kind: i32,
    pose: Pose,
    scale: [f64; 3],
    color: Rgba,
    points: &'a [[f32; 3]],
}

fn marker(c: &mut Cdr, id: i32, m: &MarkerSpec<'_>) {
    c.header(0, m.frame)
        .string(m.ns)
        .i32(id)
        .i32(m.kind)
        .i32(0)
        .pose(&m.pose)
        .xyz(m.scale)
        .rgba(m.color)
        .time(0)
        .bool(true)
        .count(m.points.len());
    for p in m.points {
        c.xyz([f64::from(p[0]), f64::from(p[1]), f64::from(p[2])]);
    }
    // colors, texture_resource, texture (header, format, data), uv_coordinates, text,
    // mesh_resource, mesh_file (filename, data), mesh_use_embedded_materials.
    c.count(0)
        .string("")
        .header(0, "")
        .string("")
        .bytes_seq(&[])
        .count(0)
        .string("")
        .string("")
        .string("")
        .bytes_seq(&[])
        .bool(false);
}

/// A capsule as markers: a cylinder between the ends and a sphere at each.
fn capsule_markers<'a>(
    frame: &'a str,
    ns: &'a str,
    a: [f32; 3],
    b: [f32; 3],
    r: f32,
    color: Rgba,
) -> Vec<MarkerSpec<'a>> {
    let (va, vb) = (
        Vector3::new(f64::from(a[0]), f64::from(a[1]), f64::from(a[2])),
        Vector3::new(f64::from(b[0]), f64::from(b[1]), f64::from(b[2])),
    );
    let d = 2.0 * f64::from(r);
    let sphere = |c: Vector3<f64>| MarkerSpec {
        frame,
        ns,
        kind: SPHERE,
        pose: pose_at(Rotation3::identity(), c),
        scale: [d; 3],
        color,
        points: &[],
    };
    let mut out = vec![sphere(va)];
    let axis = vb - va;
    if axis.norm() > 1e-9 {
        let rot = Rotation3::rotation_between(&Vector3::z(), &axis).unwrap_or_else(|| {
            Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        out.push(MarkerSpec {
            frame,
            ns,
            kind: CYLINDER,
            pose: pose_at(rot, (va + vb) * 0.5),
            scale: [d, d, axis.norm()],
            color,
            points: &[],
        });
        out.push(sphere(vb));
    }
    out
}

/// Writes the start of every file: `/tf_static`, the markers, the path and its band.
fn write_static(out: &mut Out, src: &McapSource<'_>, names: &Names) -> Result<()> {
    let model = src.model;
    // /tf_static: the flange on link 7, the tool on the flange.
    let mut statics: Vec<(&str, &str, Pose)> = vec![(
        &names.links[DOF - 1],
        &names.flange,
        pose_at(
            Rotation3::identity(),
            Vector3::new(0.0, 0.0, model.flange_d_m()),
        ),
    )];
    if let Some(t) = model.flange_from_tool() {
        statics.push((&names.flange, &names.tool, *t));
    }
    let c = out.cdr.start();
    c.count(statics.len());
    for (parent, child, pose) in &statics {
        c.header(0, parent).string(child).pose(pose);
    }
    out.send("/tf_static", &schema::TF_MESSAGE, true, 0)?;

    // The markers: the arm's capsules on their links, the tool's on the flange, the scene.
    let rv = robot_view(model);
    let mut specs: Vec<MarkerSpec<'_>> = Vec::new();
    for cap in &rv.capsules {
        specs.extend(capsule_markers(
            names.link(cap.link),
            "arm",
            cap.a,
            cap.b,
            cap.r,
            ARM,
        ));
    }
    for part in &rv.tool {
        let color = if part.contact { PROBE } else { TOOL };
        specs.extend(capsule_markers(
            &names.flange,
            "tool",
            part.a,
            part.b,
            part.r,
            color,
        ));
    }
    let objects = src.scene.map(scene_objects).unwrap_or_default();
    let mut triangles: Vec<Vec<[f32; 3]>> = Vec::new();
    for o in &objects {
        if let SceneObject::Triangles { positions, .. } = o {
            triangles.push(
                positions
                    .chunks_exact(3)
                    .map(|p| [p[0], p[1], p[2]])
                    .collect(),
            );
        }
    }
    let mut tri = triangles.iter();
    for o in &objects {
        let color = |touch: bool| if touch { TOUCHED } else { OBSTACLE };
        match o {
            SceneObject::Sphere {
                touch,
                center,
                radius,
                ..
            } => specs.extend(capsule_markers(
                &names.base,
                "scene",
                *center,
                *center,
                *radius,
                color(*touch),
            )),
            SceneObject::Capsule {
                touch,
                a,
                b,
                radius,
                ..
            } => specs.extend(capsule_markers(
                &names.base,
                "scene",
                *a,
                *b,
                *radius,
                color(*touch),
            )),
            SceneObject::Cylinder {
                touch,
                a,
                b,
                radius,
                ..
            } => {
                let mut caps =
                    capsule_markers(&names.base, "scene", *a, *b, *radius, color(*touch));
                // Only the cylinder of the three (a cylinder has flat ends).
                caps.retain(|m| m.kind == CYLINDER);
                specs.extend(caps);
            }
            SceneObject::Triangles { touch, .. } => {
                if let Some(points) = tri.next() {
                    specs.push(MarkerSpec {
                        frame: &names.base,
                        ns: "scene",
                        kind: TRIANGLE_LIST,
                        pose: Pose::identity(),
                        scale: [1.0; 3],
                        color: color(*touch),
                        points,
                    });
                }
            }
        }
    }
    let c = out.cdr.start();
    c.count(specs.len());
    for (id, m) in specs.iter().enumerate() {
        marker(c, id as i32, m);
    }
    out.send("/flexpath/markers", &schema::MARKER_ARRAY, true, 0)?;

    // The nominal path and the band's ends.
    let step = (src.plan.path.len() / 2000).max(1);
    let grid = &src.plan.grid;
    for (topic, offset) in [
        ("/flexpath/path", 0.0),
        ("/flexpath/band/lower", grid.offset_min_m),
        ("/flexpath/band/upper", grid.offset_max_m),
    ] {
        let pts: Vec<&flexpath_core::path::PathPoint> =
            src.plan.path.iter().step_by(step).collect();
        let c = out.cdr.start();
        c.header(0, &names.base).count(pts.len());
        for p in pts {
            c.header(ns(p.t_s), &names.base).pose(&p.adjusted(offset));
        }
        out.send(topic, &schema::PATH, true, 0)?;
    }
    Ok(())
}

/// Writes one moment: joints, frames, poses, offset.
fn write_moment(out: &mut Out, src: &McapSource<'_>, names: &Names, m: &Moment) -> Result<()> {
    let t = ns(m.t_s);
    let c = out.cdr.start();
    c.header(t, "").strings(&names.joints).f64s(&m.q);
    match &m.qd {
        Some(v) => c.f64s(v),
        None => c.f64s(&[]),
    };
    c.f64s(&[]);
    out.send("/joint_states", &schema::JOINT_STATE, false, t)?;

    let frames = fk_frames(src.model, &m.q);
    let c = out.cdr.start();
    c.count(DOF);
    let mut parent = Pose::identity();
    for (i, child) in frames.base_from_link.iter().enumerate() {
        let rel = parent.inverse() * child;
        c.header(t, names.link(i as u8))
            .string(&names.links[i])
            .pose(&rel);
        parent = *child;
    }
    out.send("/tf", &schema::TF_MESSAGE, false, t)?;

    let commanded = fk_tool(src.model, &m.q);
    out.cdr.start().header(t, &names.base).pose(&commanded);
    out.send(
        "/flexpath/pose/commanded",
        &schema::POSE_STAMPED_MSG,
        false,
        t,
    )?;
    let expected = expected_pose(src.plan, m.s_s, m.offset_m, m.expected);
    out.cdr.start().header(t, &names.base).pose(&expected);
    out.send(
        "/flexpath/pose/expected",
        &schema::POSE_STAMPED_MSG,
        false,
        t,
    )?;

    out.cdr.start().f64(m.offset_m);
    out.send("/flexpath/offset", &schema::FLOAT64, false, t)
}

fn write_event(out: &mut Out, e: &Event) -> Result<()> {
    out.cdr.start().string(&e.text);
    out.send("/flexpath/events", &schema::STRING, false, ns(e.t_s))
}

/// Writes to a temporary file beside `path` and renames it into place only when complete, so
/// that a failure leaves no half-written file behind.
fn write_atomically(path: &Path, body: impl FnOnce(&mut Out) -> Result<()>) -> Result<McapStats> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        return Err(Error::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("the directory {} does not exist", dir.display()),
            ),
        });
    }
    let name = path
        .file_name()
        .map_or_else(|| "out.mcap".into(), |n| n.to_string_lossy().into_owned());
    let tmp = dir.join(format!(".{name}.partial"));
    let result = Out::create(&tmp).and_then(|mut out| {
        body(&mut out)?;
        out.finish()
    });
    match result {
        Ok(mut stats) => {
            std::fs::rename(&tmp, path).map_err(|source| Error::Io {
                path: path.to_path_buf(),
                source,
            })?;
            stats.path = path.to_path_buf();
            Ok(stats)
        }
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// Writes the MCAP file of a run: every row of `table` at its own time, `events` and (when
/// the table holds them) the force and the skin; `measured` adds `/joint_states/measured`
/// from the `qmeas` columns (a run on a robot; in a simulation they are the commands).
///
/// # Errors
/// [`Error::Io`] if the file cannot be written (a missing directory included), [`Error::Input`]
/// if the table lacks a column.
pub fn write_run(
    path: &Path,
    src: &McapSource<'_>,
    table: &RunTable,
    events: &[Event],
    measured: bool,
) -> Result<McapStats> {
    let width = table.columns.len().max(1);
    write_run_with(path, src, &table.columns, events, measured, &mut |each| {
        table.values.chunks(width).try_for_each(&mut *each)
    })
}

/// [`write_run`] of a run's rows, one row at a time (the table is never whole: a run spilled
/// to a file writes its MCAP in bounded memory). The same file as [`write_run`] of
/// [`RunTable::from_rows`].
///
/// # Errors
/// As [`write_run`], or the rows could not be read.
pub fn write_run_rows<R: crate::rows::RunRows + ?Sized>(
    path: &Path,
    src: &McapSource<'_>,
    rows: &R,
    events: &[Event],
    measured: bool,
) -> Result<McapStats>
where
    R::Error: Into<Error>,
{
    let columns: Vec<String> = csv_columns().into_iter().map(|(n, _)| n).collect();
    write_run_with(path, src, &columns, events, measured, &mut |each| {
        let mut row = Vec::with_capacity(crate::run::CSV_COLUMNS);
        let mut failed = None;
        rows.visit(&mut |c, e| {
            if failed.is_none() {
                row.clear();
                csv_row(c, e, &mut row);
                failed = each(&row).err();
            }
        })
        .map_err(Into::into)?;
        failed.map_or(Ok(()), Err)
    })
}

/// [`write_run`] of a run's CSV log (`sim.csv` or `run.csv`), read a line at a time (the
/// same file as [`write_run`] of [`RunTable::from_csv_str`]; a bad line leaves no file).
///
/// # Errors
/// As [`write_run`]; [`Error::Input`] naming the line and the column of a bad value, or
/// [`Error::Io`] if the log cannot be read.
pub fn write_run_csv(
    path: &Path,
    src: &McapSource<'_>,
    log: &Path,
    events: &[Event],
    measured: bool,
) -> Result<McapStats> {
    use std::io::BufRead;
    let read_error = |source: std::io::Error| Error::Io {
        path: log.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(log).map_err(read_error)?;
    let mut lines = std::io::BufReader::with_capacity(1 << 20, file).lines();
    let header = lines
        .next()
        .transpose()
        .map_err(read_error)?
        .unwrap_or_default();
    let columns = csv_header(&header, log)?;
    write_run_with(path, src, &columns, events, measured, &mut |each| {
        let mut row = Vec::with_capacity(columns.len());
        let mut rows = 0usize;
        for (n, line) in lines.by_ref().enumerate() {
            let line = line.map_err(read_error)?;
            if csv_line(&line, n + 2, &columns, log, &mut row)? {
                each(&row)?;
                rows += 1;
            }
        }
        if rows == 0 {
            return Err(csv_error(log, "no rows".into()));
        }
        Ok(())
    })
}

/// Hands each row (the values of `columns`, in order) to the writer of one row.
type EachRow<'a> = dyn FnMut(&mut dyn FnMut(&[f64]) -> Result<()>) -> Result<()> + 'a;

fn write_run_with(
    path: &Path,
    src: &McapSource<'_>,
    columns: &[String],
    events: &[Event],
    measured: bool,
    rows: &mut EachRow<'_>,
) -> Result<McapStats> {
    let names = Names::of(src.model);
    let bad = |m: String| Error::Input {
        path: path.to_path_buf(),
        message: m,
    };
    let column = |n: &str| columns.iter().position(|c| c == n);
    let joint_columns = |prefix: &str| -> Option<[usize; DOF]> {
        let mut out = [0; DOF];
        for (j, o) in out.iter_mut().enumerate() {
            *o = column(&format!("{prefix}{}", j + 1))?;
        }
        Some(out)
    };
    let col = |n: &str| column(n).ok_or_else(|| bad(format!("no column `{n}`")));
    let qc = joint_columns("q").ok_or_else(|| bad("no columns q1..q7".into()))?;
    let qdc = joint_columns("qd");
    let qmc = if measured {
        joint_columns("qmeas")
    } else {
        None
    };
    let (tc, sc, oc) = (col("t")?, col("s")?, col("offset_m")?);
    let ex = match (column("ex"), column("ey"), column("ez")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let (fc, ftc, ftruec, skc, cc) = (
        column("force_n"),
        column("force_target_n"),
        column("force_true_n"),
        column("surface_m"),
        column("contact"),
    );
    let joints =
        |row: &[f64], cols: &[usize; DOF]| -> Joints { std::array::from_fn(|j| row[cols[j]]) };
    let mut pending: Vec<&Event> = events.iter().collect();
    pending.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    let mut pending = pending.into_iter().peekable();
    write_atomically(path, |out| {
        write_static(out, src, &names)?;
        write_event(
            out,
            &Event {
                t_s: 0.0,
                text: format!(
                    "start: {} on a path of {} points, offsets {:+.1}..{:+.1} mm, d = {}",
                    src.model.name(),
                    src.plan.path.len(),
                    src.plan.grid.offset_min_m * 1e3,
                    src.plan.grid.offset_max_m * 1e3,
                    src.plan.d
                ),
            },
        )?;
        let mut contact: Option<bool> = None;
        rows(&mut |row: &[f64]| -> Result<()> {
            let t_s = row[tc];
            while let Some(e) = pending.next_if(|e| e.t_s <= t_s) {
                write_event(out, e)?;
            }
            let m = Moment {
                t_s,
                q: joints(row, &qc),
                qd: qdc.map(|c| joints(row, &c)),
                s_s: row[sc],
                offset_m: row[oc],
                expected: ex.map(|c| Vector3::new(row[c[0]], row[c[1]], row[c[2]])),
            };
            write_moment(out, src, &names, &m)?;
            let t = ns(t_s);
            if let Some(c) = &qmc {
                let q = joints(row, c);
                out.cdr
                    .start()
                    .header(t, "")
                    .strings(&names.joints)
                    .f64s(&q)
                    .f64s(&[])
                    .f64s(&[]);
                out.send("/joint_states/measured", &schema::JOINT_STATE, false, t)?;
            }
            // Force following: the measured force (the tissue's in simulation, noise free, is
            // the one drawn; both are in the CSV).
            let measured_f = fc.map_or(f64::NAN, |c| row[c]);
            let shown_f = ftruec
                .map(|c| row[c])
                .filter(|v| v.is_finite())
                .unwrap_or(measured_f);
            if measured_f.is_finite() || shown_f.is_finite() {
                let f = if measured_f.is_finite() {
                    measured_f
                } else {
                    shown_f
                };
                let n = normal_at(src.plan, m.s_s);
                let v = n * f;
                out.cdr
                    .start()
                    .header(t, &names.base)
                    .xyz([v.x, v.y, v.z])
                    .xyz([0.0; 3]);
                out.send("/flexpath/force", &schema::WRENCH_STAMPED, false, t)?;
                out.cdr.start().f64(f);
                out.send("/flexpath/force/normal", &schema::FLOAT64, false, t)?;
                if let Some(v) = ftc.map(|c| row[c]).filter(|v| v.is_finite()) {
                    out.cdr.start().f64(v);
                    out.send("/flexpath/force/target", &schema::FLOAT64, false, t)?;
                }
                if let Some(c) = cc {
                    let now = row[c] > 0.5;
                    if contact.is_some_and(|was| was != now) {
                        let text = if now { "contact" } else { "contact lost" };
                        write_event(
                            out,
                            &Event {
                                t_s,
                                text: text.into(),
                            },
                        )?;
                    }
                    contact = Some(now);
                }
            }
            if let Some(v) = skc.map(|c| row[c]).filter(|v| v.is_finite()) {
                out.cdr.start().f64(v);
                out.send("/flexpath/surface", &schema::FLOAT64, false, t)?;
            }
            Ok(())
        })?;
        for e in pending.by_ref() {
            write_event(out, e)?;
        }
        Ok(())
    })
}

/// The path's unit normal at path time `s_s` (interpolated).
fn normal_at(plan: &PlanHead, s_s: f64) -> Vector3<f64> {
    let n_seg = plan.path.len().saturating_sub(1).max(1);
    let x = (s_s / plan.grid.dt_s).clamp(0.0, n_seg as f64);
    let i = (x.floor() as usize).min(n_seg - 1);
    PathSegment::new(&plan.path, i)
        .position_normal(x - i as f64)
        .1
}

/// Writes the MCAP file of a plan: its zero-offset policy as a
/// `trajectory_msgs/msg/JointTrajectory`, and its frames replayed at the plan's sampling rate.
///
/// # Errors
/// [`Error::Io`] if the file cannot be written.
pub fn write_plan<P: PlanSource + ?Sized>(
    path: &Path,
    src: &McapSource<'_>,
    plan: &P,
) -> Result<McapStats> {
    let names = Names::of(src.model);
    let chain = flexpath_core::plan::zero_offset_chain(plan);
    let plan = plan.head();
    let dt = plan.grid.dt_s;
    let q_of = |k: usize| chain[k].q;
    // Central differences (one-sided at the ends) of the policy's joints.
    let qd_of = |k: usize| -> Joints {
        let (a, b) = (k.saturating_sub(1), (k + 1).min(chain.len() - 1));
        let span = (b - a).max(1) as f64 * dt;
        let (qa, qb) = (q_of(a), q_of(b));
        std::array::from_fn(|j| (qb[j] - qa[j]) / span)
    };
    write_atomically(path, |out| {
        write_static(out, src, &names)?;
        let c = out.cdr.start();
        c.header(0, &names.base)
            .strings(&names.joints)
            .count(chain.len());
        for k in 0..chain.len() {
            c.f64s(&q_of(k))
                .f64s(&qd_of(k))
                .f64s(&[])
                .f64s(&[])
                .time(ns(k as f64 * dt));
        }
        out.send(
            "/flexpath/plan/joint_trajectory",
            &schema::JOINT_TRAJECTORY,
            true,
            0,
        )?;
        write_event(
            out,
            &Event {
                t_s: 0.0,
                text: format!(
                    "plan: {} on a path of {} points, zero-offset policy, offsets {:+.1}..{:+.1} mm, d = {}",
                    src.model.name(),
                    plan.path.len(),
                    plan.grid.offset_min_m * 1e3,
                    plan.grid.offset_max_m * 1e3,
                    plan.d
                ),
            },
        )?;
        for k in 0..chain.len() {
            let node = &chain[k];
            let m = Moment {
                t_s: k as f64 * dt,
                q: node.q,
                qd: Some(qd_of(k)),
                s_s: f64::from(node.i) * dt,
                offset_m: plan.grid.offset_m(node.k),
                expected: None,
            };
            write_moment(out, src, &names, &m)?;
        }
        Ok(())
    })
}
