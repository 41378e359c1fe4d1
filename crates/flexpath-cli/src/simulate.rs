//! `flexpath simulate`.

use std::path::Path;

use anyhow::{bail, Context, Result};
use flexpath_core::plan::PlanHead;
use flexpath_core::RobotModel;
use flexpath_report::rows::RunRows;
use flexpath_report::run::{
    draw_run, draw_run_rows, summarize, summary_of_rows, write_csv, write_csv_rows, RunSummary,
};
use flexpath_rt::compensation::Compensator;
use flexpath_rt::executor::{Interpolation, Offset};
use flexpath_rt::setup::{self, CompensatorKind, ExecOptions, OffsetKind};
use flexpath_rt::{offsets, sim};

use crate::args::{CompensatorArg, ExecArgs, InterpolationArg, OffsetArgs, SimulateArgs};

pub(crate) mod soak;

fn read_offset_file(plan: &PlanHead, path: &Path) -> Result<Vec<Offset>> {
    Ok(offsets::from_series(plan, &read_offset_series(path)?))
}

/// An offsets file: a CSV with header `t,y` (metres) or `t,k` (offset index), one sample a row
/// (`nan` in metres is allowed: the executor holds the previous offset and counts it).
pub(crate) fn read_offset_series(path: &Path) -> Result<Vec<(f64, Offset)>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read offsets file {}", path.display()))?;
    setup::parse_offsets_csv(&text).with_context(|| format!("{}", path.display()))
}

pub(crate) fn offsets_for(a: &OffsetArgs, plan: &PlanHead) -> Result<(Vec<Offset>, String)> {
    let name = a.offsets.as_str();
    if let Some(kind) =
        OffsetKind::from_name(name, a.step, a.step_mm, a.amplitude, a.period, a.seed)
    {
        return Ok(kind.sequence(plan)?);
    }
    if name == "force" || name == "preload" {
        bail!(
            "--offsets {name} is not for this command: force following runs on simulated tissue \
             (`flexpath simulate --offsets force|preload`) or on a robot (`flexpath run --offsets \
             force`; `preload` is a simulation baseline only)"
        )
    }
    if name.starts_with("udp://") {
        bail!("live offsets ({name}) are for `flexpath run`; give a precomputed kind or a file")
    }
    Ok((
        read_offset_file(plan, Path::new(name))?,
        format!("file {name}"),
    ))
}

/// The execution options the flags ask for.
pub(crate) fn exec_options(a: &ExecArgs) -> ExecOptions {
    ExecOptions {
        compensator: match a.compensator {
            CompensatorArg::Paper => CompensatorKind::Paper,
            CompensatorArg::Ruckig => CompensatorKind::Ruckig,
        },
        manifold: matches!(a.interpolation, InterpolationArg::Manifold),
        q7_filter_s: a.q7_filter,
        limit_use: a.limit_use,
        ramp_limit_use: a.ramp_limit_use,
        ramp_max_s: a.ramp_max_s,
        guard_strict: a.guard_strict,
    }
}

/// The path rate's ramps the flags ask for.
pub(crate) fn timing_for(a: &ExecArgs) -> Result<flexpath_rt::executor::TimingOptions> {
    Ok(exec_options(a).timing()?)
}

/// The compensator and interpolation the flags ask for, at rest at `q0`.
pub(crate) fn compensator_for(
    a: &ExecArgs,
    model: &RobotModel,
    q0: flexpath_core::Joints,
) -> Result<(Box<dyn Compensator>, Interpolation)> {
    Ok(exec_options(a).compensator(model.limits(), q0)?)
}

