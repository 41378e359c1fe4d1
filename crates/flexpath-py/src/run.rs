//! `simulate()`, `Run`, and the step-by-step `Executor` with its `Command`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use flexpath_core::collision::Checker;
use flexpath_core::plan::{PlanHead, PlanSource};
use flexpath_core::{Joints, RobotModel};
use flexpath_report::rows::{RunRows, Spill, SpilledRows};
use flexpath_report::run::{
    csv_columns, csv_row, summary_of_rows, write_csv_rows, CycleError, RunSummary, CSV_COLUMNS,
};
use flexpath_rt::compensation::Compensator;
use flexpath_rt::control::{Cycler, RunOptions};
use flexpath_rt::executor::{Executor as RtExecutor, Offset};
use flexpath_rt::setup::{CompensatorKind, ExecOptions, OffsetKind};
use flexpath_rt::sim::{self, CycleLog, RunResult};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyAny;

use crate::arrays::{joints, out, values, vector, ArrayIn};
use crate::planning::{Plan, PlanData};
use crate::{error, interruptible, os_error, to_python};

/// The execution options of `simulate` and `Plan.executor`.
pub(crate) fn exec_options(
    compensator: &str,
    interpolation: &str,
    q7_filter: f64,
    limit_use: f64,
    ramp_limit_use: f64,
    ramp_max_s: f64,
    guard_strict: bool,
) -> PyResult<ExecOptions> {
    let compensator: CompensatorKind = compensator.parse().map_err(error)?;
    let manifold = match interpolation {
        "manifold" => true,
        "joint" => false,
        other => {
            return Err(error(format!(
                "unknown interpolation `{other}`: use `manifold` or `joint`"
            )))
        }
    };
    let options = ExecOptions {
        compensator,
        manifold,
        q7_filter_s: q7_filter,
        limit_use,
        ramp_limit_use,
        ramp_max_s,
        guard_strict,
    };
    // Checked here, before any thread starts.
    options.timing().map_err(error)?;
    Ok(options)
}

/// An offset sequence by kind name or offsets file, and its label.
pub(crate) fn offset_sequence(
    plan: &PlanHead,
    kind: &str,
    amplitude: f64,
    period: f64,
    step: Option<i32>,
    step_mm: f64,
    seed: u64,
) -> PyResult<(Vec<Offset>, String)> {
    if let Some(k) = OffsetKind::from_name(kind, step, step_mm, amplitude, period, seed) {
        return k.sequence(plan).map_err(error);
    }
    let text = std::fs::read_to_string(kind).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            error(format!(
                "unknown offsets `{kind}`: use zero, random, random-m, sine, bang, zigzag, an offsets file or an array"
            ))
        } else {
            os_error("read offsets file", kind, &e)
        }
    })?;
    let samples =
        flexpath_rt::setup::parse_offsets_csv(&text).map_err(|e| error(format!("{kind}: {e}")))?;
    Ok((
        flexpath_rt::offsets::from_series(plan, &samples),
        format!("file {kind}"),
    ))
}

/// An offset sequence as an array: int32 indices if every entry is an index, else metres
/// (NaN where nothing was given).
pub(crate) fn offsets_to_array<'py>(
    py: Python<'py>,
    plan: &PlanHead,
    seq: &[Offset],
) -> PyResult<Bound<'py, PyAny>> {
    if seq.iter().all(|o| matches!(o, Offset::Index(_))) {
        let k: Vec<i32> = seq
            .iter()
            .map(|o| if let Offset::Index(k) = o { *k } else { 0 })
            .collect();
        return Ok(PyArray1::from_vec(py, k).into_any());
    }
    let y: Vec<f64> = seq
        .iter()
        .map(|o| match *o {
            Offset::Missing => f64::NAN,
            Offset::Index(k) => plan.grid.offset_m(k),
            Offset::Metres(y) => y,
        })
        .collect();
    Ok(PyArray1::from_vec(py, y).into_any())
}

