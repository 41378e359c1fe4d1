//! `flexpath mcap` and `--mcap`: a plan or a run as an MCAP file with ROS 2 messages (see
//! `flexpath_report::mcap` for the topics).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use flexpath_core::RobotModel;
use flexpath_report::mcap::{self, events_of_summary, McapSource, McapStats};
use flexpath_report::rows::RunRows;

use crate::args::McapArgs;

/// Writes `dir/run.mcap` of a run's rows (`simulate --mcap`, `run --mcap`, the demo);
/// `summary` is what `summary.json` holds (its stop and fault become events), `measured`
/// adds the measured joints (a run on a robot).
pub(crate) fn write_run_mcap<R: RunRows + ?Sized>(
    dir: &Path,
    src: &McapSource<'_>,
    rows: &R,
    summary: &impl serde::Serialize,
    measured: bool,
) -> Result<McapStats>
where
    R::Error: Into<flexpath_report::Error>,
{
    let events = events_of_summary(&serde_json::to_value(summary)?);
    Ok(mcap::write_run_rows(
        &dir.join("run.mcap"),
        src,
        rows,
        &events,
        measured,
    )?)
}

/// `flexpath mcap INPUT`: a plan file (its zero-offset policy) or a run directory (its
/// `sim.csv` or `run.csv`, with the events of its `summary.json`).
pub(crate) fn run_mcap(a: &McapArgs) -> Result<McapStats> {
    if !a.input.exists() {
        bail!(
            "{}: no such plan file or run directory (give a plan file, or the directory that \
             `flexpath simulate` or `flexpath run` wrote)",
            a.input.display()
        );
    }
    if a.input.is_dir() {
        let log = ["run.csv", "sim.csv"]
            .iter()
            .map(|f| a.input.join(f))
            .find(|p| p.is_file())
            .with_context(|| {
                format!(
                    "{} has no sim.csv or run.csv: is it a directory that `flexpath simulate` \
                     or `flexpath run` wrote?",
                    a.input.display()
                )
            })?;
        let plan_file = crate::view::plan_of_run(&a.input, a.plan.as_deref())?;
        let plan = crate::planning::open_plan_to_walk(&plan_file)?;
        let model = RobotModel::new(plan.robot.clone()).context("the plan's robot description")?;
        let scene = crate::view::scene_for(a.scene.as_deref(), &plan)?;
        let events = std::fs::read_to_string(a.input.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .map(|v| events_of_summary(&v))
            .unwrap_or_default();
        let measured = log.file_name().is_some_and(|n| n == "run.csv");
        let out = a.out.clone().unwrap_or_else(|| a.input.join("run.mcap"));
        let src = McapSource {
            model: &model,
            plan: &plan,
            scene: scene.as_ref(),
        };
        // The log is read a line at a time as the file is written.
        Ok(mcap::write_run_csv(&out, &src, &log, &events, measured)?)
    } else {
        let plan = crate::planning::open_plan_to_walk(&a.input)?;
        let model = RobotModel::new(plan.robot.clone()).context("the plan's robot description")?;
        let scene = crate::view::scene_for(a.scene.as_deref(), &plan)?;
        let out = a.out.clone().unwrap_or_else(|| default_plan_out(&a.input));
        let src = McapSource {
            model: &model,
            plan: &plan,
            scene: scene.as_ref(),
        };
        Ok(mcap::write_plan(&out, &src, plan.source())?)
    }
}

/// `plan.fxp` -> `plan.mcap` beside it.
fn default_plan_out(plan: &Path) -> PathBuf {
    plan.with_extension("mcap")
}

/// The line `flexpath mcap` and `--mcap` print.
pub(crate) fn describe(s: &McapStats) -> String {
    format!(
        "wrote {} ({:.1} MiB, {} messages over {:.2} s on {} topics; open it in Foxglove or \
         rerun, or `ros2 bag play` it)",
        s.path.display(),
        s.bytes as f64 / 1048576.0,
        s.messages,
        s.duration_s,
        s.topics.len()
    )
}