/// Runs `simulate`; the robot is the plan's own unless `model` is given. With `--repeat N`
/// (N > 1) also the soak's summary.
pub(crate) fn run_simulate(
    a: &SimulateArgs,
    model: Option<&RobotModel>,
) -> Result<(RunSummary, Option<soak::SoakSummary>)> {
    // Read through a window of layers: memory does not grow with the path.
    let file = crate::planning::open_plan(&a.plan, false)?;
    let source = file.source();
    let plan: &PlanHead = &file;
    let own;
    let model = match model {
        Some(m) => m,
        None => {
            own = RobotModel::new(plan.robot.clone()).context("the plan's robot description")?;
            &own
        }
    };
    plan.check_robot(model)?;
    let checker =
        crate::planning::run_checker(plan, model, &a.scene, &a.plan)?.map(std::sync::Arc::new);
    if a.exec.guard_strict && checker.is_none() {
        bail!(
            "--guard-strict needs a clearance guard: a plan made with collision checking (--scene, \
             --clearance, or self-collision on an arm with capsules), or --scene FILE here"
        );
    }
    let contact = matches!(a.offsets.offsets.as_str(), "force" | "preload");
    let (seq, label) = if contact {
        (Vec::new(), String::new())
    } else {
        offsets_for(&a.offsets, plan)?
    };
    let q0 = source.node(plan.start).context("the plan's start node")?.q;
    if a.repeat == 0 {
        bail!("--repeat must be at least 1");
    }
    if a.repeat > 1 && contact {
        bail!("--repeat runs offsets sequences; force following on simulated tissue is not repeated yet");
    }
    let mut soak = (a.repeat > 1).then(soak::Soak::new);
    if let Some(t) = a.stop_at {
        if !(t.is_finite() && t >= 0.0) {
            bail!("--stop-at must be a time in seconds, at least 0, got {t}");
        }
    }
    let options = flexpath_rt::control::RunOptions {
        stop_at_s: a.stop_at,
        guard: checker.clone(),
        guard_strict: a.exec.guard_strict,
        ..flexpath_rt::control::RunOptions::default()
    };
    // One run of the offsets sequence with a fresh compensator at rest at the start: each of
    // the soak's repetitions before the last, held in memory.
    let sequence_run = || -> Result<sim::RunResult> {
        let (mut comp, interpolation) = compensator_for(&a.exec, model, q0)?;
        let run = sim::simulate_opts(
            source,
            model.limits(),
            comp.as_mut(),
            &mut sim::sequence(&seq),
            interpolation,
            &timing_for(&a.exec)?,
            &options,
        )?;
        Ok(run)
    };
    if let Some(soak) = &mut soak {
        for _ in 1..a.repeat {
            let run = sequence_run()?;
            soak.add(&run, run.log.iter().map(|c| c.compute_ns).collect());
        }
    }
    // The compensator's name for the summary (the runs build their own).
    let (comp, _) = compensator_for(&a.exec, model, q0)?;
    // After the run, the plan's window of decoded blocks goes: what is written needs only
    // the plan's head.
    let release = |file: crate::planning::PlanFile| {
        let read = file.describe();
        let head: PlanHead = PlanHead::clone(&file);
        (head, read)
    };
    if contact {
        // Force following on simulated tissue: the run's rows (and its position-only
        // baseline's) go to temporary files as they are made.
        let t = flexpath_report::run::simulate_on_tissue_rows(
            source,
            model,
            &exec_options(&a.exec),
            &contact_sim(a, plan)?,
            &a.force.config(),
            a.offsets.offsets == "preload",
            &options,
            &std::sync::atomic::AtomicBool::new(false),
        )?;
        let (head, plan_read) = release(file);
        let plan = &head;
        let done = Done {
            a,
            model,
            plan,
            plan_read,
            checker: checker.as_deref(),
            compensator: comp.name(),
        };
        let summary = done.write(&t.run, &t.rows, &t.label, Some(t.force.clone()))?;
        if !a.no_plots {
            if let Some(f) = &summary.force {
                use flexpath_report::force::{ForceRun, ForceTrace};
                let trace = ForceTrace::of_rows(&t.rows)?;
                let baseline = t
                    .baseline
                    .as_ref()
                    .map(|b| ForceTrace::of_rows(&b.rows))
                    .transpose()?;
                let mut runs = vec![ForceRun {
                    label: if a.offsets.offsets == "force" {
                        "force following"
                    } else {
                        "position only (preload)"
                    },
                    trace: &trace,
                }];
                if let Some(b) = &baseline {
                    runs.push(ForceRun {
                        label: "position only (preload), same tissue",
                        trace: b,
                    });
                }
                flexpath_report::force::draw_force_figure(
                    &a.out,
                    "fig_force",
                    &runs,
                    f.target_used_n,
                    f.ceiling_n,
                    &format!("Contact force: {}", t.label),
                )?;
            }
        }
        if let Some(b) = &t.baseline {
            crate::write_summary(
                &a.out,
                &flexpath_report::run::summary_with_baseline(&summary, Some(&b.force)),
            )?;
        }
        return Ok((summary, None));
    }
    // The run written out: each cycle's row goes, with its Cartesian errors, to a temporary
    // file as it is made, so that memory does not grow with the path.
    let mut spill = flexpath_report::rows::Spill::new()
        .context("cannot make a temporary file for the run's log (in $TMPDIR)")?;
    let mut spill_error = None;
    let mut compute_ns = Vec::new();
    let run = {
        let (mut comp, interpolation) = compensator_for(&a.exec, model, q0)?;
        sim::simulate_on_logged(
            source,
            model.limits(),
            comp.as_mut(),
            &mut sim::sequence(&seq),
            &mut flexpath_rt::control::FollowingRobot::new(q0),
            interpolation,
            &timing_for(&a.exec)?,
            &options,
            &std::sync::atomic::AtomicBool::new(false),
            &mut |c| {
                if soak.is_some() {
                    compute_ns.push(c.compute_ns);
                }
                if spill_error.is_none() {
                    let e = flexpath_report::run::cycle_error(plan, model, c);
                    spill_error = spill.push(c, &e).err();
                }
            },
        )?
    };
    if let Some(e) = spill_error {
        return Err(e).context("cannot write the run's log to its temporary file (in $TMPDIR)");
    }
    let rows = spill
        .finish()
        .context("cannot write the run's log to its temporary file (in $TMPDIR)")?;
    let (head, plan_read) = release(file);
    let done = Done {
        a,
        model,
        plan: &head,
        plan_read,
        checker: checker.as_deref(),
        compensator: comp.name(),
    };
    let summary = done.write(&run, &rows, &label, None)?;
    let soak = soak
        .map(|mut s| {
            s.add(&run, compute_ns);
            s.write(&a.out)
        })
        .transpose()?;
    Ok((summary, soak))
}