/// An array of offsets: integers are offset indices, floats metres.
fn offsets_from_array(plan: &PlanHead, a: &Bound<'_, PyAny>) -> PyResult<Vec<Offset>> {
    let n = plan.path.len() - 1;
    let seq: Vec<Offset> = if let Ok(k) = a.cast::<PyArray1<i32>>() {
        k.readonly()
            .as_array()
            .iter()
            .map(|&k| Offset::Index(k))
            .collect()
    } else if let Ok(k) = a.cast::<PyArray1<i64>>() {
        let mut v = Vec::with_capacity(k.len());
        for &k in k.readonly().as_array() {
            let k =
                i32::try_from(k).map_err(|_| error(format!("offset index {k} is out of range")))?;
            v.push(Offset::Index(k));
        }
        v
    } else {
        let y: ArrayIn<'_> = a.extract()?;
        values(&y, "offsets", &[None])?
            .into_iter()
            .map(Offset::Metres)
            .collect()
    };
    if seq.len() != n {
        return Err(error(format!(
            "offsets must have one entry per sampling point after the first: {n}, got {}",
            seq.len()
        )));
    }
    Ok(seq)
}

/// A run's guard among another scene: the scene file and the clearance asked for.
#[derive(Debug, Clone, Default)]
pub(crate) struct RunScene {
    pub(crate) scene: Option<std::path::PathBuf>,
    pub(crate) clearance: Option<f64>,
}

/// The clearance guard of a run: the plan's own scene and self-collision pairs, or, with
/// `among.scene`, another scene (at the plan's clearance, or `among.clearance`), every node
/// and edge of the plan checked against it first (as `flexpath simulate --scene`).
pub(crate) fn plan_checker(
    plan: &PlanData,
    model: &RobotModel,
    among: &RunScene,
) -> PyResult<Option<Arc<Checker>>> {
    let scene = match &among.scene {
        None => None,
        Some(f) => {
            let name = f.display().to_string();
            let text =
                std::fs::read_to_string(f).map_err(|e| os_error("read scene file", &name, &e))?;
            Some(flexpath_core::collision::scene::Scene::parse(&text, &name).map_err(error)?)
        }
    };
    let Some((setup, new)) = flexpath_core::plan::PlanCollision::for_run(
        plan.collision.as_ref(),
        scene,
        among.clearance,
    )
    .map_err(|e| error(format!("the plan file's scene: {e}")))?
    else {
        return Ok(None);
    };
    let checker = setup.checker(model).map_err(error)?;
    if new {
        let clash = match plan {
            PlanData::Whole(p) => p.check_against(&checker),
            PlanData::Streamed { file, .. } => {
                let mut blocks = flexpath_core::plan::PlanBlocks::open(file).map_err(error)?;
                flexpath_core::plan::check_nodes_against(&mut blocks, &checker)
            }
        };
        if let Err(clash) = clash {
            return Err(error(format!(
                "the plan was not made for scene {} (clearance {:.3} m): {clash}; plan again with that scene",
                among.scene.as_deref().unwrap_or(std::path::Path::new("?")).display(),
                setup.options.clearance_m
            )));
        }
    }
    Ok(Some(Arc::new(checker)))
}

/// What a simulation did: every 1 ms cycle (the rows of `sim.csv`, in a temporary file, each
/// array read from it when asked) and its summary.
#[pyclass(module = "flexpath._core", frozen)]
#[derive(Debug)]
pub(crate) struct Run {
    /// How the run ended (its log is in `rows`).
    run: RunResult,
    /// Every cycle with its Cartesian errors, in a temporary file: the arrays are read from
    /// it when asked for, so a long run does not hold its log (about 500 bytes a cycle).
    rows: SpilledRows,
    summary: RunSummary,
    /// On simulated tissue with force following: the position-only baseline's force.
    baseline: Option<flexpath_report::run::ForceSummary>,
    /// The plan and the robot it ran (for `to_mcap`).
    plan: PlanData,
    model: Arc<RobotModel>,
}

/// The force loop's settings from a dict of `simulate`'s / `Plan.executor`'s `force_*`
/// keywords (missing or None: the defaults of `--force-*`).
pub(crate) fn force_config(
    d: Option<&Bound<'_, pyo3::types::PyDict>>,
) -> PyResult<flexpath_rt::force::ForceConfig> {
    let mut c = flexpath_rt::force::ForceConfig::default();
    let Some(d) = d else {
        return Ok(c);
    };
    for (k, v) in d.iter() {
        let key: String = k.extract()?;
        if v.is_none() {
            continue;
        }
        let x: f64 = v
            .extract()
            .map_err(|_| error(format!("{key} must be a number")))?;
        match key.as_str() {
            "force_target" => c.target_n = x,
            "force_max" => c.max_n = x,
            "force_contact" => c.contact_n = x,
            "force_sign" => c.sign = x,
            "force_bandwidth" => c.omega_rad_s = x,
            "force_integral" => c.integral_rad_s = x,
            "force_stiffness_init" => c.stiffness_init_n_m = x,
            "force_approach" => c.approach_m_s = x,
            "force_probe" => c.probe_n = x,
            "force_timeout_ms" => c.stale_timeout_s = x * 1e-3,
            other => return Err(error(format!("unknown force setting `{other}`"))),
        }
    }
    Ok(c)
}

