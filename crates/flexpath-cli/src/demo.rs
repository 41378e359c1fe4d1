//! `flexpath demo`: the paper's experiments in one command, with a report.

use std::path::Path as FsPath;

use anyhow::{Context, Result};
use flexpath_core::path::Path;
use flexpath_core::plan::{self, GridSpec, Plan, PlanConfig};
use flexpath_core::verify::verify;
use flexpath_core::RobotModel;
use flexpath_report::html::{write_report, Figure, Lead, Row};
use flexpath_report::run::{
    analyse, draw_joint_comparison, draw_joints_figure, draw_run, summarize, write_csv, RunSummary,
};
use flexpath_rt::baseline::{run_baseline, BaselineConfig, BaselineResult};
use flexpath_rt::control::RunOptions;
use flexpath_rt::executor::Offset;
use flexpath_rt::setup::{CompensatorKind, ExecOptions};
use flexpath_rt::{offsets, sim};
use indicatif::{ProgressBar, ProgressStyle};

use crate::args::{DemoArgs, KUKA_PROBE_TURNS};
use crate::planning::Bar;
use flexpath_core::ik::RedundantIk as _;

fn figure(dir: &str, name: &str, caption: &str) -> Figure {
    Figure {
        png: format!("{dir}{name}.png"),
        svg: Some(format!("{dir}{name}.svg")),
        caption: caption.to_string(),
    }
}