/// What `simulate` writes of a run, whatever holds its rows.
struct Done<'a> {
    a: &'a SimulateArgs,
    model: &'a RobotModel,
    plan: &'a PlanHead,
    /// How the plan was read (`summary.json` `plan_read`).
    plan_read: String,
    checker: Option<&'a flexpath_core::collision::Checker>,
    compensator: &'a str,
}

impl Done<'_> {
    /// Writes `sim.csv`, `summary.json`, the figures and the 3D view (unless `--no-plots`)
    /// and `run.mcap` (with `--mcap`) of `run`, whose rows are `rows`; returns the summary.
    fn write<R: RunRows + ?Sized>(
        &self,
        run: &sim::RunResult,
        rows: &R,
        label: &str,
        force: Option<flexpath_report::run::ForceSummary>,
    ) -> Result<RunSummary>
    where
        R::Error: Into<flexpath_report::Error>,
    {
        let (a, model, plan) = (self.a, self.model, self.plan);
        let report = |e: R::Error| anyhow::Error::from(e.into());
        let mut summary = summary_of_rows(
            model,
            plan,
            run,
            rows,
            self.compensator,
            label,
            self.checker,
        )
        .map_err(report)?;
        summary.force = force;
        summary.plan = Some(flexpath_report::run::PlanFile::of(&a.plan)?);
        summary.plan_read = Some(self.plan_read.clone());
        std::fs::create_dir_all(&a.out)
            .with_context(|| format!("cannot create {}", a.out.display()))?;
        write_csv_rows(&a.out.join("sim.csv"), rows)?;
        crate::write_summary(&a.out, &summary)?;
        if !a.no_plots {
            let scene = crate::planning::scene_spec_for_run(plan, &a.scene)?;
            flexpath_report::view::write_view(
                &a.out.join("view.html"),
                &format!(
                    "flexpath view: {}, {} compensator, {label}",
                    model.name(),
                    self.compensator
                ),
                model,
                plan,
                scene.as_ref(),
                &flexpath_report::view::run_moments_rows(rows).map_err(report)?,
            )?;
            draw_run_rows(
                &a.out,
                model,
                rows,
                &format!("{}, {label}", self.compensator),
            )?;
        }
        if a.mcap {
            let scene = crate::planning::scene_spec_for_run(plan, &a.scene)?;
            let stats = crate::mcap_export::write_run_mcap(
                &a.out,
                &flexpath_report::mcap::McapSource {
                    model,
                    plan,
                    scene: scene.as_ref(),
                },
                rows,
                &summary,
                false,
            )?;
            println!("  {}", crate::mcap_export::describe(&stats));
        }
        Ok(summary)
    }
}

/// The simulated contact the flags ask for, checked against the plan's offset band.
fn contact_sim(a: &SimulateArgs, plan: &PlanHead) -> Result<flexpath_rt::contact::ContactSim> {
    let t = &a.tissue;
    Ok(flexpath_rt::contact::ContactSim::from_settings(
        plan,
        &t.tissue,
        &t.surface,
        t.force_noise,
        &t.force_bias,
        t.servo_lag,
        t.arm_stiffness,
        a.offsets.seed,
    )?)
}