/// The simulated tissue from a dict of `simulate`'s tissue keywords.
fn contact_sim(
    plan: &PlanHead,
    d: &Bound<'_, pyo3::types::PyDict>,
    seed: u64,
) -> PyResult<flexpath_rt::contact::ContactSim> {
    let get = |k: &str| d.get_item(k).ok().flatten().filter(|v| !v.is_none());
    let text = |k: &str, default: &str| -> PyResult<String> {
        get(k).map_or(Ok(default.to_string()), |v| {
            v.extract()
                .map_err(|_| error(format!("{k} must be a string")))
        })
    };
    let num = |k: &str, default: f64| -> PyResult<f64> {
        get(k).map_or(Ok(default), |v| {
            v.extract()
                .map_err(|_| error(format!("{k} must be a number")))
        })
    };
    let d0 = flexpath_rt::contact::ContactSim::default();
    let bias: Vec<f64> = match get("force_bias") {
        Some(v) => v
            .extract()
            .map_err(|_| error("force_bias must be three numbers (N)"))?,
        None => d0.bias_n.to_vec(),
    };
    flexpath_rt::contact::ContactSim::from_settings(
        plan,
        &text("tissue", "k=1000,b=10")?,
        &text("surface", "still")?,
        num("force_noise", 0.0)?,
        &bias,
        num("servo_lag", d0.servo_lag_s)?,
        num("arm_stiffness", d0.arm_stiffness_n_m)?,
        seed,
    )
    .map_err(error)
}

