//! `flexpath view`: a plan's zero-offset policy or a run's log as a standalone 3D page.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use flexpath_core::collision::scene::SceneSpec;
use flexpath_core::plan::PlanHead;
use flexpath_core::RobotModel;
use flexpath_report::view::{plan_moments, write_view, Subsampler, ViewMoment};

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
/// subsampled for the page as the file is read, a line at a time (a long run's log is not
/// held).
fn csv_moments(file: &Path) -> Result<Vec<ViewMoment>> {
    use std::io::BufRead as _;
    let reader = std::io::BufReader::new(
        std::fs::File::open(file)
            .with_context(|| format!("cannot read the run log {}", file.display()))?,
    );
    let mut lines = reader.lines();
    let first = lines
        .next()
        .transpose()
        .with_context(|| format!("cannot read the run log {}", file.display()))?
        .unwrap_or_default();
    let header: Vec<&str> = first.split(',').collect();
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
    let mut kept = Vec::new();
    let mut pick = Subsampler::default();
    // The last row read, and whether it was kept.
    let mut last: Option<(ViewMoment, bool)> = None;
    for (n, line) in lines.enumerate() {
        let line = line.with_context(|| format!("{} line {}", file.display(), n + 2))?;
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
        let m = ViewMoment {
            t_s: num(t)?,
            q: joints,
            s_s: num(s)?,
            offset_m: num(y)?,
            force_n: if truth.is_finite() { truth } else { opt(fm) },
            surface_m: opt(sk),
        };
        let keep = pick.keep(m.t_s);
        if keep {
            kept.push(m);
        }
        last = Some((m, keep));
    }
    match last {
        None => bail!("{} has no rows", file.display()),
        Some((m, false)) => kept.push(m),
        Some((_, true)) => {}
    }
    Ok(kept)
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

#[cfg(test)]
mod tests {
    use flexpath_report::view::subsample;

    fn log(rows: usize) -> String {
        let mut s = String::from("t,q1,q2,q3,q4,q5,q6,q7,s,offset_m\n");
        for k in 0..rows {
            let t = k as f64 * 1e-3;
            s.push_str(&format!(
                "{t:.3},{t},0,0,-1,0,1,0.5,{},{}\n",
                0.9 * t,
                1e-4 * t
            ));
        }
        s
    }

    /// Read a line at a time, the moments are those `subsample` picks from the whole log;
    /// a log with no rows, a cut row or a value that is not finite names the file and line.
    #[test]
    fn csv_moments_subsample_as_the_whole_log_does() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("sim.csv");
        for rows in [1, 2, 37, 1234] {
            std::fs::write(&file, log(rows)).unwrap();
            let m = super::csv_moments(&file).unwrap();
            let times: Vec<f64> = (0..rows)
                .map(|k| format!("{:.3}", k as f64 * 1e-3).parse().unwrap())
                .collect();
            let want = subsample(&times);
            assert_eq!(m.len(), want.len(), "{rows} rows");
            for (got, &i) in m.iter().zip(&want) {
                assert_eq!(got.t_s, times[i]);
                assert_eq!(got.q[0], i as f64 * 1e-3);
                assert!(got.force_n.is_nan() && got.surface_m.is_nan());
            }
        }
        let fails = |text: &str, says: &str| {
            std::fs::write(&file, text).unwrap();
            let e = format!("{:#}", super::csv_moments(&file).unwrap_err());
            assert!(e.contains("sim.csv") && e.contains(says), "{e}");
        };
        fails("t,q1,q2,q3,q4,q5,q6,q7,s,offset_m\n", "has no rows");
        let whole = log(10);
        // The last row cut after its first few columns.
        let cut = whole.trim_end().rfind('\n').unwrap() + 14;
        fails(&whole[..cut], "line 11");
        fails(
            &whole.replace("0.005,", "NaN,"),
            "line 7: a value is not finite",
        );
        fails("t,q1,s,offset_m\n0,0,0,0\n", "no column `q2`");
    }
}
