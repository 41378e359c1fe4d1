//! Collision-aware planning: certified edges against dense checks, plans that keep their
//! clearance, and the DP's guarantee with a scene.

use flexpath_core::collision::scene::Scene;
use flexpath_core::collision::{Checker, CollisionOptions};
use flexpath_core::ik::Branch;
use flexpath_core::plan::{plan, Branches, CollisionSetup, GridSpec, PlanConfig, PlanError};
use flexpath_core::verify::verify;
use flexpath_core::{Joints, RobotModel};
use rand::Rng;

use crate::common::{random_q, rng, short_path};

/// Every kind of shape, around the space the arm works in.
const SCENE: &str = r#"
[[object]]
name = "table"
shape = "halfspace"
normal = [0, 0, 1]
offset = -0.02
ignore_links = [0, 1]

[[object]]
name = "bed"
shape = "box"
center = [0.55, 0.0, 0.05]
half_extents = [0.25, 0.4, 0.05]
rpy = [0.0, 0.0, 0.3]

[[object]]
name = "ball"
shape = "sphere"
center = [0.3, 0.35, 0.6]
radius = 0.08

[[object]]
name = "rail"
shape = "capsule"
a = [-0.4, -0.4, 0.9]
b = [0.4, -0.4, 0.9]
radius = 0.03

[[object]]
name = "lamp"
shape = "cylinder"
center = [0.0, 0.5, 0.4]
axis = [0, 0, 1]
half_length = 0.4
radius = 0.04

[[object]]
name = "torso"
shape = "convex"
points = [[0.45, -0.15, 0.1], [0.7, -0.15, 0.1], [0.45, 0.15, 0.1], [0.7, 0.15, 0.1],
          [0.5, -0.1, 0.22], [0.65, -0.1, 0.22], [0.5, 0.1, 0.22], [0.65, 0.1, 0.22]]
touch = true
"#;

fn checker(tube: f64) -> Checker {
    let model = RobotModel::panda().with_tool_geometry_builtin("franka_hand");
    let scene = Scene::parse(SCENE, "test scene").unwrap();
    Checker::new(
        &model,
        Some(&scene),
        CollisionOptions {
            tube_rad: tube,
            ..CollisionOptions::default()
        },
    )
    .unwrap()
}

fn encoded(c: &Checker, q: &Joints) -> Option<Vec<u16>> {
    let r = c.record(q);
    if !c.free(&r) {
        return None;
    }
    let mut out = vec![0u16; c.record_len()];
    c.encode_record(&r, &mut out);
    Some(out)
}

#[test]
fn certified_edges_are_never_accepted_when_a_dense_check_finds_a_collision() {
    let model = RobotModel::panda();
    let tube = 0.002;
    let c = checker(tube);
    let mut rng = rng(41);
    let step: Joints = model.limits().qd_max_rad_s.map(|v| v * 0.01);
    let (mut near, mut accepted, mut rejected, mut came_close) = (0, 0, 0, 0);
    while near < 3000 {
        let qa = random_q(&model, &mut rng);
        let Some(ra) = encoded(&c, &qa) else { continue };
        // Near an obstacle or another link: within 4 cm of what it must keep.
        let (scene, own) = c.minima(&qa);
        let close = scene.is_some_and(|d| d < 0.07) || own.is_some_and(|d| d < 0.04);
        if !close {
            continue;
        }
        let scale = rng.random_range(0.2..3.0);
        let qb: Joints =
            std::array::from_fn(|j| qa[j] + rng.random_range(-1.0..1.0) * step[j] * scale);
        let Some(rb) = encoded(&c, &qb) else { continue };
        near += 1;
        if !c.edge_ok(&qa, &ra, &qb, &rb) {
            rejected += 1;
            continue;
        }
        accepted += 1;
        // Dense check of the tube: 200 points along the chord, each also displaced to
        // random corners of the tube.
        let mut quick = true;
        for s in 0..=200 {
            let t = f64::from(s) / 200.0;
            let base: Joints = std::array::from_fn(|j| qa[j] + (qb[j] - qa[j]) * t);
            for corner in 0..4 {
                let q: Joints = std::array::from_fn(|j| {
                    if corner == 0 {
                        base[j]
                    } else {
                        base[j] + if rng.random_bool(0.5) { tube } else { -tube }
                    }
                });
                let r = c.record(&q);
                assert!(
                    c.free(&r),
                    "certified edge {qa:?} -> {qb:?} collides at t = {t}: {:?}",
                    c.contacts(&q)
                );
                quick &= r.values().iter().all(|v| *v > 0.1);
            }
        }
        if !quick {
            came_close += 1;
        }
    }
    eprintln!(
        "near edges: accepted {accepted}, rejected {rejected}, accepted and close {came_close}"
    );
    // The test means something only if both outcomes occur near obstacles.
    assert!(
        accepted > 500 && rejected > 100,
        "accepted {accepted}, rejected {rejected}"
    );
    assert!(
        came_close > 100,
        "only {came_close} accepted edges came close"
    );
}