/// Simulates `plan` against a robot that follows the commands exactly (`flexpath simulate`,
/// with its defaults). `offsets` is a kind (`zero`, `random`, `random-m`, `sine`, `bang`,
/// `zigzag`), an offsets file, or an array with one entry per sampling point after the first
/// (floats: metres, integers: offset indices). `scene` (a scene file) guards the run among
/// another scene than the plan's, at the plan's clearance or `clearance` (m), every node and
/// edge of the plan checked against it first (`flexpath simulate --scene`).
#[pyfunction]
#[pyo3(signature = (
    plan, offsets=None, *, amplitude=0.01, period=4.0, step=None, step_mm=0.5, seed=1,
    compensator="paper", interpolation="manifold", q7_filter=flexpath_rt::setup::Q7_FILTER_S,
    limit_use=0.9, ramp_limit_use=0.04, ramp_max_s=0.95, stop_at=None, tissue=None, force=None,
    guard_strict=false, scene=None, clearance=None
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn simulate(
    py: Python<'_>,
    plan: &Plan,
    offsets: Option<&Bound<'_, PyAny>>,
    amplitude: f64,
    period: f64,
    step: Option<i32>,
    step_mm: f64,
    seed: u64,
    compensator: &str,
    interpolation: &str,
    q7_filter: f64,
    limit_use: f64,
    ramp_limit_use: f64,
    ramp_max_s: f64,
    stop_at: Option<f64>,
    tissue: Option<&Bound<'_, pyo3::types::PyDict>>,
    force: Option<&Bound<'_, pyo3::types::PyDict>>,
    guard_strict: bool,
    scene: Option<std::path::PathBuf>,
    clearance: Option<f64>,
) -> PyResult<Run> {
    let among = RunScene { scene, clearance };
    let data = plan.plan.clone();
    let src = data.source();
    let core: &PlanHead = data.head();
    let model = plan.robot.model.clone();
    let kind = offsets.and_then(|o| o.extract::<String>().ok());
    if let Some(k @ ("force" | "preload")) = kind.as_deref() {
        let options = exec_options(
            compensator,
            interpolation,
            q7_filter,
            limit_use,
            ramp_limit_use,
            ramp_max_s,
            guard_strict,
        )?;
        let empty = pyo3::types::PyDict::new(py);
        let contact = contact_sim(core, tissue.unwrap_or(&empty), seed)?;
        let cfg = force_config(force)?;
        cfg.check(core).map_err(error)?;
        let checker = plan_checker(&data, &model, &among)?;
        if options.guard_strict && checker.is_none() {
            return Err(error("guard_strict needs a clearance guard: a plan made with collision checking (scene, clearance, or self-collision on an arm with capsules)"));
        }
        let preload_only = k == "preload";
        let result = interruptible(py, |stop| -> Result<Run, String> {
            let run_options = RunOptions {
                stop_at_s: stop_at,
                guard: checker.clone(),
                guard_strict: options.guard_strict,
                ..RunOptions::default()
            };
            let t = flexpath_report::run::simulate_on_tissue_rows(
                &*src,
                &model,
                &options,
                &contact,
                &cfg,
                preload_only,
                &run_options,
                stop,
            )
            .map_err(|e| e.to_string())?;
            let name = options.compensator.name();
            let mut summary = summary_of_rows(
                &model,
                core,
                &t.run,
                &t.rows,
                name,
                &t.label,
                checker.as_deref(),
            )
            .map_err(|e| e.to_string())?;
            summary.force = Some(t.force);
            Ok(Run {
                run: t.run,
                rows: t.rows,
                summary,
                baseline: t.baseline.map(|b| b.force),
                plan: data.clone(),
                model: model.clone(),
            })
        })?;
        return result.map_err(error);
    }
    if tissue.is_some() || force.is_some() {
        return Err(error(
            "tissue and force_* settings are for offsets=\"force\" or \"preload\"",
        ));
    }
    let (seq, label) = match offsets {
        None => offset_sequence(core, "zero", amplitude, period, step, step_mm, seed)?,
        Some(o) => match o.extract::<String>() {
            Ok(kind) => offset_sequence(core, &kind, amplitude, period, step, step_mm, seed)?,
            Err(_) => (offsets_from_array(core, o)?, "array".to_string()),
        },
    };
    let options = exec_options(
        compensator,
        interpolation,
        q7_filter,
        limit_use,
        ramp_limit_use,
        ramp_max_s,
        guard_strict,
    )?;
    if let Some(t) = stop_at {
        if !(t.is_finite() && t >= 0.0) {
            return Err(error(format!(
                "stop_at must be a time in seconds, at least 0, got {t}"
            )));
        }
    }
    let checker = plan_checker(&data, &model, &among)?;
    if options.guard_strict && checker.is_none() {
        return Err(error("guard_strict needs a clearance guard: a plan made with collision checking (scene, clearance, or self-collision on an arm with capsules)"));
    }
    let q0 = data.start_q()?;
    let result = interruptible(py, |stop| -> Result<Run, String> {
        let (mut comp, interpolation) = options
            .compensator(model.limits(), q0)
            .map_err(|e| e.to_string())?;
        let timing = options.timing().map_err(|e| e.to_string())?;
        let run_options = RunOptions {
            stop_at_s: stop_at,
            guard: checker.clone(),
            guard_strict: options.guard_strict,
            ..RunOptions::default()
        };
        // Each cycle's row goes, with its Cartesian errors, to a temporary file as it is
        // made (as in `flexpath simulate`).
        let spill_failed =
            |e: std::io::Error| format!("cannot write the run's log to a temporary file: {e}");
        let mut spill = Spill::new().map_err(spill_failed)?;
        let mut failed = None;
        let run = sim::simulate_on_logged(
            &*src,
            model.limits(),
            comp.as_mut(),
            &mut sim::sequence(&seq),
            &mut flexpath_rt::control::FollowingRobot::new(q0),
            interpolation,
            &timing,
            &run_options,
            stop,
            &mut |c| {
                if failed.is_none() {
                    let e = flexpath_report::run::cycle_error(core, &model, c);
                    failed = spill.push(c, &e).err();
                }
            },
        )
        .map_err(|e| e.to_string())?;
        if let Some(e) = failed {
            return Err(spill_failed(e));
        }
        let rows = spill.finish().map_err(spill_failed)?;
        let summary = summary_of_rows(
            &model,
            core,
            &run,
            &rows,
            comp.name(),
            &label,
            checker.as_deref(),
        )
        .map_err(|e| e.to_string())?;
        Ok(Run {
            run,
            rows,
            summary,
            baseline: None,
            plan: data.clone(),
            model: model.clone(),
        })
    })?;
    result.map_err(error)
}

impl Run {
    /// One pass over the rows, in order.
    fn each(&self, f: &mut dyn FnMut(&CycleLog, &CycleError)) -> PyResult<()> {
        self.rows.visit(f).map_err(error)
    }

