//! `Path`, `plan()`, `Plan` and `load_plan()`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use flexpath_core::ik::Branch;
use flexpath_core::path::{Path as CorePath, PAPER_CIRCLE_CENTER_M};
use flexpath_core::plan::{
    self as core_plan, Branches, CollisionSetup, GridSpec, Plan as CorePlan, PlanConfig, PlanStats,
    PolicyRule, Progress,
};
use flexpath_core::pose::{pose_from_row_major, pose_to_row_major};
use flexpath_core::RobotModel;
use nalgebra::UnitQuaternion;
use numpy::PyArrayMethods;
use pyo3::prelude::*;
use pyo3::types::PyAny;

use crate::arrays::{out, values, vector, ArrayIn};
use crate::kin::Robot;
use crate::{error, interruptible, os_error, to_python};

/// A Cartesian path: sampled target poses with their offset normals.
#[pyclass(module = "flexpath._core", frozen)]
#[derive(Debug, Clone)]
pub(crate) struct Path {
    pub(crate) path: Arc<CorePath>,
}

fn read_text(path: &str, what: &str) -> PyResult<String> {
    std::fs::read_to_string(path).map_err(|e| os_error(&format!("read {what}"), path, &e))
}

/// A path file, CSV or (by its extension) JSON, with the command-line tool's messages.
fn path_from_file(file: &str) -> PyResult<CorePath> {
    let text = read_text(file, "path file")?;
    let is_json = std::path::Path::new(file)
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    let p = if is_json {
        CorePath::from_json_str(&text)
    } else {
        CorePath::from_csv_str(&text)
    };
    p.map_err(|e| error(format!("path file {file}: {e}")))
}

fn paper_circle(
    tmax: f64,
    dt: f64,
    center: Option<[f64; 3]>,
    probe_turns: f64,
) -> PyResult<CorePath> {
    let center = center.unwrap_or(PAPER_CIRCLE_CENTER_M);
    CorePath::paper_circle_with(tmax, dt, center, probe_turns)
        .map_err(|e| error(format!("built-in path paper-circle: {e}")))
}

#[pymethods]
impl Path {
    /// The paper's circle (DESIGN.md section 3): `tmax` seconds sampled every `dt`, centred
    /// at `center` (metres, default (0.6, 0, 0.1)), the probe turning `probe_turns` times.
    #[staticmethod]
    #[pyo3(signature = (tmax=10.0, dt=0.01, center=None, probe_turns=1.0))]
    fn paper_circle(
        tmax: f64,
        dt: f64,
        center: Option<[f64; 3]>,
        probe_turns: f64,
    ) -> PyResult<Self> {
        Ok(Self {
            path: Arc::new(paper_circle(tmax, dt, center, probe_turns)?),
        })
    }

    /// A path file: CSV (`t,x,y,z,qw,qx,qy,qz[,nx,ny,nz]`) or JSON (by the `.json` extension).
    #[staticmethod]
    fn from_file(file: &str) -> PyResult<Self> {
        Ok(Self {
            path: Arc::new(path_from_file(file)?),
        })
    }

    /// A CSV path file (`t,x,y,z,qw,qx,qy,qz[,nx,ny,nz]`).
    #[staticmethod]
    fn from_csv(file: &str) -> PyResult<Self> {
        let text = read_text(file, "path file")?;
        let p =
            CorePath::from_csv_str(&text).map_err(|e| error(format!("path file {file}: {e}")))?;
        Ok(Self { path: Arc::new(p) })
    }