#[test]
fn the_self_collision_pairs_catch_the_hand_against_link_5() {
    // COLLISION.md section 3: link 5 against the hand in 2.6 % of random Panda
    // configurations (and none of the FR3's, q6 >= 0.5445).
    let panda = RobotModel::panda().with_tool_geometry_builtin("franka_hand");
    let c = Checker::new(&panda, None, CollisionOptions::default()).unwrap();
    let mut rng = rng(7);
    let (mut hand5, n) = (0, 20_000);
    for _ in 0..n {
        let q = random_q(&panda, &mut rng);
        if c.contacts(&q)
            .iter()
            .any(|x| x.what.contains("link 5") && x.what.contains("hand_"))
        {
            hand5 += 1;
        }
    }
    let share = f64::from(hand5) / f64::from(n);
    eprintln!("link 5 vs hand: {share}");
    assert!(
        (0.01..0.05).contains(&share),
        "link 5 vs hand in {share:.3} of configurations"
    );
    let home = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
    assert!(c.contacts(&home).is_empty(), "{:?}", c.contacts(&home));
}

/// A ball where the elbow of many of the circle's IK solutions goes.
const ELBOW_SCENE: &str = r#"
[[object]]
name = "bed"
shape = "box"
center = [0.6, 0.0, -0.05]
half_extents = [0.3, 0.5, 0.05]

[[object]]
name = "lamp head"
shape = "sphere"
center = [0.4, 0.25, 0.45]
radius = 0.05
"#;

#[test]
fn plans_with_a_scene_keep_the_clearance_and_all_branches_never_do_worse() {
    let model = RobotModel::panda();
    let scene = Scene::parse(ELBOW_SCENE, "elbow scene").unwrap();
    let path = short_path(60, 0.01, 1.0);
    let mut checked = 0;
    for m in [180, 360] {
        let mut d = Vec::new();
        for branches in [
            Branches::All,
            Branches::Single(Branch::from_label("A-B+C+").unwrap()),
        ] {
            let cfg = PlanConfig {
                grid: GridSpec {
                    param_samples: m,
                    offset_steps: 5,
                    branches,
                    ..GridSpec::default()
                },
                collision: Some(CollisionSetup {
                    scene: Some(scene.clone()),
                    options: CollisionOptions::default(),
                }),
                ..PlanConfig::default()
            };
            match plan(&model, &path, &cfg, &mut flexpath_core::plan::NoProgress) {
                Ok((p, stats)) => {
                    let r = verify(&p).unwrap();
                    let min = r.min_clearance_m.unwrap();
                    assert!(min >= 0.03 - 1e-9, "m {m}: a node at {min} m");
                    assert!(r.edges_certified > 0);
                    // The scene removed nodes: the test plans around it.
                    let free = plan(
                        &model,
                        &path,
                        &PlanConfig {
                            collision: None,
                            ..cfg.clone()
                        },
                        &mut flexpath_core::plan::NoProgress,
                    )
                    .unwrap()
                    .1;
                    assert!(
                        stats.nodes_built < free.nodes_built,
                        "m {m}: the scene removed nothing"
                    );
                    d.push(p.d);
                    checked += 1;
                }
                Err(PlanError::NoPlan { .. }) => d.push(-1),
                Err(e) => panic!("{e}"),
            }
        }
        assert!(
            d[0] >= d[1],
            "m {m}: all-branch d {} below single-branch d {}",
            d[0],
            d[1]
        );
    }
    assert!(checked >= 2);
}

#[test]
fn a_path_point_that_only_collisions_block_is_named_with_the_object() {
    let model = RobotModel::panda();
    // A ball around the flange's position at the circle's start: no solution survives.
    let text = r#"
[[object]]
name = "obstacle on the path"
shape = "sphere"
center = [0.5, 0.0, 0.15]
radius = 0.05
"#;
    let cfg = PlanConfig {
        grid: GridSpec {
            param_samples: 90,
            offset_steps: 2,
            ..GridSpec::default()
        },
        collision: Some(CollisionSetup {
            scene: Some(Scene::parse(text, "s").unwrap()),
            options: CollisionOptions::default(),
        }),
        ..PlanConfig::default()
    };
    let e = plan(
        &model,
        &short_path(5, 0.01, 1.0),
        &cfg,
        &mut flexpath_core::plan::NoProgress,
    )
    .unwrap_err();
    let msg = e.to_string();
    eprintln!("{msg}");
    assert!(matches!(e, PlanError::NoNode { i: 0, .. }), "{msg}");
    assert!(msg.contains("obstacle on the path"), "{msg}");
    assert!(msg.contains("closer to the scene"), "{msg}");
}