    fn joints<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(&CycleLog) -> Joints,
    ) -> PyResult<Bound<'py, PyAny>> {
        self.vectors(py, |c, _| f(c))
    }

    fn vectors<'py, const N: usize>(
        &self,
        py: Python<'py>,
        f: impl Fn(&CycleLog, &CycleError) -> [f64; N],
    ) -> PyResult<Bound<'py, PyAny>> {
        let mut v = Vec::with_capacity(self.rows.len() * N);
        self.each(&mut |c, e| v.extend(f(c, e)))?;
        out(py, v, [self.rows.len(), N])
    }

    fn column<'py, T: numpy::Element>(
        &self,
        py: Python<'py>,
        f: impl Fn(&CycleLog, &CycleError) -> T,
    ) -> PyResult<Bound<'py, PyArray1<T>>> {
        let mut v = Vec::with_capacity(self.rows.len());
        self.each(&mut |c, e| v.push(f(c, e)))?;
        Ok(PyArray1::from_vec(py, v))
    }

    fn scalars<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(&CycleLog, &CycleError) -> f64,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.column(py, f)
    }

    fn ints<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(&CycleLog) -> i64,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        self.column(py, |c, _| f(c))
    }

    fn flags<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(&CycleLog) -> bool,
    ) -> PyResult<Bound<'py, PyArray1<bool>>> {
        self.column(py, |c, _| f(c))
    }
}

#[pymethods]
impl Run {
    fn __len__(&self) -> usize {
        self.rows.len()
    }

    /// Time of each cycle, seconds, `(N,)`.
    #[getter]
    fn t<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.scalars(py, |c, _| c.t_s)
    }
    /// Commanded joint positions, rad, `(N, 7)`.
    #[getter]
    fn q<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.joints(py, |c| c.q)
    }
    /// Backward-difference velocity of the commands, rad/s, `(N, 7)`.
    #[getter]
    fn qd<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.joints(py, |c| c.qd)
    }
    /// Backward-difference acceleration, rad/s^2, `(N, 7)`.
    #[getter]
    fn qdd<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.joints(py, |c| c.qdd)
    }
    /// Backward-difference jerk, rad/s^3, `(N, 7)`.
    #[getter]
    fn qddd<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.joints(py, |c| c.qddd)
    }
    /// The executor's reference before compensation, rad, `(N, 7)`.
    #[getter]
    fn q_ref<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.joints(py, |c| c.q_ref)
    }
    /// Measured positions (the simulated robot reports the previous command), rad, `(N, 7)`.
    #[getter]
    fn q_measured<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.joints(py, |c| c.q_measured)
    }
    /// Distance of the commanded target from where it should be, metres, `(N,)`.
    #[getter]
    fn error<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.scalars(py, |_, e| e.error_m)
    }
    /// Distance of the commanded target from the offset path, metres, `(N,)`.
    #[getter]
    fn path_distance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.scalars(py, |_, e| e.path_m)
    }
    /// Commanded target positions (FK of `q`), metres, `(N, 3)`.
    #[getter]
    fn position<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.vectors(py, |_, e| e.actual_m.into())
    }
    /// Expected target positions, metres, `(N, 3)`.
    #[getter]
    fn expected<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.vectors(py, |_, e| e.expected_m.into())
    }
    /// Path time of the reference, seconds, `(N,)`.
    #[getter]
    fn s<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.scalars(py, |c, _| c.s_s)
    }
    /// Path rate, `(N,)`.
    #[getter]
    fn rate<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.scalars(py, |c, _| c.rate)
    }
    /// Requested offset, metres, `(N,)`.
    #[getter]
    fn offset_m<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.scalars(py, |c, _| c.offset_m)
    }
    /// Force following: the measured normal force (tared), N, `(N,)` (NaN otherwise).
    #[getter]
    fn force_n<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.scalars(py, |c, _| c.force_n)
    }
    /// Simulated tissue: the tissue law's force (no noise), N, `(N,)` (NaN otherwise).
    #[getter]
    fn force_true_n<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.scalars(py, |c, _| c.force_true_n)
    }
    /// Force following: the target, N, `(N,)` (NaN otherwise).
    #[getter]
    fn force_target_n<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.scalars(py, |c, _| c.force_target_n)
    }
    /// Simulated tissue: where the undeformed skin lies along the normal, m, `(N,)`.
    #[getter]
    fn surface_m<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.scalars(py, |c, _| c.surface_m)
    }
    /// Force following: the probe is in contact, `(N,)`.
    #[getter]
    fn contact<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        self.flags(py, |c| c.contact)
    }
    /// Sampling point of each cycle's segment, `(N,)`.
    #[getter]
    fn point<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<i64>>> {
        self.ints(py, |c| i64::from(c.point))
    }
    /// Offset index of each cycle's target, `(N,)`.
    #[getter]
    fn offset_index<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<i64>>> {
        self.ints(py, |c| i64::from(c.offset_index))
    }
    /// The offset read was clamped, `(N,)`.
    #[getter]
    fn clamped<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        self.flags(py, |c| c.clamped)
    }
    /// No valid offset arrived, `(N,)`.
    #[getter]
    fn held<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        self.flags(py, |c| c.held)
    }
    /// The command broke a limit, `(N,)`.
    #[getter]
    fn violation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        self.flags(py, |c| c.violation)
    }
    /// The names of `table`'s columns (the header of `sim.csv`).
    #[getter]
    fn columns(&self) -> Vec<String> {
        csv_columns().into_iter().map(|(n, _)| n).collect()
    }
    /// Every column of `sim.csv`, unrounded, `(N, 66)`.
    #[getter]
    fn table<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let mut v = Vec::with_capacity(self.rows.len() * CSV_COLUMNS);
        self.each(&mut |c, e| csv_row(c, e, &mut v))?;
        out(py, v, [self.rows.len(), CSV_COLUMNS])
    }
    /// The path's end was reached and the motion came to rest.
    #[getter]
    fn finished(&self) -> bool {
        self.run.finished
    }
    /// Why the run ended, in words.
    #[getter]
    fn stop_reason(&self) -> String {
        self.run.stop_reason.clone()
    }
    /// `summary.json` of `flexpath simulate` as a dict.
    #[getter]
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_python(
            py,
            &flexpath_report::run::summary_with_baseline(&self.summary, self.baseline.as_ref()),
        )
    }
    /// Writes `sim.csv` (byte for byte what `flexpath simulate` writes).
    fn to_csv(&self, file: std::path::PathBuf) -> PyResult<()> {
        write_csv_rows(&file, &self.rows).map_err(error)
    }

    /// Writes the run as an MCAP file with ROS 2 messages (what `flexpath simulate --mcap`
    /// writes: joint states, /tf, poses, the path, the offset, the force, events, markers of
    /// the arm and of the plan's scene), for Foxglove, rerun and `ros2 bag play`.
    fn to_mcap(&self, file: std::path::PathBuf) -> PyResult<()> {
        let scene = self.plan.collision.as_ref().and_then(|c| c.scene.as_ref());
        let src = flexpath_report::mcap::McapSource {
            model: &self.model,
            plan: &self.plan,
            scene,
        };
        let summary = serde_json::to_value(&self.summary).map_err(error)?;
        let events = flexpath_report::mcap::events_of_summary(&summary);
        flexpath_report::mcap::write_run_rows(&file, &src, &self.rows, &events, false)
            .map(|_| ())
            .map_err(error)
    }

    fn __repr__(&self) -> String {
        format!(
            "Run({} cycles, {}, {} over a limit)",
            self.rows.len(),
            self.run.stop_reason,
            self.run.violation_cycles
        )
    }
}

