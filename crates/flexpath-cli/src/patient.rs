//! The patient scenario of `flexpath demo`: an ultrasound probe sweeping along a patient on a
//! bed, with a monitor beside the robot, planned without and with the scene.

use std::path::Path as FsPath;

use anyhow::{Context, Result};
use flexpath_core::collision::scene::Scene;
use flexpath_core::collision::{Checker, CollisionOptions, Sweep};
use flexpath_core::ik::Branch;
use flexpath_core::path::Path;
use flexpath_core::plan::{self, Branches, CollisionSetup, GridSpec, Plan, PlanConfig};
use flexpath_core::verify::verify;
use flexpath_core::RobotModel;
use flexpath_report::html::{Figure, Row};
use flexpath_rt::offsets;

use crate::planning::Bar;

/// The Panda with an ultrasound probe (`examples/patient/robot_probe.toml`).
pub(crate) const ROBOT_TOML: &str = include_str!("../../../examples/patient/robot_probe.toml");
/// The patient, the bed, a lamp and a monitor (`examples/patient/scene.toml`).
pub(crate) const SCENE_TOML: &str = include_str!("../../../examples/patient/scene.toml");

/// Height of the torso's top (the skin under the scan), metres: the scene's bed top plus the
/// torso's height (`scripts/patient_scene.py`).
const SKIN_Z_M: f64 = -0.10 + 0.21;
/// The scan runs along the patient's midline (`x`) from `Y0` to `Y1` over `SCAN_S`.
const MIDLINE_X_M: f64 = 0.5;
const Y0_M: f64 = -0.14;
const Y1_M: f64 = 0.22;
const SCAN_S: f64 = 8.0;

/// The scan: the probe tip on the skin along the midline, probe pointing down into the
/// patient (the normal, along which the offsets act, is the probe axis), rest to rest with a
/// cosine speed profile; sampled every `dt_s`.
pub(crate) fn scan_path(dt_s: f64) -> Result<Path> {
    let n = (SCAN_S / dt_s).round() as usize;
    let mut t = Vec::with_capacity(n + 1);
    let mut pos = Vec::with_capacity(n + 1);
    let mut quat = Vec::with_capacity(n + 1);
    for k in 0..=n {
        let ts = (k as f64 * dt_s * 1e3).round() / 1e3;
        let u = 0.5 - 0.5 * (std::f64::consts::PI * ts / SCAN_S).cos();
        t.push(ts);
        pos.push([MIDLINE_X_M, Y0_M + (Y1_M - Y0_M) * u, SKIN_Z_M]);
        // Tool x = base x, tool z = -base z: a rotation by pi about x.
        quat.push([0.0, 1.0, 0.0, 0.0]);
    }
    Path::from_rows(&t, &pos, &quat, None).context("the patient scan path")
}

/// What the scenario found, for the report and the console.
#[derive(Debug)]
pub(crate) struct Outcome {
    pub(crate) rows: Vec<Row>,
    pub(crate) figures: Vec<Figure>,
    pub(crate) lines: Vec<String>,
    /// The plans for the overview: (label, d, saturation 2o).
    pub(crate) plans: Vec<(String, i32, i32)>,
    /// The runs for the overview: (label, summary), and their 3D views (label, path
    /// relative to the demo's directory).
    pub(crate) runs: Vec<(String, flexpath_report::run::RunSummary)>,
    pub(crate) views: Vec<(String, String)>,
}

fn plan_with(
    model: &RobotModel,
    path: &Path,
    grid: &GridSpec,
    branches: Branches,
    scene: Option<&Scene>,
) -> Result<(Plan, plan::PlanStats)> {
    let cfg = PlanConfig {
        grid: GridSpec {
            branches,
            ..grid.clone()
        },
        collision: Some(CollisionSetup {
            scene: scene.cloned(),
            options: CollisionOptions::default(),
        }),
        ..PlanConfig::default()
    };
    Ok(plan::plan(model, path, &cfg, &mut Bar::default())?)
}

fn mm(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{:.1} mm", v * 1e3))
}

fn sweep_text(s: &Sweep) -> String {
    format!(
        "closest approach of the 1 kHz commands: scene {}, self {}; {} commands closer than required; the whole motion (linear between commands) certified to keep the clearance with {} to spare{}",
        mm(s.min_scene_m),
        mm(s.min_self_m),
        s.below,
        mm(s.certified_margin_m),
        s.worst
            .first()
            .map(|w| format!(" (worst: {w})"))
            .unwrap_or_default()
    )
}