pub(crate) fn print_summary(s: &RunSummary, out: &Path, plots: bool) {
    println!(
        "simulate ({}, offsets {}): {} after {} cycles; {} cycles over a limit",
        s.compensator,
        s.offsets,
        if s.finished {
            "finished"
        } else if s.stop.mode == "path" {
            "stopped on request"
        } else {
            "DID NOT FINISH"
        },
        s.cycles,
        s.cycles_over_limit
    );
    let worst = |v: &[f64; 7]| v.iter().copied().fold(0.0, f64::max);
    println!(
        "  largest use of the limits: q {:.3}, qd {:.3}, qdd {:.3}, qddd {:.3}",
        worst(&s.max_ratio.q),
        worst(&s.max_ratio.qd),
        worst(&s.max_ratio.qdd),
        worst(&s.max_ratio.qddd)
    );
    println!(
        "  distance from the offset path over the whole run: max {:.3e} m, RMS {:.3e} m; \
         time-indexed error max {:.3e} m (steady part {:.3e} m; interpolation max {:.3e}, compensation max {:.3e})",
        s.path_distance.max_m,
        s.path_distance.rms_m,
        s.error.max_m,
        s.steady_error.max_m,
        s.interpolation_error.max_m,
        s.compensation_error.max_m
    );
    let m = &s.smoothness;
    println!(
        "  smoothness: p99 of max_j |qdd|/limit {:.4}, of max_j |qddd|/limit {:.4} (steady {:.4} / {:.4}); \
         acceleration sign changes per s (steady) {:.0}..{:.0}",
        m.qdd_p99,
        m.qddd_p99,
        m.steady_qdd_p99,
        m.steady_qddd_p99,
        m.steady_qdd_sign_changes_per_s.iter().copied().fold(f64::INFINITY, f64::min),
        m.steady_qdd_sign_changes_per_s.iter().copied().fold(0.0, f64::max)
    );
    println!(
        "  duration {:.3} s{}; stop: {} (mode {}{})",
        s.duration.run_s,
        if s.finished {
            format!(
                " for a {:.3} s path (+{:.3} s)",
                s.duration.path_s, s.duration.extra_s
            )
        } else {
            String::new()
        },
        s.stop.reason,
        s.stop.mode,
        match (s.stop.requested_at_s, s.stop.time_to_rest_s, s.stop.max_path_distance_m) {
            (Some(r), Some(t), Some(d)) => format!(
                ", requested at {r:.3} s, at rest {t:.3} s later, at most {d:.3e} m from the path meanwhile"
            ),
            _ => String::new(),
        }
    );
    println!(
        "  offsets clamped {}, held {}; compute per cycle: median {:.2} us, p99 {:.2} us, max {:.2} us",
        s.clamps, s.holds, s.compute.median_us, s.compute.p99_us, s.compute.max_us
    );
    let b = &s.offset_bound;
    if b.max_m > 0.0 {
        println!(
            "  unavoidable under these offsets (estimate): {:.3e} m at t = {:.2} s (offset velocity step {:.3} m/s, tool acceleration along the normal at most {:.1} m/s^2)",
            b.max_m, b.t_s, b.dv_m_s, b.accel_m_s2
        );
    }
    if let Some(c) = &s.clearance {
        let mm =
            |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{:.1} mm", v * 1e3));
        println!(
            "  clearance of every command: scene {}, self {}; {} commands closer than required; certified margin of the whole motion {}; the guard's (every command's motion and joint-brake box) {}{}",
            mm(c.min_scene_m),
            mm(c.min_self_m),
            c.below,
            mm(c.certified_margin_m),
            mm(s.guard_margin_m),
            if c.worst.is_empty() {
                String::new()
            } else {
                format!(" (worst: {})", c.worst.join("; "))
            }
        );
    }
    if let Some(f) = &s.fault {
        println!("  fault: {f}");
    }
    if let Some(r) = &s.plan_read {
        println!("  plan read {r}");
    }
    println!(
        "  {}",
        wrote(
            out,
            "sim.csv",
            if plots {
                "figures and view.html (3D)"
            } else {
                ""
            }
        )
    );
}

/// What a run wrote into `out`: the log `csv`, summary.json, and `plots` (empty: none, as
/// with --no-plots).
pub(crate) fn wrote(out: &Path, csv: &str, plots: &str) -> String {
    if plots.is_empty() {
        format!(
            "wrote {}/{csv} and summary.json (no figures: --no-plots)",
            out.display()
        )
    } else {
        format!("wrote {}/{csv}, summary.json, {plots}", out.display())
    }
}