/// A step-by-step executor: the 1 kHz loop of `simulate` and `flexpath run`, one cycle per
/// `step`, for a robot or simulator of your own. Make it with `Plan.executor(...)`; before the
/// first step the robot must be at `start_q`, at rest.
#[pyclass(module = "flexpath._core", unsendable)]
pub(crate) struct Executor {
    exec: RtExecutor<Arc<dyn PlanSource + Send + Sync>>,
    compensator: Box<dyn Compensator>,
    cycler: Cycler,
    stop: AtomicBool,
    q_prev: Joints,
    done: bool,
    /// Force following: the loop, fed by `step(force_n=...)` or `step(wrench=...)`.
    follower: Option<flexpath_rt::force::ForceFollower>,
}

/// The force loop fed with the force given to one `step` (a normal force, when given, instead
/// of the wrench).
struct Given<'a> {
    follower: &'a mut flexpath_rt::force::ForceFollower,
    force_n: Option<f64>,
}

impl flexpath_rt::control::OffsetSource for Given<'_> {
    fn poll(&mut self, point: u32, cycle: u64) -> Offset {
        self.follower.poll(point, cycle)
    }
    fn observe(&mut self, obs: &flexpath_rt::force::Observation) {
        self.follower.observe_one(&flexpath_rt::force::Observation {
            normal_force_n: self.force_n.or(obs.normal_force_n),
            ..*obs
        });
    }
    fn stop_request(&self) -> Option<flexpath_rt::control::StopReason> {
        self.follower
            .force_stop()
            .map(flexpath_rt::control::StopReason::Force)
    }
    fn force_status(&self) -> Option<flexpath_rt::force::ForceStatus> {
        Some(self.follower.status())
    }
}