    /// Times `t` `(N,)` (seconds, multiples of 1 ms, increasing), target poses `(N, 4, 4)`
    /// (homogeneous, orthonormal rotations) and normals `(N, 3)` (default: each pose's z axis).
    #[staticmethod]
    #[pyo3(signature = (t, poses, normals=None))]
    fn from_arrays(
        t: ArrayIn<'_>,
        poses: ArrayIn<'_>,
        normals: Option<ArrayIn<'_>>,
    ) -> PyResult<Self> {
        let t = values(&t, "t", &[None])?;
        let n = t.len();
        let m = values(&poses, "poses", &[Some(n), Some(4), Some(4)])?;
        let mut position = Vec::with_capacity(n);
        let mut quaternion = Vec::with_capacity(n);
        for (i, row) in m.chunks_exact(16).enumerate() {
            let mut a = [0.0; 16];
            a.copy_from_slice(row);
            let pose = pose_from_row_major(&a).map_err(|e| error(format!("poses[{i}]: {e}")))?;
            let p = pose.translation.vector;
            position.push([p.x, p.y, p.z]);
            let q = UnitQuaternion::from_rotation_matrix(&pose.rotation);
            quaternion.push([q.w, q.i, q.j, q.k]);
        }
        let normals = match normals {
            None => None,
            Some(a) => {
                let v = values(&a, "normals", &[Some(n), Some(3)])?;
                Some(
                    v.chunks_exact(3)
                        .map(|c| [c[0], c[1], c[2]])
                        .collect::<Vec<_>>(),
                )
            }
        };
        let p = CorePath::from_rows(&t, &position, &quaternion, normals.as_deref())
            .map_err(|e| error(format!("path arrays: {e}")))?;
        Ok(Self { path: Arc::new(p) })
    }

    fn __len__(&self) -> usize {
        self.path.len()
    }

    /// Duration, seconds.
    #[getter]
    fn duration_s(&self) -> f64 {
        self.path.duration_s()
    }

    /// Times, seconds, `(N,)`.
    #[getter]
    fn t<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray1<f64>> {
        let t: Vec<f64> = self.path.points().iter().map(|p| p.t_s).collect();
        vector(py, &t)
    }

    /// Target poses, `(N, 4, 4)`.
    #[getter]
    fn poses<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<f64> = self
            .path
            .points()
            .iter()
            .flat_map(|p| pose_to_row_major(&p.base_from_target))
            .collect();
        out(py, v, [self.path.len(), 4, 4])
    }

    /// Unit normals, `(N, 3)`.
    #[getter]
    fn normals<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let v: Vec<f64> = self
            .path
            .points()
            .iter()
            .flat_map(|p| [p.normal.x, p.normal.y, p.normal.z])
            .collect();
        out(py, v, [self.path.len(), 3])
    }

    fn __repr__(&self) -> String {
        format!(
            "Path({} points, {:.3} s)",
            self.path.len(),
            self.path.duration_s()
        )
    }
}

/// Reports progress to a Python callable `progress(stage, done, total)` and tells the
/// planner to stop on Ctrl-C or when the callable raises.
struct CallbackProgress<'a> {
    callback: Option<Py<PyAny>>,
    stage: &'static str,
    total: u64,
    stop: &'a AtomicBool,
    raised: &'a Mutex<Option<PyErr>>,
}

impl CallbackProgress<'_> {
    fn call(&self, done: u64) {
        let Some(cb) = &self.callback else { return };
        let result = Python::attach(|py| cb.call1(py, (self.stage, done, self.total)).map(drop));
        if let Err(e) = result {
            if let Ok(mut slot) = self.raised.lock() {
                slot.get_or_insert(e);
            }
            self.stop.store(true, Ordering::Relaxed);
        }
    }
}