/// Runs `baseline` on `model` (without one: the plan's robot, or the Panda).
pub(crate) fn run_baseline(
    a: &crate::args::BaselineArgs,
    model: Option<RobotModel>,
) -> Result<bool> {
    use flexpath_rt::baseline::{run_baseline_from, BaselineConfig, NullSpace};
    // The follower needs the plan's path, grid and start configuration, not its nodes: a plan
    // file is checked in one pass and only its start node read. Without one, the path is
    // planned into a temporary plan file, block by block as `flexpath plan` writes one (so
    // the plan is never whole in memory), and read the same way.
    let mut planned = None;
    let (plan_file, model) = match &a.plan {
        Some(f) => (f.as_path(), model),
        None => {
            let model = model.unwrap_or_else(RobotModel::panda);
            let grid = crate::planning::grid_spec(&a.grid)?;
            let path = crate::planning::load_path(&a.path, grid.dt_s)?;
            let cfg = flexpath_core::plan::PlanConfig {
                grid,
                ..flexpath_core::plan::PlanConfig::default()
            };
            let temp_error = || "cannot write the temporary plan file (in $TMPDIR)";
            let mut temp = tempfile::NamedTempFile::new().with_context(temp_error)?;
            let (head, _, _) = {
                let mut out = std::io::BufWriter::new(temp.as_file_mut());
                let written = flexpath_core::plan::plan_to_file(
                    &model,
                    &path,
                    &cfg,
                    &mut crate::planning::Bar::default(),
                    &mut out,
                )?;
                std::io::Write::flush(&mut out).with_context(temp_error)?;
                written
            };
            println!(
                "planned the path for its start configuration and offset grid (d = {})",
                head.d
            );
            (planned.insert(temp).path(), Some(model))
        }
    };
    let (head, q0, model) = {
        let file = crate::planning::open_plan_to_walk(plan_file)?;
        let source = file.source();
        let q0 = source
            .node(source.head().start)
            .context("the plan's start node")?
            .q;
        let model = match model {
            Some(m) => m,
            None => RobotModel::new(source.head().robot.clone())
                .context("the plan's robot description")?,
        };
        (source.head().clone(), q0, model)
    };
    let (plan, model) = (&head, &model);
    plan.check_robot(model)?;
    let (seq, label) = offsets_for(&a.offsets, plan)?;
    if !(a.time_scale >= 1.0 && a.time_scale.is_finite()) {
        bail!("--time-scale must be at least 1");
    }
    let cfg = BaselineConfig {
        time_scale: a.time_scale,
        ramp_s: a.ramp.max(0.0),
        nullspace: match a.nullspace {
            crate::args::NullSpaceArg::None => NullSpace::None,
            crate::args::NullSpaceArg::Center => NullSpace::Center { gain: 1.0 },
        },
        ..BaselineConfig::default()
    };
    let result = run_baseline_from(model, plan, q0, &seq, &cfg);
    let run = result.to_run();
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let stop = result.stop.map(|s| {
        serde_json::json!({
            "t_s": s.t_s,
            "path_fraction": s.path_fraction,
            "joint": s.joint,
            "limit": s.limit.to_string(),
        })
    });
    // The same CSV, summary and figures as `simulate` (errors against the follower's own
    // target; all of it counts as compensation error), plus the stop report.
    let errors = flexpath_report::run::errors_from_positions(
        &flexpath_rt::baseline::baseline_errors(model, &result),
    );
    let mut summary = serde_json::to_value(summarize(
        model,
        plan,
        &run,
        &errors,
        "baseline (damped least squares)",
        &label,
    ))?;
    if let Some(obj) = summary.as_object_mut() {
        obj.insert("time_scale".into(), serde_json::json!(a.time_scale));
        obj.insert("ramp_s".into(), serde_json::json!(a.ramp));
        obj.insert("stop".into(), stop.unwrap_or(serde_json::Value::Null));
    }
    crate::write_summary(&a.out, &summary)?;
    write_csv(&a.out.join("baseline.csv"), &run, &errors)?;
    if run.log.len() >= 2 {
        draw_run(
            &a.out,
            model,
            &run,
            &errors,
            &format!("baseline, {label}, time scale {}", a.time_scale),
        )?;
    }
    match result.stop {
        Some(s) => println!(
            "baseline ({label}, time scale {}): STOPPED at t = {:.3} s ({:.1} % of the path): joint {} would break its {} limit",
            a.time_scale,
            s.t_s,
            100.0 * s.path_fraction,
            s.joint,
            s.limit
        ),
        None => println!("baseline ({label}, time scale {}): reached the end of the path", a.time_scale),
    }
    println!(
        "  wrote {}/summary.json, baseline.csv and figures",
        a.out.display()
    );
    Ok(result.stop.is_none())
}