/// The probe on `arm`: the Panda's is `examples/patient/robot_probe.toml`; another arm
/// (with collision capsules) gets the same probe on its own tool frame (the Panda has none:
/// its probe is given in its flange frame, whose z points away from the arm; the Gen3's
/// flange z points back into the arm and its tool frame turns it round), named
/// `<arm>-probe`. Returns the model and its robot file's text.
pub(crate) fn probe_on(arm: &RobotModel) -> Result<(RobotModel, String)> {
    let panda_probe =
        RobotModel::from_toml_str(ROBOT_TOML).context("examples/patient/robot_probe.toml")?;
    if arm.name() == "panda" {
        return Ok((panda_probe, ROBOT_TOML.to_string()));
    }
    let mut spec = arm.spec().clone();
    spec.name = format!("{}-probe", arm.name());
    let probe = panda_probe.spec();
    let mount = arm.spec().tool.map(|t| t.to_pose());
    spec.tool = match (mount, probe.tool) {
        (Some(m), Some(t)) => Some(flexpath_core::robot::ToolSpec::from_pose(
            &(m * t.to_pose()),
        )),
        (Some(m), None) => Some(flexpath_core::robot::ToolSpec::from_pose(&m)),
        (None, t) => t,
    };
    spec.tool_geometry = probe.tool_geometry.clone().map(|mut g| {
        if let Some(m) = mount {
            let on_mount = |p: [f64; 3]| -> [f64; 3] {
                let [x, y, z] = p;
                let moved = m.transform_point(&flexpath_core::nalgebra::Point3::new(x, y, z));
                [moved.x, moved.y, moved.z]
            };
            for c in &mut g.capsules {
                c.a_m = on_mount(c.a_m);
                c.b_m = on_mount(c.b_m);
            }
        }
        g
    });
    let model = RobotModel::new(spec).with_context(|| format!("the probe on {}", arm.name()))?;
    let text = flexpath_core::robot::spec_to_toml(model.spec())?;
    Ok((model, text))
}

