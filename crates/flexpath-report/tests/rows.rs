//! A run's rows spilled to a temporary file give the same summary, `sim.csv`, figures and 3D
//! view moments as the run held in memory, and a run whose rows are handed on as they are
//! made (`sim::simulate_on_logged`, as `flexpath simulate` runs) makes the same rows.
#![allow(clippy::unwrap_used, missing_docs)]

use flexpath_core::path::Path;
use flexpath_core::plan::{plan, GridSpec, NoProgress, PlanConfig, PlanSource};
use flexpath_core::RobotModel;
use flexpath_report::rows::{InMemory, RunRows, Spill};
use flexpath_report::run::{
    analyse, cycle_error, draw_run, draw_run_rows, summarize, summarize_rows, write_csv,
    write_csv_rows,
};
use flexpath_report::view::{run_moments, run_moments_rows};
use flexpath_rt::compensation::PaperCompensator;
use flexpath_rt::control::{FollowingRobot, RunOptions};
use flexpath_rt::executor::{Interpolation, TimingOptions};
use flexpath_rt::setup::OffsetKind;
use flexpath_rt::sim::{self, CycleLog};

fn json(v: &impl serde::Serialize) -> String {
    serde_json::to_string(v).unwrap()
}

#[test]
fn spilled_rows_report_exactly_what_the_run_in_memory_reports() {
    let model = RobotModel::panda();
    let path = Path::paper_circle(4.0, 0.02).unwrap();
    let cfg = PlanConfig {
        grid: GridSpec {
            dt_s: 0.02,
            param_samples: 240,
            ..GridSpec::default()
        },
        ..PlanConfig::default()
    };
    let p = plan(&model, &path, &cfg, &mut NoProgress).unwrap().0;
    let (seq, _) = OffsetKind::from_name("random", None, 1.0, 0.005, 2.0, 3)
        .unwrap()
        .sequence(p.head())
        .unwrap();
    let q0 = p.nodes[p.start as usize].q;
    // A stop along the path part way, so that the stop's own figures are in the summary.
    let options = RunOptions {
        stop_at_s: Some(3.0),
        ..RunOptions::default()
    };
    let timing = TimingOptions::default();
    let mut comp = PaperCompensator::new(model.limits(), q0);
    let run = sim::simulate_opts(
        &p,
        model.limits(),
        &mut comp,
        &mut sim::sequence(&seq),
        Interpolation::Joint,
        &timing,
        &options,
    )
    .unwrap();
    assert!(run.stop_requested_s.is_some() && run.log.len() > 2000);
    let errors = analyse(p.head(), &model, &run);

    // The same run with its rows handed on as they are made: the same rows, none kept.
    let mut comp = PaperCompensator::new(model.limits(), q0);
    let mut handed: Vec<CycleLog> = Vec::new();
    let streamed = sim::simulate_on_logged(
        &p,
        model.limits(),
        &mut comp,
        &mut sim::sequence(&seq),
        &mut FollowingRobot::new(q0),
        Interpolation::Joint,
        &timing,
        &options,
        &std::sync::atomic::AtomicBool::new(false),
        &mut |c| handed.push(*c),
    )
    .unwrap();
    assert!(streamed.log.is_empty());
    assert_eq!(handed.len(), run.log.len());
    for (a, b) in handed.iter().zip(&run.log) {
        // Everything but the time the cycle took to compute (NaN where no force is
        // measured: compared as printed).
        assert_eq!(
            format!(
                "{:?}",
                CycleLog {
                    compute_ns: 0,
                    ..*a
                }
            ),
            format!(
                "{:?}",
                CycleLog {
                    compute_ns: 0,
                    ..*b
                }
            )
        );
    }
    assert_eq!(
        (streamed.stop_reason.as_str(), streamed.at_rest_s),
        (run.stop_reason.as_str(), run.at_rest_s)
    );

    // The in-memory run's rows spilled and read back.
    let mut spill = Spill::new().unwrap();
    for c in &run.log {
        spill.push(c, &cycle_error(p.head(), &model, c)).unwrap();
    }
    let rows = spill.finish().unwrap();
    assert_eq!(rows.len(), run.log.len());
    let comp = "paper";
    let in_memory = summarize(&model, p.head(), &run, &errors, comp, "random");
    let spilled = summarize_rows(&model, p.head(), &run, &rows, comp, "random").unwrap();
    assert_eq!(json(&in_memory), json(&spilled));
    assert!(in_memory.stop.max_path_distance_m.is_some());

    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    write_csv(&a.with_extension("csv"), &run, &errors).unwrap();
    write_csv_rows(&b.with_extension("csv"), &rows).unwrap();
    assert!(
        std::fs::read(a.with_extension("csv")).unwrap()
            == std::fs::read(b.with_extension("csv")).unwrap()
    );
    draw_run(&a, &model, &run, &errors, "x").unwrap();
    draw_run_rows(&b, &model, &rows, "x").unwrap();
    for f in ["fig7_joints.svg", "fig12_path.svg", "fig13_14_errors.svg"] {
        let (fa, fb) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(fa.len() > 1000 && fa == fb, "{f}");
    }
    let (ma, mb) = (run_moments(&run), run_moments_rows(&rows).unwrap());
    assert!(ma.len() > 100);
    assert_eq!(format!("{ma:?}"), format!("{mb:?}"));
    // The MCAP file written a row at a time from the spill: the one of the whole table.
    let src = flexpath_report::mcap::McapSource {
        model: &model,
        plan: p.head(),
        scene: None,
    };
    let events =
        flexpath_report::mcap::events_of_summary(&serde_json::to_value(&in_memory).unwrap());
    let table = flexpath_report::mcap::RunTable::from_run(&run, &errors);
    let (fa, fb) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
    flexpath_report::mcap::write_run(&fa, &src, &table, &events, false).unwrap();
    flexpath_report::mcap::write_run_rows(&fb, &src, &rows, &events, false).unwrap();
    let (ma_bytes, mb_bytes) = (std::fs::read(&fa).unwrap(), std::fs::read(&fb).unwrap());
    assert!(ma_bytes.len() > 100_000 && ma_bytes == mb_bytes);
    // The rows in memory agree with themselves through the same interface.
    let Ok(again) = summarize_rows(
        &model,
        p.head(),
        &run,
        &InMemory::new(&run.log, &errors),
        comp,
        "random",
    );
    assert_eq!(json(&again), json(&in_memory));
}

