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

#[test]
fn the_xarm7_capsules_leave_its_named_poses_free_and_rule_out_some_configurations() {
    // The fitted capsules (scripts/fit_xarm7_capsules.py) and the SRDF's pairs: the SRDF's
    // named states "home" and "hold-up" (-1.5708 there) are free of self-contact; random configurations are
    // caught sometimes, not never and not mostly.
    let xarm = RobotModel::xarm7();
    let c = Checker::new(&xarm, None, CollisionOptions::default()).unwrap();
    for (name, q) in [
        ("home", [0.0; 7]),
        (
            "hold-up",
            [0.0, 0.0, 0.0, 0.0, 0.0, -std::f64::consts::FRAC_PI_2, 0.0],
        ),
    ] {
        assert!(c.contacts(&q).is_empty(), "{name}: {:?}", c.contacts(&q));
    }
    let mut rng = rng(11);
    let (mut hit, n) = (0, 20_000);
    for _ in 0..n {
        if !c.contacts(&random_q(&xarm, &mut rng)).is_empty() {
            hit += 1;
        }
    }
    let share = f64::from(hit) / f64::from(n);
    eprintln!("xarm7 self-contact in {share:.3} of random configurations");
    assert!((0.01..0.5).contains(&share), "{share}");
}

#[test]
#[allow(clippy::approx_constant)] // the SRDF's values as written (3.14, 1.57)
fn the_gen3_capsules_leave_its_named_poses_free_and_rule_out_some_configurations() {
    // The fitted capsules (scripts/fit_gen3_capsules.py) and the SRDF's pairs: the named
    // states of ros2_kortex's gen3.srdf ("Home", "Retract", "Vertical") are free of
    // self-contact; random configurations are caught sometimes, not never and not mostly.
    let gen3 = RobotModel::gen3();
    let c = Checker::new(&gen3, None, CollisionOptions::default()).unwrap();
    assert_eq!(c.pair_count(), 7, "the SRDF leaves 7 pairs of links");
    for (name, q) in [
        ("Home", [0.0, 0.26, 3.14, -2.27, 0.0, 0.96, 1.57]),
        ("Retract", [0.0, -0.35, 3.14, -2.54, 0.0, -0.87, 1.57]),
        ("Vertical", [0.0; 7]),
    ] {
        assert!(c.contacts(&q).is_empty(), "{name}: {:?}", c.contacts(&q));
    }
    let mut rng = rng(12);
    let (mut hit, n) = (0, 20_000);
    for _ in 0..n {
        if !c.contacts(&random_q(&gen3, &mut rng)).is_empty() {
            hit += 1;
        }
    }
    let share = f64::from(hit) / f64::from(n);
    eprintln!("gen3 self-contact in {share:.3} of random configurations");
    assert!((0.005..0.5).contains(&share), "{share}");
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

/// The 12 triangles of an axis-aligned box (outward), as an inline mesh object.
fn box_mesh_toml(name: &str, c: [f64; 3], h: [f64; 3]) -> String {
    let mut v = Vec::new();
    for i in 0..8 {
        let s = |b: usize, k: usize| c[k] + if i & b == 0 { -h[k] } else { h[k] };
        v.push(format!("[{}, {}, {}]", s(1, 0), s(2, 1), s(4, 2)));
    }
    // Corner i has x from bit 1, y from bit 2, z from bit 4.
    let faces = [
        [0, 2, 3, 1], // z-
        [4, 5, 7, 6], // z+
        [0, 1, 5, 4], // y-
        [2, 6, 7, 3], // y+
        [0, 4, 6, 2], // x-
        [1, 3, 7, 5], // x+
    ];
    let mut t = Vec::new();
    for f in faces {
        t.push(format!("[{}, {}, {}]", f[0], f[1], f[2]));
        t.push(format!("[{}, {}, {}]", f[0], f[2], f[3]));
    }
    format!(
        "[[object]]\nname = \"{name}\"\nshape = \"mesh\"\nvertices = [{}]\ntriangles = [{}]\n",
        v.join(", "),
        t.join(", ")
    )
}

#[test]
fn a_box_given_as_a_mesh_gives_the_boxs_distances_and_collisions() {
    let model = RobotModel::panda().with_tool_geometry_builtin("franka_hand");
    // A flat box that capsules cross, and a big one that holds whole capsules inside.
    for (c, h) in [
        ([0.45, 0.1, 0.35], [0.12, 0.2, 0.08]),
        ([0.5, 0.0, 0.45], [0.3, 0.35, 0.3]),
    ] {
        box_and_mesh_agree(&model, c, h);
    }
}

fn box_and_mesh_agree(model: &RobotModel, c: [f64; 3], h: [f64; 3]) {
    let as_box = format!(
        "[[object]]\nname = \"b\"\nshape = \"box\"\ncenter = {c:?}\nhalf_extents = {h:?}\n"
    );
    let boxed = Scene::parse(&as_box, "box").unwrap();
    let meshed = Scene::parse(&box_mesh_toml("b", c, h), "mesh").unwrap();
    assert!(meshed.warnings().is_empty(), "{:?}", meshed.warnings());
    let opts = CollisionOptions {
        self_collision: false,
        ..CollisionOptions::default()
    };
    let cb = Checker::new(model, Some(&boxed), opts).unwrap();
    let cm = Checker::new(model, Some(&meshed), opts).unwrap();
    let mut rng = rng(11);
    let (mut near, mut inside) = (0, 0);
    for _ in 0..20_000 {
        let q = random_q(model, &mut rng);
        // Every capsule's entry (the record's first two are minima).
        let (rb, rm) = (cb.record(&q), cm.record(&q));
        for (&db, &dm) in rb.values().iter().zip(rm.values()) {
            // A capsule inside the box: both in collision (the mesh is a closed solid).
            assert_eq!(db < 0.0, dm < 0.0, "q {q:?}: box {db}, mesh {dm}");
            if db.min(dm) >= 0.0 && db.min(dm) <= 0.04 {
                assert!((db - dm).abs() < 1e-9, "q {q:?}: box {db}, mesh {dm}");
                near += 1;
            }
            // Wholly inside (deeper than any capsule's radius).
            if dm < -0.1 {
                inside += 1;
            }
        }
    }
    eprintln!("{near} near, {inside} deep");
    assert!(near > 200 && inside > 50, "{near} near, {inside} deep");
}

#[test]
fn plans_with_a_mesh_from_a_file_verify_and_a_moved_mesh_does_not() {
    // The elbow scene with the lamp head as a sphere mesh in a binary STL beside the scene.
    let dir = tempfile::tempdir().unwrap();
    let (c, r, rings, segs) = ([0.4, 0.25, 0.45], 0.05, 12, 18);
    let mut tris: Vec<[[f32; 3]; 3]> = Vec::new();
    let p = |i: usize, j: usize| {
        let th = std::f64::consts::PI * i as f64 / rings as f64;
        let ph = 2.0 * std::f64::consts::PI * j as f64 / segs as f64;
        [
            (c[0] + r * th.sin() * ph.cos()) as f32,
            (c[1] + r * th.sin() * ph.sin()) as f32,
            (c[2] + r * th.cos()) as f32,
        ]
    };
    for i in 0..rings {
        for j in 0..segs {
            let (a, b, cc, d) = (p(i, j), p(i + 1, j), p(i + 1, j + 1), p(i, j + 1));
            if i > 0 {
                tris.push([a, b, d]);
            }
            if i + 1 < rings {
                tris.push([b, cc, d]);
            }
        }
    }
    let mut stl = vec![0u8; 80];
    stl.extend((tris.len() as u32).to_le_bytes());
    for t in &tris {
        stl.extend([0u8; 12]);
        for v in t {
            for x in v {
                stl.extend(x.to_le_bytes());
            }
        }
        stl.extend([0u8; 2]);
    }
    std::fs::create_dir(dir.path().join("meshes")).unwrap();
    std::fs::write(dir.path().join("meshes/lamp.stl"), &stl).unwrap();
    let text = "[[object]]\nname = \"bed\"\nshape = \"box\"\ncenter = [0.6, 0.0, -0.05]\nhalf_extents = [0.3, 0.5, 0.05]\n\n[[object]]\nname = \"lamp head\"\nshape = \"mesh\"\nfile = \"meshes/lamp.stl\"\n";
    let scene_file = dir.path().join("scene.toml");
    let scene = Scene::parse(text, &scene_file.display().to_string()).unwrap();
    // Some poles' slivers, if any, are reported, never an open surface.
    assert!(
        !scene.warnings().iter().any(|w| w.contains("open")),
        "{:?}",
        scene.warnings()
    );
    let model = RobotModel::panda();
    let cfg = PlanConfig {
        grid: GridSpec {
            param_samples: 180,
            offset_steps: 5,
            ..GridSpec::default()
        },
        collision: Some(CollisionSetup {
            scene: Some(scene),
            options: CollisionOptions::default(),
        }),
        ..PlanConfig::default()
    };
    let path = short_path(60, 0.01, 1.0);
    let (p, _) = plan(&model, &path, &cfg, &mut flexpath_core::plan::NoProgress).unwrap();
    let r = verify(&p).unwrap();
    assert!(r.min_clearance_m.unwrap() >= 0.03 - 1e-9);
    // The plan file keeps the mesh: it reads back without the STL.
    let bytes = p.to_bytes();
    drop(dir);
    let back = flexpath_core::plan::Plan::from_bytes(&bytes).unwrap();
    verify(&back).unwrap();
    // Read from its file a block at a time, the verifier finds the same.
    let files = tempfile::tempdir().unwrap();
    let file = files.path().join("mesh.fxp");
    std::fs::write(&file, &bytes).unwrap();
    let mut blocks = flexpath_core::plan::PlanBlocks::open(&file).unwrap();
    assert_eq!(
        flexpath_core::verify::verify_blocks(&mut blocks, &mut flexpath_core::plan::NoProgress)
            .unwrap(),
        Some(r.clone())
    );
    // The same mesh moved onto the flange of the start node: the verifier (its own code)
    // rejects the plan.
    let mut moved = back.clone();
    let flange = flexpath_core::kinematics::fk(&model, &moved.nodes[moved.start as usize].q);
    let shift = flange.translation.vector - nalgebra::Vector3::from(c);
    let col = moved.collision.as_mut().unwrap();
    for o in &mut col.scene.as_mut().unwrap().object {
        if let flexpath_core::collision::scene::ShapeSpec::Mesh { vertices, .. } = &mut o.shape {
            for v in vertices.iter_mut() {
                for k in 0..3 {
                    v[k] += shift[k];
                }
            }
        }
    }
    let e = verify(&moved).unwrap_err();
    assert!(e.what.contains("lamp head"), "{}", e.what);
    // Checked against a scene (`simulate --scene`): the file read a block at a time gives
    // what the plan in memory gives, for its own scene and for the moved one.
    for scene_of in [&back, &moved] {
        let col = scene_of.collision.as_ref().unwrap();
        let spec = col.scene.clone().unwrap();
        let checker = CollisionSetup {
            scene: Some(flexpath_core::collision::scene::Scene::from_spec(spec, "test").unwrap()),
            options: col.options,
        }
        .checker(&model)
        .unwrap();
        let mut blocks = flexpath_core::plan::PlanBlocks::open(&file).unwrap();
        let streamed = flexpath_core::plan::check_nodes_against(&mut blocks, &checker);
        assert_eq!(streamed, back.check_against(&checker));
        if std::ptr::eq(scene_of, &back) {
            assert_eq!(streamed, Ok(r.edges_certified));
        } else {
            assert!(streamed.unwrap_err().what.contains("lamp head"));
        }
    }
}