pub(crate) struct SimCase {
    pub(crate) dir: String,
    pub(crate) summary: RunSummary,
    pub(crate) run: sim::RunResult,
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn simulate_case(
    model: &RobotModel,
    p: &Plan,
    out: &FsPath,
    comp: &str,
    kind: &str,
    seq: &[Offset],
    label: &str,
    stop_at_s: Option<f64>,
    guard: Option<std::sync::Arc<flexpath_core::collision::Checker>>,
    scene: Option<&flexpath_core::collision::scene::SceneSpec>,
) -> Result<SimCase> {
    let q0 = p.nodes[p.start as usize].q;
    // What `flexpath simulate` does by default (the shared margin, `--limit-use`, included).
    let exec = ExecOptions {
        compensator: if comp == "paper" {
            CompensatorKind::Paper
        } else {
            CompensatorKind::Ruckig
        },
        ..ExecOptions::default()
    };
    let (mut c, interp) = exec.compensator(model.limits(), q0)?;
    let run = sim::simulate_opts(
        p,
        model.limits(),
        c.as_mut(),
        &mut sim::sequence(seq),
        interp,
        &exec.timing()?,
        &RunOptions {
            stop_at_s,
            guard,
            ..RunOptions::default()
        },
    )?;
    let errors = analyse(p, model, &run);
    let dir = format!("sim-{comp}-{kind}/");
    let path = out.join(&dir);
    std::fs::create_dir_all(&path)?;
    write_csv(&path.join("sim.csv"), &run, &errors)?;
    let summary = summarize(model, p, &run, &errors, c.name(), label);
    crate::write_summary(&path, &summary)?;
    draw_run(&path, model, &run, &errors, &format!("{comp}, {label}"))?;
    flexpath_report::view::write_view(
        &path.join("view.html"),
        &format!(
            "flexpath view: {}, {comp} compensator, {label}",
            model.name()
        ),
        model,
        p,
        scene,
        &flexpath_report::view::run_moments(&run),
    )?;
    crate::mcap_export::write_run_mcap(
        &path,
        &flexpath_report::mcap::McapSource {
            model,
            plan: p,
            scene,
        },
        &flexpath_report::rows::InMemory::new(&run.log, &errors),
        &summary,
        false,
    )?;
    Ok(SimCase { dir, summary, run })
}

fn baseline_case(
    model: &RobotModel,
    p: &Plan,
    out: &FsPath,
    name: &str,
    seq: &[Offset],
    cfg: &BaselineConfig,
    label: &str,
) -> Result<(String, BaselineResult, sim::RunResult)> {
    let b = run_baseline(model, p, seq, cfg);
    let run = b.to_run();
    let dir = format!("baseline-{name}/");
    let path = out.join(&dir);
    std::fs::create_dir_all(&path)?;
    let errors = flexpath_report::run::errors_from_positions(
        &flexpath_rt::baseline::baseline_errors(model, &b),
    );
    write_csv(&path.join("baseline.csv"), &run, &errors)?;
    draw_joints_figure(&path, model, &run, &format!("baseline, {label}"))?;
    Ok((dir, b, run))
}

fn stop_text(b: &BaselineResult) -> String {
    match b.stop {
        Some(s) => format!(
            "stopped at t = {:.3} s ({:.1} % of the path): joint {} would break its {} limit",
            s.t_s,
            100.0 * s.path_fraction,
            s.joint,
            s.limit
        ),
        None => "reached the end of the path".into(),
    }
}

/// What a person reads first about a run: how far from the path, how smooth, how it ended.
/// The position-only baseline's force from a force run's `summary.json`, in words.
fn baseline_of(dir: &FsPath) -> Option<String> {
    let text = std::fs::read_to_string(dir.join("summary.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let b = &v["force"]["baseline"];
    Some(format!(
        "; the position-only preload on the same tissue: up to {:.1} N, contact lost {:.2} s",
        b["max_n"].as_f64()?,
        b["contact_lost_s"].as_f64()?
    ))
}

/// `flexpath simulate PLAN --offsets force --surface SURFACE --out DIR` (the tissue and force
/// settings at their defaults, the plan's own robot).
fn force_case(plan: &FsPath, out: &FsPath, surface: &str) -> Result<RunSummary> {
    use clap::Parser;
    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        sim: crate::args::SimulateArgs,
    }
    let w = Wrap::try_parse_from([
        std::ffi::OsStr::new("simulate"),
        plan.as_os_str(),
        "--offsets".as_ref(),
        "force".as_ref(),
        "--surface".as_ref(),
        surface.as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
        "--mcap".as_ref(),
    ])?;
    // The plan's own robot (the patient scan's has the probe as its tool).
    crate::simulate::run_simulate(&w.sim, None).map(|(s, _)| s)
}

pub(crate) fn motion_line(s: &RunSummary) -> String {
    let m = &s.smoothness;
    let stop = match (
        s.stop.requested_at_s,
        s.stop.time_to_rest_s,
        s.stop.max_path_distance_m,
    ) {
        (Some(r), Some(t), Some(d)) => format!(
            "stop at {r:.1} s ({}): at rest {t:.2} s later, {d:.1e} m from the path meanwhile",
            s.stop.mode
        ),
        _ if s.finished => format!("finished, +{:.2} s over the path", s.duration.extra_s),
        _ => format!("DID NOT FINISH ({})", s.stop.reason),
    };
    format!(
        "{:.1e} m from the offset path over the whole run (time-indexed {:.1e} m; {:.1e} m at path \
         rate 1); p99 qdd/limit {:.3} over the whole run ({:.3} at path rate 1), qddd/limit {:.3}; \
         {} cycles over a limit; {stop}",
        s.path_distance.max_m,
        s.error.max_m,
        s.steady_error.max_m,
        m.qdd_p99,
        m.steady_qdd_p99,
        m.qddd_p99,
        s.cycles_over_limit
    )
}

/// The demo's circle for a robot: its centre and probe turns, where the paper's do not fit.
fn demo_circle(model: &RobotModel, ik: &flexpath_core::ik::ArmIk) -> ([f64; 3], f64) {
    use flexpath_core::ik::ArmIk;
    let paper = flexpath_core::path::PAPER_CIRCLE_CENTER_M;
    match (ik, model.name()) {
        (ArmIk::Srs(_), _) => (paper, KUKA_PROBE_TURNS),
        // Measured (BENCHMARKS.md, "Arms"): at the paper's centre the circle is at the edge of
        // their reach (xArm7: d = 0; Gen3: no plan).
        (_, "xarm7") => ([0.45, 0.0, 0.3], 1.0),
        (_, "gen3") => ([0.5, 0.0, 0.2], KUKA_PROBE_TURNS),
        _ => (paper, 1.0),
    }
}

pub(crate) fn run_demo(a: &DemoArgs) -> Result<()> {
    let model = crate::load_robot(&a.robot).with_context(|| {
        format!(
            "the demo runs on a built-in robot ({}) or a robot file, not `{}`",
            RobotModel::BUILTIN_NAMES.join(", "),
            a.robot
        )
    })?;
    let ik = flexpath_core::ik::ArmIk::new(&model)
        .with_context(|| format!("no IK for robot {}", model.name()))?;
    let param = ik.parameter().name;
    let (default_center, default_turns) = demo_circle(&model, &ik);
    let center = match a.circle_center.as_deref() {
        None => default_center,
        Some(&[x, y, z]) => [x, y, z],
        Some(_) => anyhow::bail!("--circle-center needs three numbers x,y,z in metres"),
    };
    let turns = a.probe_turns.unwrap_or(default_turns);
    let mut path_name = "paper circle (10 s)".to_string();
    let paper = flexpath_core::path::PAPER_CIRCLE_CENTER_M;
    if center
        .iter()
        .zip(&paper)
        .any(|(a, b)| (a - b).abs() > 1e-12)
    {
        path_name += &format!(
            " centred at ({}, {}, {}) m",
            center[0], center[1], center[2]
        );
    }
    if (turns - 1.0).abs() > 1e-12 {
        path_name += &format!(" with {turns} probe turns");
    }
    let (dt, m, name) = if a.tiny {
        (0.02, 240, "test configuration")
    } else if a.quick {
        (0.01, 360, "quick configuration")
    } else {
        (0.01, 720, "headline configuration H")
    };
    let mut grid = GridSpec {
        dt_s: dt,
        param_samples: m,
        ..GridSpec::default()
    };
    // A sample count at which an edge could use less than half of the parameter joint's
    // velocity limit (the Gen3's q3 at 360 samples could not move at all) gives way to the
    // nearest that uses the most of it (`plan::param_velocity_use`), and the demo says so.
    let mut m = m;
    let mut resampled = None;
    if let Some(u) = plan::param_velocity_use(&model, &grid)? {
        if u.share < 0.5 {
            resampled = Some(format!(
                "  ({m} samples would let an edge use {:.0} % of {param}'s velocity limit; {} use {:.1} %)",
                100.0 * u.share,
                u.suggested_samples,
                100.0 * u.suggested_share
            ));
            m = u.suggested_samples;
            grid.param_samples = m;
        }
    }
    println!(
        "flexpath demo ({name}, robot {}): {path_name}, dt = {} ms, {m} {param} samples, offsets -20..20 mm in {} steps, all branches",
        model.name(),
        dt * 1e3,
        2 * grid.offset_steps + 1
    );
    if let Some(r) = resampled {
        println!("{r}");
    }
    let out = &a.out;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let stages = ProgressBar::new(9);
    stages.set_style(
        ProgressStyle::with_template("demo [{bar:30}] {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );

    stages.set_message("planning");
    let path = Path::paper_circle_with(10.0, dt, center, turns)?;
    let cfg = PlanConfig {
        grid: grid.clone(),
        ..PlanConfig::default()
    };
    let (p, stats) = plan::plan(&model, &path, &cfg, &mut Bar::default())?;
    let plan_file = out.join("plan.fxp");
    p.write_to(std::io::BufWriter::new(std::fs::File::create(&plan_file)?))?;
    let plan_bytes = std::fs::metadata(&plan_file).map(|m| m.len()).unwrap_or(0);
    stages.inc(1);

    stages.set_message("verifying");
    let report = verify(&p).map_err(|v| anyhow::anyhow!("the plan failed verification: {v}"))?;
    stages.inc(1);

    stages.set_message("feasibility map");
    let map = plan::feasibility_map(&model, &path, &grid, None, true, &mut Bar::default())?;
    flexpath_report::map::draw_feasibility(
        &map,
        flexpath_report::map::MapColor::L,
        &out.join("map"),
    )?;
    stages.inc(1);

    let seqs = [
        ("zero", offsets::zero(&p), "zero".to_string()),
        (
            "sine",
            offsets::sine(&p, 0.01, 4.0),
            "breathing: sine 10 mm, period 4 s".to_string(),
        ),
        (
            "walk",
            offsets::random_metres(&p, 2e-4, 1),
            "random walk, steps up to 0.2 mm, seed 1".to_string(),
        ),
    ];
    let mut sims = Vec::new();
    for comp in ["paper", "ruckig"] {
        stages.set_message(format!("simulating ({comp})"));
        for (kind, seq, label) in &seqs {
            sims.push(simulate_case(
                &model, &p, out, comp, kind, seq, label, None, None, None,
            )?);
        }
        stages.inc(1);
    }
    // A stop requested at 5 s (as Ctrl-C would on a robot), under breathing.
    sims.push(simulate_case(
        &model,
        &p,
        out,
        "paper",
        "stop",
        &seqs[1].1,
        "breathing, stop requested at 5 s",
        Some(5.0),
        None,
        None,
    )?);

    stages.set_message("baseline");
    let fast = BaselineConfig::default();
    let slow = BaselineConfig {
        time_scale: 2.0,
        ramp_s: 0.5,
        ..BaselineConfig::default()
    };
    let zero = offsets::zero(&p);
    let (b_fast_dir, b_fast, _) = baseline_case(
        &model,
        &p,
        out,
        "full-speed",
        &zero,
        &fast,
        "zero, full speed",
    )?;
    let (b_slow_dir, b_slow, _) = baseline_case(
        &model,
        &p,
        out,
        "slowed",
        &zero,
        &slow,
        "zero, half speed, 0.5 s ramp",
    )?;
    let smooth = BaselineConfig {
        ramp_s: 0.5,
        ..BaselineConfig::default()
    };
    // Offsets that step by d between the range ends: the plan's guarantee, the follower's end.
    let bang = offsets::bang(&p);
    let (b_sine_dir, b_sine, b_sine_run) = baseline_case(
        &model,
        &p,
        out,
        "bang",
        &bang,
        &smooth,
        "offsets stepping by d, 0.5 s ramp",
    )?;
    let plan_bang = simulate_case(
        &model,
        &p,
        out,
        "paper",
        "bang",
        &bang,
        "bang between the range ends at +-d",
        None,
        None,
        None,
    )?;
    let joint = b_sine.stop.map_or(7, |s| s.joint);
    draw_joint_comparison(
        out,
        "fig8_10_joint_compare",
        &model,
        joint - 1,
        &[
            ("baseline (offsets stepping by d)", &b_sine_run),
            ("plan (paper compensator, same offsets)", &plan_bang.run),
        ],
    )?;
    sims.push(plan_bang);
    stages.inc(1);

    stages.set_message("patient scan (collision-aware)");
    // The patient scan needs the arm's collision capsules (every built-in arm has them).
    let patient = if model.spec().geometry.is_some() {
        Some(crate::patient::run(
            out,
            dt,
            if a.tiny { 120 } else { 360 },
            &model,
        )?)
    } else {
        None
    };
    stages.inc(1);

    stages.set_message("report");
    let step_mm = (grid.offset_max_m - grid.offset_min_m) / (2.0 * grid.offset_steps as f64) * 1e3;
    let mut rows = vec![
        Row {
            label: "configuration".into(),
            value: format!(
                "{name}, robot {}, {path_name}: dt {} ms, {m} {param} samples, {} offsets of {step_mm} mm",
                model.name(),
                dt * 1e3,
                2 * grid.offset_steps + 1
            ),
        },
        Row {
            label: "d_max".into(),
            value: format!(
                "{} offset steps = {:.1} mm per {} ms = {:.0} mm/s",
                p.d,
                f64::from(p.d) * step_mm,
                dt * 1e3,
                f64::from(p.d) * step_mm / dt
            ),
        },
        Row {
            label: "planning".into(),
            value: format!(
                "{:.2} s ({:.2} s IK); {} nodes built, {} kept; plan file {:.1} MiB",
                stats.total_s,
                stats.ik_s,
                stats.nodes_built,
                stats.nodes_kept,
                plan_bytes as f64 / 1048576.0
            ),
        },
        Row {
            label: "verification".into(),
            value: format!(
                "passed: {} nodes, {} edges, FK error <= {:.1e} m",
                report.nodes_checked, report.edges_checked, report.max_position_error_m
            ),
        },
    ];
    for s in &sims {
        rows.push(Row {
            label: format!("simulate {}, {}", s.summary.compensator, s.summary.offsets),
            value: motion_line(&s.summary),
        });
    }
    for (label, b) in [
        ("baseline, full speed", &b_fast),
        ("baseline, half speed with ramp", &b_slow),
        ("baseline, offsets stepping by d", &b_sine),
    ] {
        rows.push(Row {
            label: label.into(),
            value: stop_text(b),
        });
    }
    let mut sections = vec![(
        "Feasibility (Figs. 3 and 4)".to_string(),
        vec![
            figure(
                "map/",
                "fig3_feasibility_t_q7",
                &format!("IK nodes over (t, {param}) at zero offset, coloured by L"),
            ),
            figure(
                "map/",
                "fig4_feasibility_t_y_q7",
                &format!("IK nodes over (t, y, {param}): five offset slices"),
            ),
        ],
    )];
    for s in &sims {
        sections.push((
            format!(
                "Simulation: {} compensator, {} offsets",
                s.summary.compensator, s.summary.offsets
            ),
            vec![
                figure(
                    &s.dir,
                    "fig7_joints",
                    "joints normalized by their limits (Fig. 7)",
                ),
                figure(
                    &s.dir,
                    "fig12_path",
                    "commanded against expected path (Figs. 6, 12)",
                ),
                figure(
                    &s.dir,
                    "fig13_14_errors",
                    "Cartesian error, total and split (Figs. 13, 14)",
                ),
            ],
        ));
    }
    let mut base_figs = vec![
        figure(&b_fast_dir, "fig7_joints", "baseline at full speed"),
        figure(
            &b_slow_dir,
            "fig7_joints",
            "baseline at half speed, ramped in",
        ),
        figure(
            &b_sine_dir,
            "fig7_joints",
            "baseline under breathing offsets",
        ),
    ];
    base_figs.push(figure(
        "",
        "fig8_10_joint_compare",
        &format!("joint {joint}: baseline against the plan under the same offsets (Figs. 8-10)"),
    ));
    sections.push((
        "Baseline: online Cartesian follower (Figs. 8-10)".to_string(),
        base_figs,
    ));
    if let Some(patient) = &patient {
        rows.extend(patient.rows.iter().cloned());
        sections.push((
            "Patient scan: planning among a bed, a patient and a monitor".to_string(),
            patient.figures.clone(),
        ));
    } else {
        rows.push(Row {
            label: "patient scan".into(),
            value: format!(
                "not run for {}: it needs the arm's collision capsules, and this arm has none",
                model.name()
            ),
        });
    }
    // Force following: the offset from the probe's contact force on breathing tissue (a
    // Kelvin-Voigt tissue of 1000 N/m), the position-only baseline beside it.
    let mut force_lines = Vec::new();
    let mut force_cases = vec![(
        "force-circle",
        plan_file.clone(),
        "sine:0.01,4",
        "paper circle, skin breathing +-10 mm at 0.25 Hz",
    )];
    if patient.is_some() {
        force_cases.push((
            "force-patient",
            out.join("patient").join("plan.fxp"),
            "sine:0.005,4",
            "patient scan, skin breathing +-5 mm at 0.25 Hz",
        ));
    }
    let mut force_figs = Vec::new();
    let mut force_runs = Vec::new();
    for (dir, plan, surface, what) in &force_cases {
        let s = force_case(plan, &out.join(dir), surface)?;
        force_runs.push((
            format!("force following, {what}"),
            s.clone(),
            format!("{dir}/view.html"),
        ));
        if let Some(f) = &s.force {
            // The whole run after the first contact (start and end ramps included), and the
            // steady part (path rate 1) beside it.
            let steady = f.steady.map_or(String::new(), |st| {
                format!(
                    " (at path rate 1: RMS {:.2} N, {:.2}..{:.2} N)",
                    st.rms_error_n, st.min_n, st.max_n
                )
            });
            let baseline = baseline_of(&out.join(dir)).unwrap_or_default();
            let whole = format!(
                "RMS {:.2} N from the 5 N target over the whole run after the first contact, \
                 {:.2}..{:.2} N, contact lost {:.2} s{steady}{baseline}",
                f.rms_error_n, f.min_n, f.max_n, f.contact_lost_s
            );
            let line = format!("{what}: {whole}");
            rows.push(Row {
                label: format!("force following, {what}"),
                value: format!(
                    "{whole}, {}",
                    if s.finished {
                        "finished"
                    } else {
                        "DID NOT FINISH"
                    }
                ),
            });
            force_lines.push(line);
        }
        let d = format!("{dir}/");
        force_figs.push(figure(
            &d,
            "fig_force",
            &format!(
                "force following 5 N on Kelvin-Voigt tissue (1000 N/m, 10 N s/m), {what}, with the position-only preload on the same tissue"
            ),
        ));
        force_figs.push(figure(&d, "fig7_joints", &format!("joints, {what}")));
        force_figs.push(figure(&d, "fig12_path", &format!("path, {what}")));
        force_figs.push(figure(
            &d,
            "fig13_14_errors",
            &format!("Cartesian error, {what}"),
        ));
    }
    sections.push((
        "Force following on breathing tissue".to_string(),
        force_figs,
    ));
    let intro = "flexpath planned the paper's test path offline, verified the plan independently, ran it at 1 kHz \
                 against a simulated robot from rest to rest under three offset sequences with both motion \
                 compensators (and once with a stop requested mid-path), ran an online Cartesian follower (the \
                 stand-in for Franka's built-in generator) on the same path, and followed a 5 N contact force on \
                 simulated breathing tissue with the offset (force following), the position-only preload beside it. Each run's line reads: the largest \
                 distance of the flange from the offset path over the whole run, start, end and stop included; how \
                 smooth the commands are (99th percentile of the largest joint acceleration and jerk over their \
                 limits); and how the run ended.";
    // The first screen: did it work? The plans' d, every run's distance from the path and
    // limit use; and links to the 3D views.
    let sat = 2 * p.o();
    let mut plans = vec![(format!("paper circle, {}", model.name()), p.d, sat)];
    let mut runs: Vec<(String, flexpath_report::run::RunSummary)> = sims
        .iter()
        .map(|s| {
            (
                format!("{}, {}", s.summary.compensator, s.summary.offsets),
                s.summary.clone(),
            )
        })
        .collect();
    let mut views: Vec<(String, String)> = sims
        .iter()
        .map(|s| {
            (
                format!(
                    "paper circle, {} compensator, {}",
                    s.summary.compensator, s.summary.offsets
                ),
                format!("{}view.html", s.dir),
            )
        })
        .collect();
    if let Some(pt) = &patient {
        plans.extend(pt.plans.iter().cloned());
        runs.extend(pt.runs.iter().cloned());
        views.extend(pt.views.iter().cloned());
    }
    for (label, summary, view) in force_runs {
        runs.push((label.clone(), summary));
        views.push((label, view));
    }
    let run_refs: Vec<(String, &flexpath_report::run::RunSummary)> =
        runs.iter().map(|(l, s)| (l.clone(), s)).collect();
    flexpath_report::overview::draw_overview(out, "overview", &plans, &run_refs)?;
    let lead = Lead {
        overview: Some(figure(
            "",
            "overview",
            &format!(
                "Overview: each plan's guaranteed offset step d; each run's largest distance from \
                 the offset path over the whole run, start, end and stop included (green: it \
                 ended as asked, at the path's end or at rest after the requested stop, with no \
                 cycle over a limit) and its largest use of the position, velocity, acceleration \
                 and jerk limits.{}",
                if patient.is_some() {
                    " Collisions are not in this figure: the patient plan made without the scene \
                     runs into the monitor (see the patient scan below)."
                } else {
                    ""
                }
            ),
        )),
        views,
    };
    write_report(
        &out.join("report.html"),
        &format!("flexpath demo: the paper circle, {}", model.name()),
        intro,
        &lead,
        &rows,
        &sections,
    )?;
    stages.inc(1);
    stages.finish_and_clear();

    println!(
        "  d = {} ({:.1} mm per step); planning {:.2} s; plan verified",
        p.d,
        f64::from(p.d) * step_mm,
        stats.total_s
    );
    for s in &sims {
        println!(
            "  simulate {:<6} {:<40} {}",
            s.summary.compensator,
            s.summary.offsets,
            motion_line(&s.summary)
        );
    }
    println!("  baseline full speed: {}", stop_text(&b_fast));
    println!("  baseline half speed: {}", stop_text(&b_slow));
    println!("  baseline, offsets stepping by d: {}", stop_text(&b_sine));
    for l in patient.iter().flat_map(|p| &p.lines) {
        println!("  {l}");
    }
    for l in &force_lines {
        println!("  force following, {l}");
    }
    println!("  report: {}", out.join("report.html").display());
    Ok(())
}