#[test]
fn force_following_on_tissue_spilled_reports_what_the_run_in_memory_reports() {
    use flexpath_report::force::ForceTrace;
    use flexpath_report::run::{force_summary, force_summary_rows};
    use flexpath_rt::contact::ContactSim;
    use flexpath_rt::force::ForceConfig;
    use flexpath_rt::setup::{tissue_run, tissue_run_logged, ExecOptions, TissueSource};
    let model = RobotModel::panda();
    let path = Path::paper_circle(3.0, 0.02).unwrap();
    let cfg = PlanConfig {
        grid: GridSpec {
            dt_s: 0.02,
            param_samples: 240,
            offset_min_m: -0.04,
            offset_max_m: 0.04,
            ..GridSpec::default()
        },
        ..PlanConfig::default()
    };
    let p = plan(&model, &path, &cfg, &mut NoProgress).unwrap().0;
    let d0 = ContactSim::default();
    let contact = ContactSim::from_settings(
        p.head(),
        "k=1000,b=10",
        "sine:0.005,1.5",
        0.05,
        &[0.0; 3],
        d0.servo_lag_s,
        d0.arm_stiffness_n_m,
        3,
    )
    .unwrap();
    let force = ForceConfig::default();
    let (exec, options) = (ExecOptions::default(), RunOptions::default());
    let never = std::sync::atomic::AtomicBool::new(false);
    let source = TissueSource::Force(force);
    let (run, counts) = tissue_run(&p, &model, &exec, &contact, source, &options, &never).unwrap();
    assert!(run.log.len() > 2000);
    // The same run with its rows handed on: the same rows (but the compute times) and counts.
    let mut spill = Spill::new().unwrap();
    let (streamed, streamed_counts) = tissue_run_logged(
        &p,
        &model,
        &exec,
        &contact,
        source,
        &options,
        &never,
        &mut |c| {
            spill
                .push(
                    &CycleLog {
                        compute_ns: 0,
                        ..*c
                    },
                    &Default::default(),
                )
                .unwrap();
        },
    )
    .unwrap();
    assert!(streamed.log.is_empty());
    assert_eq!(format!("{counts:?}"), format!("{streamed_counts:?}"));
    let rows = spill.finish().unwrap();
    assert_eq!(rows.len(), run.log.len());
    let mut k = 0;
    rows.visit(&mut |c, _| {
        assert_eq!(
            format!("{c:?}"),
            format!(
                "{:?}",
                CycleLog {
                    compute_ns: 0,
                    ..run.log[k]
                }
            )
        );
        k += 1;
    })
    .unwrap();
    // The force's statistics and the figure's trace from the rows: the same as in memory.
    let (target, contact_n, ceiling) = (force.target_n, force.contact_n, force.max_n);
    let a = force_summary(&run, target, contact_n, ceiling).unwrap();
    let b = force_summary_rows(&rows, target, contact_n, ceiling)
        .unwrap()
        .unwrap();
    assert!(a.first_contact_s.is_some() && a.rms_error_n.is_finite());
    assert_eq!(json(&a), json(&b));
    assert_eq!(
        ForceTrace::of_log(&run.log),
        ForceTrace::of_rows(&rows).unwrap()
    );
}