impl std::fmt::Debug for Executor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Executor")
            .field("cycles", &self.cycler.cycles())
            .field("done", &self.done)
            .finish_non_exhaustive()
    }
}

impl Executor {
    pub(crate) fn new(
        plan: &Plan,
        options: &ExecOptions,
        guard: bool,
        force: Option<flexpath_rt::force::ForceConfig>,
        among: &RunScene,
    ) -> PyResult<Self> {
        let core = plan.plan.head();
        let follower = match force {
            Some(cfg) => {
                Some(flexpath_rt::force::ForceFollower::new(core, cfg, [0.0; 3]).map_err(error)?)
            }
            None => None,
        };
        let model = &plan.robot.model;
        let q0 = plan.plan.start_q()?;
        let (mut compensator, interpolation) =
            options.compensator(model.limits(), q0).map_err(error)?;
        let timing = options.timing().map_err(error)?;
        let checker = if guard {
            plan_checker(&plan.plan, model, among)?
        } else {
            None
        };
        if options.guard_strict && checker.is_none() {
            return Err(error("guard_strict needs a clearance guard: a plan made with collision checking (scene, clearance, or self-collision on an arm with capsules)"));
        }
        let run_options = RunOptions {
            guard: checker,
            guard_strict: options.guard_strict,
            ..RunOptions::default()
        };
        let exec =
            RtExecutor::with_options(plan.plan.source(), interpolation, &timing).map_err(error)?;
        let mut cycler = Cycler::new(model.limits(), compensator.as_ref(), &run_options);
        let start = exec.start_q();
        cycler.begin(compensator.as_mut(), start);
        Ok(Self {
            exec,
            compensator,
            cycler,
            stop: AtomicBool::new(false),
            q_prev: start,
            done: false,
            follower,
        })
    }
}

#[pymethods]
impl Executor {
    /// One 1 ms cycle. The offset for the next sampling point is `offset_m` (metres) or
    /// `offset_index`; neither holds the previous one. With force following (`Plan.executor(
    /// force=...)`) the offset comes from the force loop instead: give this cycle's measured
    /// normal force `force_n` (N, positive when pressing, tared) or the robot's external
    /// `wrench` (6 numbers, libfranka's `O_F_ext_hat_K`); neither counts as a missing sample.
    /// `q_measured` (rad) is only logged (default: the previous command, as a robot that
    /// follows exactly). Returns the command.
    #[pyo3(signature = (offset_m=None, offset_index=None, q_measured=None, force_n=None, wrench=None))]
    fn step(
        &mut self,
        offset_m: Option<f64>,
        offset_index: Option<i32>,
        q_measured: Option<ArrayIn<'_>>,
        force_n: Option<f64>,
        wrench: Option<Vec<f64>>,
    ) -> PyResult<Command> {
        let offset = match (offset_m, offset_index) {
            (Some(y), None) => Offset::Metres(y),
            (None, Some(k)) => Offset::Index(k),
            (None, None) => Offset::Missing,
            (Some(_), Some(_)) => {
                return Err(error("give either offset_m= or offset_index=, not both"))
            }
        };
        let forced = force_n.is_some() || wrench.is_some();
        if self.follower.is_some() && offset != Offset::Missing {
            return Err(error(
                "this executor follows the force: give force_n= or wrench=, not an offset",
            ));
        }
        if self.follower.is_none() && forced {
            return Err(error(
                "force_n= and wrench= are for an executor made with Plan.executor(force=...)",
            ));
        }
        let wrench = match wrench {
            Some(w) => Some(
                <[f64; 6]>::try_from(w.as_slice())
                    .map_err(|_| error(format!("wrench must have 6 numbers, got {}", w.len())))?,
            ),
            None => None,
        };
        let q_measured = match q_measured {
            Some(q) => joints(&q, "q_measured")?,
            None => self.q_prev,
        };
        let state = flexpath_rt::control::RobotState {
            wrench,
            ..flexpath_rt::control::RobotState::joints(q_measured, self.q_prev)
        };
        let out = match self.follower.as_mut() {
            Some(follower) => self.cycler.cycle(
                &mut self.exec,
                self.compensator.as_mut(),
                &mut Given { follower, force_n },
                &self.stop,
                &state,
            ),
            None => self.cycler.cycle(
                &mut self.exec,
                self.compensator.as_mut(),
                &mut |_: u32, _: u64| offset,
                &self.stop,
                &state,
            ),
        };
        self.q_prev = out.log.q;
        self.done |= out.done;
        Ok(Command {
            log: out.log,
            done: out.done,
        })
    }

