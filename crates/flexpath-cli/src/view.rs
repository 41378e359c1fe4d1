//! `flexpath view`: a plan's zero-offset policy or a run's log as a standalone 3D page.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use flexpath_core::collision::scene::SceneSpec;
use flexpath_core::plan::PlanHead;
use flexpath_core::RobotModel;
use flexpath_report::view::{plan_moments, subsample, write_view, ViewMoment};

use crate::args::ViewArgs;

/// The scene to draw: the given file, else the plan's own.
pub(crate) fn scene_for(file: Option<&Path>, plan: &PlanHead) -> Result<Option<SceneSpec>> {
    match file {
        Some(f) => Ok(Some(crate::planning::load_scene(f)?.spec().clone())),
        None => Ok(plan.collision.as_ref().and_then(|c| c.scene.clone())),
    }
}

/// The plan of a run directory: `--plan`, else the plan its summary.json names (refused if the
/// file has changed since the run), else `plan.fxp` in it or its parent.
pub(crate) fn plan_of_run(dir: &Path, given: Option<&Path>) -> Result<PathBuf> {
    if let Some(p) = given {
        return Ok(p.to_path_buf());
    }
    if let Ok(text) = std::fs::read_to_string(dir.join("summary.json")) {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) {
            if let Some(p) = v["plan"]["file"].as_str() {
                let file = PathBuf::from(p);
                let bytes = std::fs::read(&file).with_context(|| {
                    format!(
                        "the run in {} was made with the plan {p}, which cannot be read: give \
                         the plan with --plan FILE",
                        dir.display()
                    )
                })?;
                let sum = flexpath_report::run::PlanFile::checksum(&bytes);
                if let Some(want) = v["plan"]["sha256"].as_str() {
                    if want != sum {
                        bail!(
                            "the plan {p} has changed since the run in {} was made (SHA-256 \
                             {}..., the run's {}...): give the plan it ran with --plan FILE",
                            dir.display(),
                            &sum[..12],
                            want.get(..12).unwrap_or(want)
                        );
                    }
                }
                return Ok(file);
            }
        }
    }
    // Runs whose summary names no plan (older versions): the demo's layout.
    for cand in [dir.join("plan.fxp"), dir.join("..").join("plan.fxp")] {
        if cand.is_file() {
            return Ok(cand);
        }
    }
    bail!(
        "no plan found for the run in {}: give it with --plan FILE",
        dir.display()
    )
}

/// The moments of a run's CSV log (`sim.csv` of `simulate`, `run.csv` of `run`): the
/// columns `t`, `q1..q7`, `s` and `offset_m` (and, where present, the force and the skin),
/// subsampled for the page.
fn csv_moments(file: &Path) -> Result<Vec<ViewMoment>> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("cannot read the run log {}", file.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{}: no column `{name}`", file.display()))
    };
    let t = col("t")?;
    let q: Vec<usize> = (1..=7)
        .map(|j| col(&format!("q{j}")))
        .collect::<Result<_>>()?;
    let (s, y) = (col("s")?, col("offset_m")?);
    // The force columns (logs of this version; older logs have none): NaN where absent.
    let (fm, ft, sk) = (
        header.iter().position(|h| *h == "force_n"),
        header.iter().position(|h| *h == "force_true_n"),
        header.iter().position(|h| *h == "surface_m"),
    );
    let mut rows = Vec::new();
    for (n, line) in lines.enumerate() {
        let v: Vec<&str> = line.split(',').collect();
        let num = |c: usize| -> Result<f64> {
            let x: f64 = v
                .get(c)
                .and_then(|x| x.parse().ok())
                .with_context(|| format!("{} line {}: column {c}", file.display(), n + 2))?;
            if !x.is_finite() {
                bail!("{} line {}: a value is not finite", file.display(), n + 2);
            }
            Ok(x)
        };
        let mut joints = [0.0; 7];
        for (j, &c) in q.iter().enumerate() {
            joints[j] = num(c)?;
        }
        let opt = |c: Option<usize>| {
            c.and_then(|c| v.get(c))
                .and_then(|x| x.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        let truth = opt(ft);
        rows.push(ViewMoment {
            t_s: num(t)?,
            q: joints,
            s_s: num(s)?,
            offset_m: num(y)?,
            force_n: if truth.is_finite() { truth } else { opt(fm) },
            surface_m: opt(sk),
        });
    }
    if rows.is_empty() {
        bail!("{} has no rows", file.display());
    }
    let times: Vec<f64> = rows.iter().map(|r| r.t_s).collect();
    Ok(subsample(&times).into_iter().map(|i| rows[i]).collect())
}

/// Writes the page; returns its path and size.
pub(crate) fn run_view(a: &ViewArgs) -> Result<(PathBuf, u64)> {
    if !a.input.exists() {
        bail!(
            "{}: no such plan file or run directory (give a plan file, or the directory that \
             `flexpath simulate` or `flexpath run` wrote)",
            a.input.display()
        );
    }
    let (plan_file, moments, default_out, what) = if a.input.is_dir() {
        let log = ["sim.csv", "run.csv"]
            .iter()
            .map(|f| a.input.join(f))
            .find(|p| p.is_file())
            .with_context(|| format!("{} has no sim.csv or run.csv", a.input.display()))?;
        let plan = plan_of_run(&a.input, a.plan.as_deref())?;
        (
            plan,
            Some(csv_moments(&log)?),
            a.input.join("view.html"),
            format!("run {}", a.input.display()),
        )
    } else {
        let dir = a.input.parent().map(Path::to_path_buf).unwrap_or_default();
        (
            a.input.clone(),
            None,
            dir.join("view.html"),
            format!("plan {} (zero offset)", a.input.display()),
        )
    };
    // Read through a window of layers: its memory does not grow with the path.
    let plan = crate::planning::open_plan_to_walk(&plan_file)?;
    let model = RobotModel::new(plan.robot.clone()).context("the plan's robot description")?;
    let moments = moments.unwrap_or_else(|| plan_moments(plan.source()));
    let scene = scene_for(a.scene.as_deref(), &plan)?;
    let out = a.out.clone().unwrap_or(default_out);
    let title = format!("flexpath view: {}, {what}", model.name());
    let bytes = write_view(&out, &title, &model, &plan, scene.as_ref(), &moments)?;
    Ok((out, bytes))
}