impl Progress for CallbackProgress<'_> {
    fn start(&mut self, stage: &'static str, total: u64) {
        self.stage = stage;
        self.total = total;
        self.call(0);
    }
    fn advance(&mut self, done: u64) {
        self.call(done);
    }
    fn finish(&mut self) {}
    fn cancelled(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

/// Where a Python plan's nodes are: in memory (`plan()`, `load_plan()`), or read from its
/// file through a window of layers (`open_plan()`).
#[derive(Debug, Clone)]
pub(crate) enum PlanData {
    /// The whole plan.
    Whole(Arc<CorePlan>),
    /// The plan file, checked once and read a few seconds of path ahead of the executor.
    Streamed {
        plan: Arc<core_plan::StreamedPlan>,
        file: std::path::PathBuf,
    },
}

impl std::ops::Deref for PlanData {
    type Target = core_plan::PlanHead;

    fn deref(&self) -> &core_plan::PlanHead {
        self.head()
    }
}

impl PlanData {
    /// Everything but the nodes.
    pub(crate) fn head(&self) -> &core_plan::PlanHead {
        match self {
            Self::Whole(p) => p,
            Self::Streamed { plan, .. } => plan,
        }
    }

    /// Where an executor looks the nodes up.
    pub(crate) fn source(&self) -> Arc<dyn core_plan::PlanSource + Send + Sync> {
        match self {
            Self::Whole(p) => p.clone(),
            Self::Streamed { plan, .. } => plan.clone(),
        }
    }

    /// The whole plan, for `what` (an error naming it for a plan read through a window).
    pub(crate) fn whole(&self, what: &str) -> PyResult<&CorePlan> {
        match self {
            Self::Whole(p) => Ok(p),
            Self::Streamed { file, .. } => Err(error(format!(
                "{what} needs the whole plan, and {} was opened with open_plan (read through a \
                 window of layers): load_plan reads it whole",
                file.display()
            ))),
        }
    }

    /// The start configuration.
    pub(crate) fn start_q(&self) -> PyResult<flexpath_core::Joints> {
        use core_plan::PlanSource as _;
        let src = self.source();
        src.node(src.head().start)
            .map(|n| n.q)
            .ok_or_else(|| error("the plan's start node cannot be read"))
    }
}

/// A plan: the guaranteed step `d` and the policy over its nodes.
#[pyclass(module = "flexpath._core", frozen)]
#[derive(Debug, Clone)]
pub(crate) struct Plan {
    pub(crate) plan: PlanData,
    pub(crate) robot: Robot,
    stats: Option<PlanStats>,
}

impl Plan {
    fn new(plan: CorePlan, stats: Option<PlanStats>) -> PyResult<Self> {
        Self::of(PlanData::Whole(Arc::new(plan)), stats)
    }

    fn of(plan: PlanData, stats: Option<PlanStats>) -> PyResult<Self> {
        let model = RobotModel::new(plan.robot.clone())
            .map_err(|e| error(format!("the plan's robot description: {e}")))?;
        Ok(Self {
            robot: Robot::from_model(model),
            plan,
            stats,
        })
    }
}

fn policy_rule(name: &str) -> PyResult<PolicyRule> {
    Ok(match name {
        "min-motion" => PolicyRule::MinMotion,
        "max-l" => PolicyRule::MaxL,
        "smooth-q7" => PolicyRule::SmoothQ7,
        other => {
            return Err(error(format!(
                "unknown policy `{other}`: use `min-motion`, `max-l` or `smooth-q7`"
            )))
        }
    })
}

/// Plans `path` for `robot` (the command-line tool's `flexpath plan`, with its defaults).
///
/// `path` is `"paper-circle"` (with `tmax`, `circle_center`, `probe_turns`), a path file, or
/// a `Path`. `samples` is the number of redundancy-parameter samples (`q7_samples` is its
/// name for the Franka arms). `scene` is a scene file; self-collision is checked for robots
/// with collision geometry unless `self_collision=False`. `progress` is called as
/// `progress(stage, done, total)`.
#[pyfunction]
#[pyo3(signature = (
    robot, path=None, *, dt=0.01, q7_samples=None, samples=None, offset_range=(-0.02, 0.02),
    offset_steps=10, branches="all", branch="A-B+C+", singularity_threshold=0.05,
    braking_margins=true, velocity_scale=1.0, policy="min-motion", start_q=None, tmax=10.0,
    circle_center=None, probe_turns=1.0, scene=None, clearance=0.03, self_collision=true,
    tube=0.002, max_memory_mib=512, progress=None
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn plan(
    py: Python<'_>,
    robot: &Bound<'_, PyAny>,
    path: Option<&Bound<'_, PyAny>>,
    dt: f64,
    q7_samples: Option<usize>,
    samples: Option<usize>,
    offset_range: (f64, f64),
    offset_steps: usize,
    branches: &str,
    branch: &str,
    singularity_threshold: f64,
    braking_margins: bool,
    velocity_scale: f64,
    policy: &str,
    start_q: Option<ArrayIn<'_>>,
    tmax: f64,
    circle_center: Option<[f64; 3]>,
    probe_turns: f64,
    scene: Option<String>,
    clearance: f64,
    self_collision: bool,
    tube: f64,
    max_memory_mib: u64,
    progress: Option<Py<PyAny>>,
) -> PyResult<Plan> {
    let robot: Robot = if let Ok(r) = robot.cast::<Robot>() {
        r.get().clone()
    } else if let Ok(name) = robot.extract::<String>() {
        Robot::from_model(crate::kin::load_robot(&name)?)
    } else {
        return Err(error(
            "robot must be a flexpath.Robot or a robot name or file",
        ));
    };
    let param_samples = match (q7_samples, samples) {
        (Some(_), Some(_)) => return Err(error("give either samples= or q7_samples=, not both")),
        (Some(v), None) | (None, Some(v)) => v,
        (None, None) => 360,
    };
    let branches = match branches {
        "all" => Branches::All,
        "single" => Branches::Single(
            Branch::from_label(branch)
                .ok_or_else(|| error(format!("branch `{branch}` is not a label like A-B+C+")))?,
        ),
        other => {
            return Err(error(format!(
                "unknown branches `{other}`: use `all` or `single`"
            )))
        }
    };
    let grid = GridSpec {
        dt_s: dt,
        param_samples,
        offset_min_m: offset_range.0,
        offset_max_m: offset_range.1,
        offset_steps,
        branches,
        singularity_threshold,
        braking_margins,
        velocity_scale,
    };
    let core_path: Arc<CorePath> = match path {
        None => Arc::new(paper_circle(tmax, dt, circle_center, probe_turns)?),
        Some(p) => {
            if let Ok(p) = p.cast::<Path>() {
                p.get().path.clone()
            } else if let Ok(s) = p.extract::<String>() {
                if s == "paper-circle" {
                    Arc::new(paper_circle(tmax, dt, circle_center, probe_turns)?)
                } else {
                    Arc::new(path_from_file(&s)?)
                }
            } else if let Ok(p) = p.extract::<std::path::PathBuf>() {
                Arc::new(path_from_file(&p.to_string_lossy())?)
            } else {
                return Err(error(
                    "path must be \"paper-circle\", a path file or a flexpath.Path",
                ));
            }
        }
    };
    let start_q = start_q
        .map(|q| crate::arrays::joints(&q, "start_q"))
        .transpose()?;
    let scene = match &scene {
        None => None,
        Some(file) => {
            let text = read_text(file, "scene file")?;
            let scene =
                flexpath_core::collision::scene::Scene::parse(&text, file).map_err(error)?;
            // What cleaning a mesh found (an open surface, dropped triangles) as UserWarnings.
            let category = py.get_type::<pyo3::exceptions::PyUserWarning>();
            for w in scene.warnings() {
                let msg = std::ffi::CString::new(format!("scene {file}: {w}")).unwrap_or_default();
                PyErr::warn(py, &category, &msg, 1)?;
            }
            Some(scene)
        }
    };
    let collision = CollisionSetup::for_robot(&robot.model, scene, clearance, self_collision, tube)
        .map_err(error)?;
    let config = PlanConfig {
        grid,
        policy: policy_rule(policy)?,
        start_q,
        collision,
        layer_memory_bytes: Some(max_memory_mib.saturating_mul(1 << 20)),
    };
    let raised = Mutex::new(None);
    let model = robot.model.clone();
    let result = interruptible(py, |stop| {
        let mut progress = CallbackProgress {
            callback: progress,
            stage: "",
            total: 0,
            stop,
            raised: &raised,
        };
        core_plan::plan(&model, &core_path, &config, &mut progress)
    })?;
    if let Some(e) = raised.lock().ok().and_then(|mut e| e.take()) {
        return Err(e);
    }
    let (plan, stats) = result.map_err(error)?;
    Plan::new(plan, Some(stats))
}

/// Reads a plan file written by `flexpath plan` or `Plan.save` (checked: format version,
/// checksum, structure).
#[pyfunction]
pub(crate) fn load_plan(file: std::path::PathBuf) -> PyResult<Plan> {
    let name = file.display().to_string();
    let bytes = std::fs::read(&file).map_err(|e| os_error("read plan file", &name, &e))?;
    let plan = CorePlan::from_bytes(&bytes).map_err(|e| error(format!("plan file {name}: {e}")))?;
    Plan::new(plan, None)
}

/// Opens a plan file to be read through a window of layers, as `flexpath simulate` reads it:
/// the file is checked once from end to end (as `load_plan` checks it), then `simulate` and
/// `Plan.executor` read its nodes a few seconds of path ahead of the executor, so memory does
/// not grow with the plan (a version 1 file is read whole). Everything but `nodes()`,
/// `export()` and `save()`, which need the whole plan, works as for a loaded plan; `verify()`
/// reads the file a block at a time. One executor at a time: the window follows it.
#[pyfunction]
pub(crate) fn open_plan(file: std::path::PathBuf) -> PyResult<Plan> {
    use core_plan::file::PlanFileError;
    let name = file.display().to_string();
    if let Err(e) = std::fs::metadata(&file) {
        return Err(os_error("read plan file", &name, &e));
    }
    let options = core_plan::StreamOptions {
        read_ahead_s: 2.0,
        wait_for_reader: true,
        ..core_plan::StreamOptions::default()
    };
    match core_plan::StreamedPlan::open_with(&file, options) {
        Ok(p) => Plan::of(
            PlanData::Streamed {
                plan: Arc::new(p),
                file,
            },
            None,
        ),
        Err(PlanFileError::Version { found: 1 }) => load_plan(file),
        Err(e) => Err(error(format!("plan file {name}: {e}"))),
    }
}

/// Checks a plan file as `flexpath verify` does, reading it a block at a time (its memory
/// does not grow with the plan; a version 1 file is read whole): returns the report as a
/// dict, raises `FlexpathError` naming the first violation or what is wrong with the file;
/// Ctrl-C stops it (`KeyboardInterrupt`).
#[pyfunction]
pub(crate) fn verify_file(py: Python<'_>, file: std::path::PathBuf) -> PyResult<Bound<'_, PyAny>> {
    use flexpath_core::plan::file::PlanFileError;
    use flexpath_core::verify::{verify_blocks, StopFlag};
    let name = file.display().to_string();
    if let Err(e) = std::fs::metadata(&file) {
        return Err(os_error("read plan file", &name, &e));
    }
    let outcome = interruptible(py, move |stop| {
        let verdict = match flexpath_core::plan::PlanBlocks::open(&file) {
            Ok(mut blocks) => verify_blocks(&mut blocks, &mut StopFlag(stop)),
            Err(PlanFileError::Version { found: 1 }) => {
                let bytes = std::fs::read(&file).map_err(|e| e.to_string())?;
                let plan = CorePlan::from_bytes(&bytes).map_err(|e| e.to_string())?;
                flexpath_core::verify::verify_until(&plan, stop)
            }
            Err(e) => return Err(e.to_string()),
        };
        Ok(verdict)
    })?;
    match outcome {
        Err(e) => Err(error(format!("plan file {name}: {e}"))),
        Ok(Ok(Some(r))) => to_python(py, &r),
        Ok(Ok(None)) => Err(error("verification stopped")),
        Ok(Err(v)) => Err(error(format!("verification failed: {v}"))),
    }
}

#[pymethods]
impl Plan {
    /// The guaranteed step: offset changes of up to `d` offset steps per sampling step can
    /// always be followed.
    #[getter]
    fn d(&self) -> i32 {
        self.plan.d
    }

    /// The largest `L` of any start node (`d` at another start).
    #[getter]
    fn d_max(&self) -> i32 {
        self.plan.d_max
    }

    /// The plan's robot.
    #[getter]
    fn robot(&self) -> Robot {
        self.robot.clone()
    }

    /// The path as sampled by the plan.
    #[getter]
    fn path(&self) -> PyResult<Path> {
        let p = CorePath::from_points(self.plan.path.clone())
            .map_err(|e| error(format!("the plan's path: {e}")))?;
        Ok(Path { path: Arc::new(p) })
    }

    /// Sampling points `n + 1`.
    #[getter]
    fn n_points(&self) -> usize {
        self.plan.path.len()
    }

    /// Sampling interval, seconds.
    #[getter]
    fn dt_s(&self) -> f64 {
        self.plan.grid.dt_s
    }

    /// The grid's offsets, metres, `(2o + 1,)` (index `k + o` for offset index `k`).
    #[getter]
    fn offsets_m<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray1<f64>> {
        vector(py, &self.plan.grid.offsets_m())
    }

    /// The redundancy parameter's sample values, rad.
    #[getter]
    fn param_values_rad<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray1<f64>> {
        vector(py, &self.plan.param_values_rad)
    }

    /// The configuration the robot must be at before the run starts.
    #[getter]
    fn start_q<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, numpy::PyArray1<f64>>> {
        Ok(vector(py, &self.plan.start_q()?))
    }

    /// The plan in a few numbers (the keys of `flexpath plan --json`); with `stats` (time,
    /// nodes) for a plan made in this process.
    #[getter]
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let s = to_python(py, &self.plan.summary())?;
        if let Some(st) = &self.stats {
            s.set_item("stats", to_python(py, st)?)?;
            s.set_item("ik_ratio", st.ik_ratio())?;
        }
        Ok(s)
    }

    /// The kept nodes as arrays: `q` `(K, 7)`, `point`, `offset_index`, `param_index`,
    /// `branch`, `l` `(K,)`, and `next` `(K, 2d + 1)` (the successor for each next offset
    /// index `k - d ..= k + d`, -1 where none).
    fn nodes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        let p = self.plan.whole("nodes()")?;
        let d = pyo3::types::PyDict::new(py);
        let k = p.nodes.len();
        let q: Vec<f64> = p.nodes.iter().flat_map(|n| n.q).collect();
        d.set_item("q", out(py, q, [k, 7])?)?;
        let col = |f: &dyn Fn(&core_plan::PlanNode) -> i64| -> Vec<i64> {
            p.nodes.iter().map(f).collect()
        };
        d.set_item(
            "point",
            numpy::PyArray1::from_vec(py, col(&|n| i64::from(n.i))),
        )?;
        d.set_item(
            "offset_index",
            numpy::PyArray1::from_vec(py, col(&|n| i64::from(n.k))),
        )?;
        d.set_item(
            "param_index",
            numpy::PyArray1::from_vec(py, col(&|n| i64::from(n.j))),
        )?;
        d.set_item(
            "branch",
            numpy::PyArray1::from_vec(py, col(&|n| i64::from(n.branch))),
        )?;
        d.set_item("l", numpy::PyArray1::from_vec(py, col(&|n| i64::from(n.l))))?;
        let w = (2 * p.d + 1).max(1) as usize;
        let next: Vec<i64> = p
            .next
            .iter()
            .map(|&s| {
                if s == core_plan::NO_NODE {
                    -1
                } else {
                    i64::from(s)
                }
            })
            .collect();
        let rows = next.len() / w;
        let next = numpy::PyArray1::from_vec(py, next).reshape([rows, w])?;
        d.set_item("next", next)?;
        d.set_item("start", p.start)?;
        Ok(d)
    }

    /// Writes the plan file (the format of `flexpath plan`; `flexpath verify` reads it).
    fn save(&self, file: std::path::PathBuf) -> PyResult<()> {
        let name = file.display().to_string();
        let f = std::fs::File::create(&file).map_err(|e| os_error("write", &name, &e))?;
        self.plan
            .whole("save()")?
            .write_to(std::io::BufWriter::new(f))
            .map_err(|e| os_error("write", &name, &e))
    }

    /// Writes the plan as an MCAP file with ROS 2 messages (what `flexpath mcap PLAN`
    /// writes: the zero-offset policy as a JointTrajectory and replayed at the sampling rate
    /// as joint states and /tf, the path and its band, markers of the arm and the scene).
    fn to_mcap(&self, file: std::path::PathBuf) -> PyResult<()> {
        let scene = self.plan.collision.as_ref().and_then(|c| c.scene.as_ref());
        let src = flexpath_report::mcap::McapSource {
            model: &self.robot.model,
            plan: &self.plan,
            scene,
        };
        flexpath_report::mcap::write_plan(&file, &src, &*self.plan.source())
            .map(|_| ())
            .map_err(error)
    }

    /// The plan as the JSON export of `flexpath plan --export-json` (a dict).
    fn export<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_python(py, &self.plan.whole("export()")?.export())
    }

    /// Checks the plan independently of the planner (`flexpath verify`): returns the report
    /// as a dict, raises `FlexpathError` naming the first violation; Ctrl-C stops it
    /// (`KeyboardInterrupt`).
    fn verify<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let plan = match &self.plan {
            PlanData::Whole(p) => p.clone(),
            PlanData::Streamed { file, .. } => return verify_file(py, file.clone()),
        };
        // Ctrl-C stops the check (KeyboardInterrupt), as it stops planning.
        let report = interruptible(py, move |stop| {
            flexpath_core::verify::verify_until(&plan, stop)
        })?;
        match report {
            Ok(Some(r)) => to_python(py, &r),
            Ok(None) => Err(error("verification stopped")),
            Err(v) => Err(error(format!("verification failed: {v}"))),
        }
    }

    /// A step-by-step executor of this plan (see `Executor`); the options are those of
    /// `simulate` (`scene`: guard the run among another scene file, every node of the plan
    /// checked against it first).
    #[pyo3(signature = (
        compensator="paper", interpolation="manifold", q7_filter=flexpath_rt::setup::Q7_FILTER_S,
        limit_use=0.9, ramp_limit_use=0.04, ramp_max_s=0.95, guard=true, force=None,
        guard_strict=false, scene=None, clearance=None
    ))]
    #[allow(clippy::too_many_arguments)]
    fn executor(
        &self,
        compensator: &str,
        interpolation: &str,
        q7_filter: f64,
        limit_use: f64,
        ramp_limit_use: f64,
        ramp_max_s: f64,
        guard: bool,
        force: Option<&Bound<'_, PyAny>>,
        guard_strict: bool,
        scene: Option<std::path::PathBuf>,
        clearance: Option<f64>,
    ) -> PyResult<crate::run::Executor> {
        // force: True (the defaults) or a dict of `force_*` settings; None or False: offsets.
        let force = match force {
            None => None,
            Some(f) => match f.extract::<bool>() {
                Ok(false) => None,
                Ok(true) => Some(crate::run::force_config(None)?),
                Err(_) => Some(crate::run::force_config(Some(f.cast()?))?),
            },
        };
        let options = crate::run::exec_options(
            compensator,
            interpolation,
            q7_filter,
            limit_use,
            ramp_limit_use,
            ramp_max_s,
            guard_strict,
        )?;
        crate::run::Executor::new(
            self,
            &options,
            guard,
            force,
            &crate::run::RunScene { scene, clearance },
        )
    }

    /// A precomputed offset sequence for this plan, one entry per sampling point after the
    /// first (entry `i` for point `i + 1`): `kind` is `zero`, `random`, `random-m`, `sine`,
    /// `bang`, `zigzag` or an offsets file (`t,y` or `t,k`). Metres as float64 (NaN where
    /// nothing is given), or offset indices as int32 for the index kinds.
    #[pyo3(signature = (kind="zero", *, amplitude=0.01, period=4.0, step=None, step_mm=0.5, seed=1))]
    #[allow(clippy::too_many_arguments)]
    fn offsets<'py>(
        &self,
        py: Python<'py>,
        kind: &str,
        amplitude: f64,
        period: f64,
        step: Option<i32>,
        step_mm: f64,
        seed: u64,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (seq, _) =
            crate::run::offset_sequence(&self.plan, kind, amplitude, period, step, step_mm, seed)?;
        crate::run::offsets_to_array(py, &self.plan, &seq)
    }

    fn __repr__(&self) -> String {
        format!(
            "Plan(robot={:?}, {} points, d={})",
            self.plan.robot.name,
            self.plan.path.len(),
            self.plan.d
        )
    }
}