    /// Force following: why the loop wants to stop (the ceiling, the surface out of range,
    /// lost samples), or None.
    #[getter]
    fn force_stop(&self) -> Option<String> {
        self.follower
            .as_ref()
            .and_then(|f| f.force_stop())
            .map(|s| s.to_string())
    }

    /// Asks for a stop along the path (as Ctrl-C in `flexpath run`): the path rate comes to
    /// rest within the limits and the offset is held; keep stepping until `done`.
    fn request_stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    /// The sampling point the current segment started at: the offset given to `step` is the
    /// one for the point after it (with a precomputed sequence `seq`, `seq[ex.point]`).
    #[getter]
    fn point(&self) -> u32 {
        self.exec.point()
    }

    /// Cycles stepped so far.
    #[getter]
    fn cycle(&self) -> u64 {
        self.cycler.cycles()
    }

    /// Where the robot must be before the first step, rad.
    #[getter]
    fn start_q<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vector(py, &self.exec.start_q())
    }

    /// The motion is at rest for good (the path's end, or a completed stop).
    #[getter]
    fn done(&self) -> bool {
        self.done
    }

    /// Offsets clamped so far (jumps larger than `d`, or outside the range).
    #[getter]
    fn clamps(&self) -> u64 {
        self.exec.clamp_count()
    }

    /// Cycles without a valid offset so far.
    #[getter]
    fn holds(&self) -> u64 {
        self.exec.hold_count()
    }
}

/// One cycle's command and what the loop saw.
#[pyclass(module = "flexpath._core", frozen)]
#[derive(Debug, Clone, Copy)]
pub(crate) struct Command {
    log: CycleLog,
    /// The motion is at rest for good: this is the last command.
    #[pyo3(get)]
    done: bool,
}

#[pymethods]
impl Command {
    /// Commanded joint positions, rad, `(7,)`.
    #[getter]
    fn q<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vector(py, &self.log.q)
    }
    /// Backward-difference velocity, rad/s, `(7,)`.
    #[getter]
    fn qd<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vector(py, &self.log.qd)
    }
    /// Backward-difference acceleration, rad/s^2, `(7,)`.
    #[getter]
    fn qdd<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vector(py, &self.log.qdd)
    }
    /// Backward-difference jerk, rad/s^3, `(7,)`.
    #[getter]
    fn qddd<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vector(py, &self.log.qddd)
    }
    /// The executor's reference, rad, `(7,)`.
    #[getter]
    fn q_ref<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vector(py, &self.log.q_ref)
    }
    /// Time after this cycle, seconds.
    #[getter]
    fn t(&self) -> f64 {
        self.log.t_s
    }
    /// Path time, seconds.
    #[getter]
    fn s(&self) -> f64 {
        self.log.s_s
    }
    /// Path rate.
    #[getter]
    fn rate(&self) -> f64 {
        self.log.rate
    }
    /// Sampling point of the segment.
    #[getter]
    fn point(&self) -> u32 {
        self.log.point
    }
    /// Offset index of the segment's target.
    #[getter]
    fn offset_index(&self) -> i32 {
        self.log.offset_index
    }
    /// Requested offset, metres.
    #[getter]
    fn offset_m(&self) -> f64 {
        self.log.offset_m
    }
    /// Force following: the normal force the loop saw this cycle (tared), N (NaN otherwise).
    #[getter]
    fn force_n(&self) -> f64 {
        self.log.force_n
    }
    /// Force following: the probe is in contact.
    #[getter]
    fn contact(&self) -> bool {
        self.log.contact
    }
    /// The offset read was clamped.
    #[getter]
    fn clamped(&self) -> bool {
        self.log.clamped
    }
    /// No valid offset arrived.
    #[getter]
    fn held(&self) -> bool {
        self.log.held
    }
    /// The command broke a limit.
    #[getter]
    fn violation(&self) -> bool {
        self.log.violation
    }

    fn __repr__(&self) -> String {
        format!(
            "Command(t={:.3}, point={}, offset_index={}, done={})",
            self.log.t_s, self.log.point, self.log.offset_index, self.done
        )
    }
}
