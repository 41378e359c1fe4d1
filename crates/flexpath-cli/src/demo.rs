//! `flexpath demo`: the paper's experiments in one command, with a report.

use std::path::Path as FsPath;

use anyhow::{Context, Result};
use flexpath_core::path::Path;
use flexpath_core::plan::{self, GridSpec, Plan, PlanConfig};
use flexpath_core::verify::verify;
use flexpath_core::RobotModel;
use flexpath_report::html::{write_report, Figure, Row};
use flexpath_report::run::{
    analyse, draw_joint_comparison, draw_joints_figure, draw_run, summarize, write_csv, RunSummary,
};
use flexpath_rt::baseline::{run_baseline, BaselineConfig, BaselineResult};
use flexpath_rt::compensation::{
    Compensator, PaperCompensator, RuckigCompensator, TRACKING_HORIZON_S,
};
use flexpath_rt::executor::{Interpolation, Offset};
use flexpath_rt::{offsets, sim};
use indicatif::{ProgressBar, ProgressStyle};

use crate::args::DemoArgs;
use crate::planning::Bar;

fn figure(dir: &str, name: &str, caption: &str) -> Figure {
    Figure {
        png: format!("{dir}{name}.png"),
        svg: Some(format!("{dir}{name}.svg")),
        caption: caption.to_string(),
    }
}

struct SimCase {
    dir: String,
    summary: RunSummary,
    run: sim::RunResult,
}

fn simulate_case(
    model: &RobotModel,
    p: &Plan,
    out: &FsPath,
    comp: &str,
    kind: &str,
    seq: &[Offset],
    label: &str,
) -> Result<SimCase> {
    let q0 = p.nodes[p.start as usize].q;
    let mut c: Box<dyn Compensator> = match comp {
        "paper" => Box::new(PaperCompensator::new(model.limits(), q0).tracking(TRACKING_HORIZON_S)),
        _ => Box::new(RuckigCompensator::new(model.limits(), q0)),
    };
    let interp = Interpolation::Manifold {
        q7_time_constant_s: 0.05,
    };
    let run = sim::simulate_with(
        p,
        model.limits(),
        c.as_mut(),
        &mut sim::sequence(seq),
        interp,
    )?;
    let errors = analyse(p, model, &run);
    let dir = format!("sim-{comp}-{kind}/");
    let path = out.join(&dir);
    std::fs::create_dir_all(&path)?;
    write_csv(&path.join("sim.csv"), &run, &errors)?;
    let summary = summarize(model, p, &run, &errors, c.name(), label);
    crate::write_summary(&path, &summary)?;
    draw_run(&path, model, &run, &errors, &format!("{comp}, {label}"))?;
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

pub(crate) fn run_demo(a: &DemoArgs) -> Result<()> {
    let model = RobotModel::panda();
    let (dt, m, name) = if a.quick {
        (0.02, 240, "quick test configuration")
    } else if a.full {
        (0.01, 720, "headline configuration H")
    } else {
        (0.01, 360, "demo configuration")
    };
    let grid = GridSpec {
        dt_s: dt,
        q7_samples: m,
        ..GridSpec::default()
    };
    println!(
        "flexpath demo ({name}): paper circle (10 s), dt = {} ms, {m} q7 samples, offsets -20..20 mm in {} steps, all branches",
        dt * 1e3,
        2 * grid.offset_steps + 1
    );
    let out = &a.out;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let stages = ProgressBar::new(8);
    stages.set_style(
        ProgressStyle::with_template("demo [{bar:30}] {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );

    stages.set_message("planning");
    let path = Path::paper_circle(10.0, dt)?;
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
    let map = plan::feasibility_map(&model, &path, &grid, true, &mut Bar::default())?;
    flexpath_report::map::draw_feasibility(
        &map,
        flexpath_report::map::MapColor::L,
        &out.join("map"),
    )?;
    stages.inc(1);

    let seqs = [
        ("zero", offsets::zero(&p), "zero".to_string()),
        (
            "random",
            offsets::random(&p, p.d, 1),
            format!("random steps in -{0}..{0}, seed 1", p.d),
        ),
        (
            "sine",
            offsets::sine(&p, 0.01, 4.0),
            "sine 10 mm, period 4 s".to_string(),
        ),
    ];
    let mut sims = Vec::new();
    for comp in ["paper", "ruckig"] {
        stages.set_message(format!("simulating ({comp})"));
        for (kind, seq, label) in &seqs {
            sims.push(simulate_case(&model, &p, out, comp, kind, seq, label)?);
        }
        stages.inc(1);
    }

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

    stages.set_message("report");
    let step_mm = (grid.offset_max_m - grid.offset_min_m) / (2.0 * grid.offset_steps as f64) * 1e3;
    let mut rows = vec![
        Row {
            label: "configuration".into(),
            value: format!(
                "{name}: dt {} ms, {m} q7 samples, {} offsets of {step_mm} mm",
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
        let u = &s.summary.max_ratio;
        let worst = |v: &[f64; 7]| v.iter().copied().fold(0.0, f64::max);
        rows.push(Row {
            label: format!("simulate {}, {}", s.summary.compensator, s.summary.offsets),
            value: format!(
                "{}; {} cycles over a limit; max error {:.2e} m ({:.2e} m after the first 0.3 s); limit use q {:.2} qd {:.2} qdd {:.2} qddd {:.2}",
                if s.summary.finished { "finished" } else { "DID NOT FINISH" },
                s.summary.cycles_over_limit,
                s.summary.error.max_m,
                s.summary.steady_error.max_m,
                worst(&u.q),
                worst(&u.qd),
                worst(&u.qdd),
                worst(&u.qddd)
            ),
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
                "IK nodes over (t, q7) at zero offset, coloured by L",
            ),
            figure(
                "map/",
                "fig4_feasibility_t_y_q7",
                "IK nodes over (t, y, q7): five offset slices",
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
    let intro = "flexpath planned the paper's test path offline, verified the plan independently, ran it at 1 kHz \
                 against a simulated robot under three offset sequences with both motion compensators, and ran an \
                 online Cartesian follower (the stand-in for Franka's built-in generator) on the same path.";
    write_report(
        &out.join("report.html"),
        "flexpath demo: the paper circle",
        intro,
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
            "  simulate {:<6} {:<36} {} / {} cycles over a limit / max error {:.2e} m, {:.2e} m after the first 0.3 s",
            s.summary.compensator,
            s.summary.offsets,
            if s.summary.finished { "finished" } else { "NOT FINISHED" },
            s.summary.cycles_over_limit,
            s.summary.error.max_m,
            s.summary.steady_error.max_m
        );
    }
    println!("  baseline full speed: {}", stop_text(&b_fast));
    println!("  baseline half speed: {}", stop_text(&b_slow));
    println!("  baseline, offsets stepping by d: {}", stop_text(&b_sine));
    println!("  report: {}", out.join("report.html").display());
    Ok(())
}