/// Runs the scenario into `out/patient/`, with the probe on `arm` (see [`probe_on`]).
pub(crate) fn run(
    out: &FsPath,
    dt_s: f64,
    param_samples: usize,
    arm: &RobotModel,
) -> Result<Outcome> {
    let dir = out.join("patient");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let (model, robot_text) = probe_on(arm)?;
    let scene = Scene::parse(SCENE_TOML, "examples/patient/scene.toml")?;
    let path = scan_path(dt_s)?;
    // The inputs, so that every step can be repeated with the CLI.
    std::fs::write(dir.join("robot_probe.toml"), robot_text)?;
    std::fs::write(dir.join("scene.toml"), SCENE_TOML)?;
    std::fs::write(
        dir.join("scan.json"),
        serde_json::to_string(&path.to_file())?,
    )?;
    let grid = GridSpec {
        dt_s,
        param_samples,
        offset_min_m: -0.015,
        offset_max_m: 0.015,
        ..GridSpec::default()
    };
    let step_mm = (grid.offset_max_m - grid.offset_min_m) / (2.0 * grid.offset_steps as f64) * 1e3;

    // 1. Without the scene (self-collision only): what would it do?
    let (free, _) = plan_with(&model, &path, &grid, Branches::All, None)?;
    let checker = Checker::new(&model, Some(&scene), CollisionOptions::default())?;
    let mut hits = Vec::new();
    for n in &free.nodes {
        let c = checker.contacts(&n.q);
        if let Some(w) = c.first() {
            hits.push((n.i, n.k, w.clone()));
        }
    }
    let hit_text = match (hits.first(), hits.iter().min_by(|a, b| a.2.distance_m.total_cmp(&b.2.distance_m))) {
        (Some(first), Some(worst)) => format!(
            "{} of its {} nodes ({:.0} %) come closer than 30 mm to the scene, from t = {:.2} s; the worst: {} at {:.1} mm (t = {:.2} s, offset {:+.1} mm)",
            hits.len(),
            free.nodes.len(),
            100.0 * hits.len() as f64 / free.nodes.len() as f64,
            free.path[first.0 as usize].t_s,
            worst.2.what,
            worst.2.distance_m * 1e3,
            free.path[worst.0 as usize].t_s,
            grid.offset_m(worst.1) * 1e3
        ),
        _ => "none of its nodes comes closer than 30 mm to the scene".into(),
    };

    // 2. With the scene: all branches and one branch; verified.
    let (safe, stats) = plan_with(&model, &path, &grid, Branches::All, Some(&scene))?;
    let single = plan_with(
        &model,
        &path,
        &grid,
        Branches::Single(Branch::from_label("A-B+C+").unwrap_or(Branch::from_id(0))),
        Some(&scene),
    );
    let d_single = match &single {
        Ok((p, _)) => format!("{} ({:.1} mm per step)", p.d, f64::from(p.d) * step_mm),
        Err(e) => format!("no plan ({})", e.to_string().lines().next().unwrap_or("")),
    };
    let report =
        verify(&safe).map_err(|v| anyhow::anyhow!("the patient plan failed verification: {v}"))?;
    safe.write_to(std::io::BufWriter::new(std::fs::File::create(
        dir.join("plan.fxp"),
    )?))?;
    free.write_to(std::io::BufWriter::new(std::fs::File::create(
        dir.join("plan-without-scene.fxp"),
    )?))?;

    // 3. Both plans run under breathing offsets; every command checked against the scene.
    let breathing = |p: &Plan| offsets::sine(p, 0.005, 4.0);
    let label = "breathing: sine 5 mm, period 4 s";
    let mut sims = Vec::new();
    let guarded = std::sync::Arc::new(checker.clone());
    for (kind, p) in [("with-scene", &safe), ("without-scene", &free)] {
        // The collision-aware plan runs with the clearance guard (as `simulate` does), the
        // other without it, to show where it would go.
        let guard = (kind == "with-scene").then(|| guarded.clone());
        let case = crate::demo::simulate_case(
            &model,
            p,
            &dir,
            "paper",
            kind,
            &breathing(p),
            label,
            None,
            guard,
            Some(scene.spec()),
        )?;
        let q: Vec<[f64; 7]> = case.run.log.iter().map(|c| c.q).collect();
        let sweep = checker.sweep_named(&q);
        let mut summary = serde_json::to_value(&case.summary)?;
        if let Some(o) = summary.as_object_mut() {
            o.insert("clearance".into(), serde_json::to_value(&sweep)?);
        }
        crate::write_summary(&dir.join(&case.dir), &summary)?;
        sims.push((kind, case, sweep));
    }

    // 4. The map of the scan with the scene: where collisions remove nodes.
    let setup = CollisionSetup {
        scene: Some(scene.clone()),
        options: CollisionOptions::default(),
    };
    let map = plan::feasibility_map(
        &model,
        &path,
        &grid,
        Some(&setup),
        false,
        &mut Bar::default(),
    )?;
    flexpath_report::map::draw_feasibility(
        &map,
        flexpath_report::map::MapColor::Branches,
        &dir.join("map"),
    )?;

    let sim_safe = &sims[0];
    let sim_free = &sims[1];
    let rows = vec![
        Row {
            label: "patient scan".into(),
            value: format!(
                "{}: probe tip along the midline of a patient on a bed ({} points, dt {} ms, {} {} samples, offsets -15..+15 mm along the probe axis in {:.1} mm steps); scene: bed, torso of 4 convex pieces, head, arms, lamp, monitor; clearance 30 mm, self-collision checked",
                model.name(),
                path.len(),
                dt_s * 1e3,
                param_samples,
                safe.parameter().name,
                step_mm
            ),
        },
        Row {
            label: "patient: plan without the scene".into(),
            value: format!("d = {}; {hit_text}", free.d),
        },
        Row {
            label: "patient: plan with the scene".into(),
            value: format!(
                "d = {} ({:.1} mm per step) with all branches, {d_single} with one branch; planned in {:.2} s; verified independently: every node at least {} from the scene, {} edges certified",
                safe.d,
                f64::from(safe.d) * step_mm,
                stats.total_s,
                mm(report.min_clearance_m),
                report.edges_certified
            ),
        },
        Row {
            label: "patient: run with the scene".into(),
            value: format!("{}; {}", crate::demo::motion_line(&sim_safe.1.summary), sweep_text(&sim_safe.2)),
        },
        Row {
            label: "patient: run without the scene".into(),
            value: sweep_text(&sim_free.2),
        },
    ];
    let fig = |png: String, caption: &str| Figure {
        svg: Some(png.replace(".png", ".svg")),
        png,
        caption: caption.to_string(),
    };
    let mut figures = vec![
        fig(
            "patient/map/fig3_feasibility_t_q7.png".into(),
            "The patient scan over (t, redundancy parameter) at zero offset: red cells hold IK solutions inside the limits that collide",
        ),
        fig(
            "patient/map/fig4_feasibility_t_y_q7.png".into(),
            "The same over (t, y, redundancy parameter): five offset slices",
        ),
    ];
    for (kind, case, _) in &sims {
        let who = if *kind == "with-scene" {
            "the collision-aware plan"
        } else {
            "the plan made without the scene"
        };
        for (name, what) in [
            ("fig7_joints", "joints over their limits"),
            ("fig12_path", "commanded against expected probe path"),
            ("fig13_14_errors", "Cartesian error of the probe tip"),
        ] {
            figures.push(fig(
                format!("patient/{}{name}.png", case.dir),
                &format!("Run of {who} under breathing offsets: {what}"),
            ));
        }
    }
    let lines = vec![
        format!("patient scan without the scene: d = {}; {hit_text}", free.d),
        format!(
            "patient scan with the scene: d = {} (one branch: {d_single}); nodes >= {} from the scene",
            safe.d,
            mm(report.min_clearance_m)
        ),
        format!("  run with the scene: {}", sweep_text(&sim_safe.2)),
        format!("  run without the scene: {}", sweep_text(&sim_free.2)),
    ];
    let sat = 2 * safe.o();
    let plans = vec![
        (
            "patient scan, planned without the scene".to_string(),
            free.d,
            sat,
        ),
        (
            "patient scan, planned with the scene".to_string(),
            safe.d,
            sat,
        ),
    ];
    let runs = vec![
        (
            "patient, plan with the scene".to_string(),
            sim_safe.1.summary.clone(),
        ),
        (
            "patient, plan without the scene".to_string(),
            sim_free.1.summary.clone(),
        ),
    ];
    let views = vec![
        (
            "patient scan, the plan made with the scene, under breathing".to_string(),
            format!("patient/{}view.html", sim_safe.1.dir),
        ),
        (
            "patient scan, the plan made without the scene (it runs into the monitor)".to_string(),
            format!("patient/{}view.html", sim_free.1.dir),
        ),
    ];
    Ok(Outcome {
        rows,
        figures,
        lines,
        plans,
        runs,
        views,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    #[test]
    fn the_committed_scan_file_is_the_demo_path() {
        let path = super::scan_path(0.01).unwrap();
        let committed = include_str!("../../../examples/patient/scan.json");
        assert_eq!(serde_json::to_string(&path.to_file()).unwrap(), committed);
    }

    #[test]
    fn the_example_robot_and_scene_parse() {
        let m = flexpath_core::RobotModel::from_toml_str(super::ROBOT_TOML).unwrap();
        assert_eq!(m.tool_capsules().iter().filter(|c| c.contact).count(), 1);
        let s = flexpath_core::collision::scene::Scene::parse(super::SCENE_TOML, "scene").unwrap();
        assert!(s.len() >= 8);
    }

    #[test]
    fn the_probe_sits_on_each_arms_tool_frame_as_on_the_pandas() {
        use flexpath_core::nalgebra::Point3;
        let panda = flexpath_core::RobotModel::from_toml_str(super::ROBOT_TOML).unwrap();
        let pose = |m: &flexpath_core::RobotModel| {
            m.spec()
                .tool
                .map_or_else(flexpath_core::Pose::identity, |t| t.to_pose())
        };
        // Each probe capsule's ends in the tool frame (the probe tip's frame).
        let in_tool = |m: &flexpath_core::RobotModel| -> Vec<[f64; 3]> {
            let tool = pose(m).inverse();
            m.tool_capsules()
                .iter()
                .flat_map(|c| [c.a_m, c.b_m])
                .map(|[x, y, z]| {
                    let p = tool.transform_point(&Point3::new(x, y, z));
                    [p.x, p.y, p.z]
                })
                .collect()
        };
        let want = in_tool(&panda);
        // The Gen3's tool frame turns its flange round; the xArm7 has none.
        for name in ["gen3", "xarm7"] {
            let arm = flexpath_core::RobotModel::builtin_by_name(name).unwrap();
            let (probe, _) = super::probe_on(&arm).unwrap();
            let got = in_tool(&probe);
            assert_eq!(got.len(), want.len());
            for (g, w) in got.iter().zip(&want) {
                for c in 0..3 {
                    assert!((g[c] - w[c]).abs() < 1e-12, "{name}: {g:?} vs {w:?}");
                }
            }
            // And the probe points away from the arm: its tip beyond the flange along the
            // arm's own tool axis.
            let tip = probe.spec().tool.unwrap().translation_m;
            let axis = pose(&arm).rotation * flexpath_core::nalgebra::Vector3::z();
            let along = axis.dot(&flexpath_core::nalgebra::Vector3::from(tip));
            assert!(
                along > 0.15,
                "{name}: the tip {along} m along the tool axis"
            );
        }
    }
}
