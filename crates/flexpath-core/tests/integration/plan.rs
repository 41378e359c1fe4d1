//! The planner against a brute-force adversary, the verifier against corrupted plans, and
//! plan files.

use crate::common::short_path;
use flexpath_core::ik::{ArmIk, Branch, RedundantIk};
use flexpath_core::path::Path;
use flexpath_core::plan::file::PlanFileError;
use flexpath_core::plan::NoProgress;
use flexpath_core::plan::{
    plan, Branches, EnforcedLimits, GridSpec, Plan, PlanConfig, PlanError, PolicyRule, NO_NODE,
};
use flexpath_core::verify::verify;
use flexpath_core::{Joints, RobotModel};

/// Every node of a grid, enumerated straight from the IK (independently of the planner):
/// `nodes[i][kk]` lists the joint vectors at point `i`, offset row `kk`.
fn enumerate_nodes(model: &RobotModel, path: &Path, spec: &GridSpec) -> Vec<Vec<Vec<Joints>>> {
    enumerate_cells(model, path, spec)
        .into_iter()
        .map(|layer| {
            layer
                .into_iter()
                .map(|row| row.into_iter().map(|(_, q)| q).collect())
                .collect()
        })
        .collect()
}

/// [`enumerate_nodes`] with each node's parameter sample index.
fn enumerate_cells(
    model: &RobotModel,
    path: &Path,
    spec: &GridSpec,
) -> Vec<Vec<Vec<(usize, Joints)>>> {
    let ik = ArmIk::new(model).unwrap();
    let lim = EnforcedLimits::new(model, spec);
    let o = spec.offset_steps as i32;
    let q7s = spec.param_values_rad(model);
    assert_eq!(q7s.len(), spec.param_samples);
    path.points()
        .iter()
        .map(|p| {
            (-o..=o)
                .map(|k| {
                    let pose = p.adjusted(spec.offset_m(k));
                    let mut v = Vec::new();
                    for (j, &q7) in q7s.iter().enumerate() {
                        for s in ik.solve(&pose, q7).unwrap() {
                            let ok_branch = match spec.branches {
                                Branches::All => true,
                                Branches::Single(b) => s.branch == b,
                            };
                            if lim.contains(&s.q)
                                && ok_branch
                                && (spec.singularity_threshold == 0.0
                                    || s.factors.min() >= spec.singularity_threshold)
                            {
                                v.push((j, s.q));
                            }
                        }
                    }
                    v
                })
                .collect()
        })
        .collect()
}

/// Can the arm standing on `q` at point `i`, offset row `kk`, follow every remaining offset
/// sequence with steps of at most `t`? Exhaustive game search (no memoization): for every
/// next offset, some successor within the velocity limits must win.
fn wins(
    nodes: &[Vec<Vec<Joints>>],
    step: &Joints,
    i: usize,
    kk: usize,
    q: &Joints,
    t: usize,
) -> bool {
    if i + 1 == nodes.len() {
        return true;
    }
    let rows = nodes[i + 1].len();
    (kk.saturating_sub(t)..=(kk + t).min(rows - 1)).all(|kp| {
        nodes[i + 1][kp].iter().any(|s| {
            (0..7).all(|c| (s[c] - q[c]).abs() <= step[c]) && wins(nodes, step, i + 1, kp, s, t)
        })
    })
}

/// The largest `t` (up to 2o) that some start node wins, or -1.
fn brute_force_d_max(model: &RobotModel, path: &Path, spec: &GridSpec) -> i32 {
    let nodes = enumerate_nodes(model, path, spec);
    let lim = EnforcedLimits::new(model, spec);
    let step: Joints = std::array::from_fn(|c| lim.qd_max_rad_s[c] * spec.dt_s);
    let kk0 = spec.offset_steps;
    let mut best = -1;
    for t in 0..=2 * spec.offset_steps {
        if nodes[0][kk0]
            .iter()
            .any(|q| wins(&nodes, &step, 0, kk0, q, t))
        {
            best = t as i32;
        } else {
            break;
        }
    }
    best
}

/// A short arc of the paper circle, `points` samples `dt` apart, traversed at `speed` times
/// the paper's speed.
#[test]
fn dp_equals_brute_force_adversary_on_tiny_grids() {
    let model = RobotModel::panda();
    let mut interesting = 0;
    let mut seen = Vec::new();
    for (range_mm, steps, m) in [
        (6.0, 2, 24),
        (12.0, 2, 24),
        (20.0, 3, 16),
        (30.0, 3, 16),
        (45.0, 2, 24),
        (8.0, 3, 20),
    ] {
        for branches in [Branches::All, Branches::Single(Branch::from_id(0))] {
            let spec = GridSpec {
                dt_s: 0.01,
                param_samples: m,
                offset_min_m: -range_mm * 1e-3,
                offset_max_m: range_mm * 1e-3,
                offset_steps: steps,
                branches,
                singularity_threshold: 0.05,
                braking_margins: true,
                velocity_scale: 1.0,
            };
            let path = short_path(4, 0.01, 1.0);
            let brute = brute_force_d_max(&model, &path, &spec);
            let cfg = PlanConfig {
                grid: spec.clone(),
                ..PlanConfig::default()
            };
            let got = match plan(&model, &path, &cfg, &mut NoProgress) {
                Ok((p, _)) => {
                    verify(&p).unwrap();
                    p.d_max
                }
                Err(PlanError::NoPlan { .. }) => -1,
                Err(e) => panic!("{e}"),
            };
            assert_eq!(
                got, brute,
                "range {range_mm} mm, o {steps}, m {m}, {branches:?}"
            );
            if got > 0 && got < 2 * steps as i32 {
                interesting += 1;
            }
            seen.push(got);
        }
    }
    // The comparison proves little if every case saturates or fails.
    assert!(interesting >= 2, "d_max values {seen:?}");
}

/// A short path through the pose of `q`: `points` samples, the flange moving `step_m` along
/// base x and tilting `tilt_rad` about its own x axis per sample (which moves the wrist point
/// around the flange, so the arm angle must change to follow).
fn line_through(
    model: &RobotModel,
    q: &Joints,
    points: usize,
    dt: f64,
    step_m: f64,
    tilt_rad: f64,
) -> Path {
    let pose = flexpath_core::kinematics::fk(model, q);
    let r0 = nalgebra::UnitQuaternion::from_rotation_matrix(&pose.rotation);
    let p0 = pose.translation.vector;
    let t: Vec<f64> = (0..points).map(|i| i as f64 * dt).collect();
    let pos: Vec<[f64; 3]> = (0..points)
        .map(|i| [p0.x + step_m * i as f64, p0.y, p0.z])
        .collect();
    let quat = (0..points)
        .map(|i| {
            let r = r0
                * nalgebra::UnitQuaternion::from_axis_angle(
                    &nalgebra::Vector3::x_axis(),
                    tilt_rad * i as f64,
                );
            [r.w, r.i, r.j, r.k]
        })
        .collect::<Vec<_>>();
    Path::from_rows(&t, &pos, &quat, None).unwrap()
}

#[test]
fn dp_equals_brute_force_adversary_for_the_iiwa_including_across_psi_pi() {
    // The brute force takes every node of the next layer (no parameter window): it checks
    // the window bound for psi and the wrap of the window across +-pi.
    let model = RobotModel::iiwa14();
    let ik = ArmIk::new(&model).unwrap();
    // A configuration whose arm angle is -3.10 rad: the feasible psi arcs there run across
    // the seam at +-pi.
    let q_wrap = [0.432, 0.624, -0.423, 0.466, 1.467, 0.516, 1.212];
    assert!(ik.param_of(&q_wrap) < -3.0);
    let mut interesting = 0;
    let mut cells_compared = 0;
    let mut seen = Vec::new();
    for (name, path) in [
        ("circle start", short_path(4, 0.01, 1.0)),
        (
            "across psi = pi",
            line_through(&model, &q_wrap, 4, 0.01, 1e-3, 0.0),
        ),
        (
            "across psi = pi, tilting",
            line_through(&model, &q_wrap, 4, 0.01, 1e-3, 0.02),
        ),
        (
            "across psi = pi, tilting back",
            line_through(&model, &q_wrap, 4, 0.01, -1e-3, -0.02),
        ),
    ] {
        for (range_mm, steps, m) in [(6.0, 2, 180), (20.0, 2, 360), (12.0, 3, 120)] {
            let spec = GridSpec {
                dt_s: 0.01,
                param_samples: m,
                offset_min_m: -range_mm * 1e-3,
                offset_max_m: range_mm * 1e-3,
                offset_steps: steps,
                ..GridSpec::default()
            };
            if name.starts_with("across") {
                // Nodes on both sides of the seam at the first point.
                let map = flexpath_core::plan::feasibility_map(
                    &model,
                    &path,
                    &spec,
                    None,
                    false,
                    &mut NoProgress,
                )
                .unwrap();
                let kk = spec.offset_steps;
                assert!(map.branch_count[map.cell(0, kk, 0)] > 0, "psi = -pi");
                assert!(
                    map.branch_count[map.cell(0, kk, m - 1)] > 0,
                    "psi = pi - step"
                );
            }
            let brute = brute_force_d_max(&model, &path, &spec);
            let cfg = PlanConfig {
                grid: spec.clone(),
                ..PlanConfig::default()
            };
            let got = match plan(&model, &path, &cfg, &mut NoProgress) {
                Ok((p, _)) => {
                    verify(&p).unwrap();
                    p.d_max
                }
                Err(PlanError::NoPlan { .. }) => -1,
                Err(e) => panic!("{e}"),
            };
            assert_eq!(got, brute, "{name}: range {range_mm} mm, o {steps}, m {m}");
            // Node by node at the first point: the best L of every cell, also at the edges of
            // the feasible arcs, where keeping the guarantee needs psi to move.
            let cells = enumerate_cells(&model, &path, &spec);
            let nodes = enumerate_nodes(&model, &path, &spec);
            let lim = EnforcedLimits::new(&model, &spec);
            let step: Joints = std::array::from_fn(|c| lim.qd_max_rad_s[c] * spec.dt_s);
            let map = flexpath_core::plan::feasibility_map(
                &model,
                &path,
                &spec,
                None,
                true,
                &mut NoProgress,
            )
            .unwrap();
            let max_l = map.max_l.as_ref().unwrap();
            let kk0 = spec.offset_steps;
            for jj in 0..m {
                let mut best = -1i32;
                for (_, q) in cells[0][kk0].iter().filter(|(j, _)| *j == jj) {
                    for t in 0..=2 * spec.offset_steps {
                        if wins(&nodes, &step, 0, kk0, q, t) {
                            best = best.max(t as i32);
                        } else {
                            break;
                        }
                    }
                }
                let dp = i32::from(max_l[map.cell(0, kk0, jj)]);
                assert_eq!(dp, best, "{name}: m {m}, o {steps}, cell j = {jj}");
                cells_compared += usize::from(best >= 0);
            }
            if got > 0 && got < 2 * steps as i32 {
                interesting += 1;
            }
            seen.push(got);
        }
    }
    assert!(interesting >= 2, "d_max values {seen:?}");
    assert!(
        cells_compared > 500,
        "{cells_compared} cells with nodes compared"
    );
}

/// At dt = 10 ms, q7 may move 0.026 rad per step: 360 samples (0.016 rad apart) let it.
fn paper_spec(m: usize) -> GridSpec {
    GridSpec {
        param_samples: m,
        ..GridSpec::default()
    }
}

fn plan_circle(spec: GridSpec, policy: PolicyRule) -> Plan {
    let model = RobotModel::panda();
    let path = Path::paper_circle(10.0, spec.dt_s).unwrap();
    let cfg = PlanConfig {
        grid: spec,
        policy,
        start_q: None,
        collision: None,
        layer_memory_bytes: None,
    };
    plan(&model, &path, &cfg, &mut NoProgress).unwrap().0
}

#[test]
fn all_branches_never_do_worse_than_one_and_the_verifier_accepts_both() {
    for dt in [0.01, 0.02] {
        let all = plan_circle(
            GridSpec {
                dt_s: dt,
                ..paper_spec(360)
            },
            PolicyRule::MinMotion,
        );
        let one = plan_circle(
            GridSpec {
                dt_s: dt,
                branches: Branches::Single(Branch::from_id(0)),
                ..paper_spec(360)
            },
            PolicyRule::MinMotion,
        );
        assert!(
            all.d_max >= one.d_max,
            "dt {dt}: all {} < single {}",
            all.d_max,
            one.d_max
        );
        assert!(
            all.d_max < 20,
            "dt {dt}: saturated configurations prove little"
        );
        for p in [&all, &one] {
            let r = verify(p).unwrap();
            assert_eq!(r.nodes_unreached, 0);
            assert_eq!(r.nodes_checked, p.nodes.len());
        }
    }
}

#[test]
fn max_l_policy_keeps_the_guarantee_too() {
    let p = plan_circle(paper_spec(360), PolicyRule::MaxL);
    verify(&p).unwrap();
}

#[test]
fn smooth_q7_policy_keeps_d_and_the_guarantee_and_moves_q7_smoothly() {
    let smooth = plan_circle(paper_spec(360), PolicyRule::SmoothQ7);
    let min_motion = plan_circle(paper_spec(360), PolicyRule::MinMotion);
    verify(&smooth).unwrap();
    // Any successor with L >= d keeps the guarantee: the same d.
    assert_eq!(smooth.d, min_motion.d);
    assert_eq!(smooth.policy, PolicyRule::SmoothQ7);
    // Along the zero-offset chain, the energy of q7's second differences (how hard it turns):
    // the smooth schedule turns far less than the min-motion policy, which hugs an edge of the
    // band of nodes that keep the guarantee.
    let turns = |p: &flexpath_core::plan::Plan| {
        let mut q7 = vec![p.nodes[p.start as usize].q[6]];
        let mut x = p.start;
        while let Some(next) = p.successor(x, 0) {
            x = next;
            q7.push(p.nodes[x as usize].q[6]);
        }
        assert_eq!(q7.len(), p.n() + 1);
        // Every 0.5 s, so that the grid's one-sample staircase does not count.
        let w: Vec<f64> = q7.iter().step_by(50).copied().collect();
        w.windows(3)
            .map(|t| (t[2] - 2.0 * t[1] + t[0]).powi(2))
            .sum::<f64>()
    };
    let (a, b) = (turns(&smooth), turns(&min_motion));
    assert!(
        a < 0.25 * b,
        "smooth {a:.2e} rad^2, min-motion {b:.2e} rad^2"
    );
    // Chains converge on the schedule: far fewer distinct nodes are kept.
    assert!(smooth.nodes.len() * 4 < min_motion.nodes.len());
}

#[test]
fn verifier_rejects_corrupted_plans() {
    let good = plan_circle(paper_spec(360), PolicyRule::MinMotion);
    assert!(good.d >= 1);
    let w = (2 * good.d + 1) as usize;
    let mid = good.nodes.iter().position(|n| n.i == 500).unwrap();

    // A raised stop flag ends the check early, without a verdict; a lowered one changes
    // nothing.
    let stop = std::sync::atomic::AtomicBool::new(true);
    assert_eq!(flexpath_core::verify::verify_until(&good, &stop), Ok(None));
    stop.store(false, std::sync::atomic::Ordering::Relaxed);
    assert_eq!(
        flexpath_core::verify::verify_until(&good, &stop).unwrap(),
        Some(verify(&good).unwrap())
    );

    // A node moved: its joints no longer reproduce the adjusted pose.
    let mut bad = good.clone();
    bad.nodes[mid].q[1] += 1e-3;
    let e = verify(&bad).unwrap_err();
    assert!(e.what.contains("FK"), "{e}");
    assert_eq!(e.node, mid);

    // A velocity violation: a successor swapped for a node of the same point and offset far
    // away in q7.
    let mut bad = good.clone();
    let (x, slot, far) = (0..good.nodes.len())
        .filter(|&x| (good.nodes[x].i as usize) < good.n())
        .find_map(|x| {
            let nd = good.nodes[x];
            (0..w).find_map(|e| {
                let s = good.next[x * w + e];
                if s == NO_NODE {
                    return None;
                }
                let sn = good.nodes[s as usize];
                good.nodes
                    .iter()
                    .position(|o| o.i == sn.i && o.k == sn.k && (o.q[6] - nd.q[6]).abs() > 0.2)
                    .map(|far| (x, x * w + e, far))
            })
        })
        .expect("a layer with two far-apart q7 values");
    bad.next[slot] = far as u32;
    let e = verify(&bad).unwrap_err();
    assert!(e.what.contains("moves joint"), "{e}");
    assert_eq!(e.node, x);

    // A missing successor.
    let mut bad = good.clone();
    let x = bad
        .nodes
        .iter()
        .position(|n| n.i == 300 && n.k.abs() < good.o() - good.d)
        .unwrap();
    bad.next[x * w + w / 2] = NO_NODE;
    let e = verify(&bad).unwrap_err();
    assert!(e.what.contains("no successor"), "{e}");

    // A successor that is not in the next point's nodes (here: a node of the point after).
    let mut bad = good.clone();
    let x = bad.nodes.iter().position(|n| n.i == 200).unwrap();
    let two_on = bad.nodes.iter().position(|n| n.i == 202).unwrap();
    bad.next[x * w] = two_on as u32;
    let e = verify(&bad).unwrap_err();
    assert!(e.what.contains("not a node of point 201"), "{e}");
    assert_eq!(e.node, x);

    // Nodes out of the order of their points.
    let mut bad = good.clone();
    let y = bad.nodes.iter().position(|n| n.i == 400).unwrap();
    bad.nodes[y].i = 398;
    let e = verify(&bad).unwrap_err();
    assert!(e.what.contains("not in the order of their points"), "{e}");
    assert_eq!(e.node, y);

    // Limits tighter than the nodes use.
    let mut bad = good.clone();
    bad.limits.qd_max_rad_s[0] *= 0.01;
    assert!(verify(&bad).is_err());
}

/// A plan in the version 1 layout (flexpath's plan files before session 6), written here
/// from its documentation; `header` is the JSON header (the same in both versions).
fn write_v1(p: &Plan, header: &[u8]) -> Vec<u8> {
    let mut b = b"FLEXPLAN".to_vec();
    b.extend_from_slice(&1u32.to_le_bytes());
    b.extend_from_slice(&(header.len() as u32).to_le_bytes());
    b.extend_from_slice(header);
    for pt in &p.path {
        let m = pt.base_from_target.to_homogeneous();
        let vals = [
            pt.t_s,
            m[(0, 0)],
            m[(0, 1)],
            m[(0, 2)],
            m[(1, 0)],
            m[(1, 1)],
            m[(1, 2)],
            m[(2, 0)],
            m[(2, 1)],
            m[(2, 2)],
            m[(0, 3)],
            m[(1, 3)],
            m[(2, 3)],
            pt.normal.x,
            pt.normal.y,
            pt.normal.z,
        ];
        for v in vals {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    for nd in &p.nodes {
        b.extend_from_slice(&nd.i.to_le_bytes());
        b.extend_from_slice(&nd.k.to_le_bytes());
        b.extend_from_slice(&nd.j.to_le_bytes());
        b.extend_from_slice(&[nd.branch, nd.l as u8, 0, 0]);
        for v in nd.q {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    for s in &p.next {
        b.extend_from_slice(&s.to_le_bytes());
    }
    let crc = crc32fast::hash(&b);
    b.extend_from_slice(&crc.to_le_bytes());
    b
}

#[test]
fn plan_files_round_trip_and_reject_corruption() {
    let p = plan_circle(
        GridSpec {
            dt_s: 0.02,
            ..paper_spec(360)
        },
        PolicyRule::MinMotion,
    );
    let bytes = p.to_bytes();
    assert_eq!(Plan::from_bytes(&bytes).unwrap(), p);

    let mut flipped = bytes.clone();
    let at = bytes.len() / 2;
    flipped[at] ^= 0x40;
    assert!(matches!(
        Plan::from_bytes(&flipped),
        Err(PlanFileError::Corrupt(_))
    ));
    assert!(matches!(
        Plan::from_bytes(&bytes[..bytes.len() - 100]),
        Err(PlanFileError::Corrupt(_))
    ));
    let mut version = bytes.clone();
    version[8] = 3;
    assert_eq!(
        Plan::from_bytes(&version),
        Err(PlanFileError::Version { found: 3 })
    );
    // The compressed format is a fraction of the raw size (nodes 72 bytes, successors 4).
    let raw = p.nodes.len() * 72 + p.next.len() * 4 + p.path.len() * 128;
    assert!(bytes.len() * 2 < raw, "{} of {raw} bytes", bytes.len());
    // Changed bytes under a recomputed file checksum: each block's own checksum, its
    // lengths and the structure checks refuse them (never a panic).
    let with_crc = |mut b: Vec<u8>| {
        let n = b.len() - 4;
        let crc = crc32fast::hash(&b[..n]);
        b[n..].copy_from_slice(&crc.to_le_bytes());
        b
    };
    let h_len = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]) as usize;
    let body = 16 + h_len;
    for at in (body..bytes.len() - 4).step_by((bytes.len() - body) / 199 + 1) {
        for delta in [1u8, 0x80] {
            let mut b = bytes.clone();
            b[at] = b[at].wrapping_add(delta);
            assert!(
                Plan::from_bytes(&with_crc(b)).is_err(),
                "byte {at} + {delta}"
            );
        }
    }
    // A version 1 file (the uncompressed layout of earlier builds) is still read.
    assert_eq!(
        Plan::from_bytes(&write_v1(&p, &bytes[16..body])).unwrap(),
        p
    );
    assert_eq!(
        Plan::from_bytes(b"not a plan at all"),
        Err(PlanFileError::NotAPlan)
    );
    assert!(Plan::from_bytes(&[]).is_err());
    p.check_robot(&RobotModel::panda()).unwrap();
    assert!(matches!(
        p.check_robot(&RobotModel::fr3()),
        Err(PlanFileError::WrongRobot { .. })
    ));
    // Every byte flipped somewhere is caught (checksum) or refused, never a panic.
    for at in (0..bytes.len()).step_by(bytes.len() / 97 + 1) {
        let mut b = bytes.clone();
        b[at] = b[at].wrapping_add(1);
        assert!(Plan::from_bytes(&b).is_err(), "byte {at}");
    }
}

#[test]
fn export_json_has_the_documented_schema() {
    let p = plan_circle(
        GridSpec {
            dt_s: 0.02,
            ..paper_spec(360)
        },
        PolicyRule::MinMotion,
    );
    // Written a block of nodes at a time, from the plan in memory and from its file: the
    // same bytes as the whole export.
    let whole = serde_json::to_string(&p.export()).unwrap();
    let mut streamed = Vec::new();
    flexpath_core::plan::write_export(&mut p.blocks(), &mut streamed).unwrap();
    assert!(
        streamed == whole.as_bytes(),
        "export from the plan's blocks differs"
    );
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("p.fxp");
    std::fs::write(&file, p.to_bytes()).unwrap();
    let mut blocks = flexpath_core::plan::PlanBlocks::open(&file).unwrap();
    assert!(flexpath_core::plan::NodeBlocks::node_count(&blocks) > 65_536);
    let mut streamed = Vec::new();
    flexpath_core::plan::write_export(&mut blocks, &mut streamed).unwrap();
    assert!(
        streamed == whole.as_bytes(),
        "export from the plan file differs"
    );
    let v = serde_json::to_value(p.export()).unwrap();
    let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
    let mut want = vec![
        "format",
        "version",
        "d",
        "offsets_m",
        "param",
        "param_values_rad",
        // The old name, kept for q7 plans.
        "q7_values_rad",
        "times_s",
        "poses",
        "normals",
        "q_min",
        "q_max",
        "qd_max",
        "start",
        "nodes",
        // The robot's capsules (a plan made with a scene also has "collision").
        "geometry",
    ];
    want.sort_unstable();
    let mut got = keys.clone();
    got.sort_unstable();
    assert_eq!(got, want);
    assert_eq!(v["format"], "flexpath-plan-export");
    assert_eq!(v["version"], 1);
    assert_eq!(v["param"], "q7");
    assert_eq!(v["param_values_rad"], v["q7_values_rad"]);
    let o = p.o() as usize;
    assert_eq!(v["offsets_m"].as_array().unwrap().len(), 2 * o + 1);
    assert_eq!(v["poses"][0].as_array().unwrap().len(), 16);
    let nodes = v["nodes"].as_array().unwrap();
    assert_eq!(nodes.len(), p.nodes.len());
    let d = p.d as usize;
    for nd in nodes {
        let mut k: Vec<&str> = nd.as_object().unwrap().keys().map(String::as_str).collect();
        k.sort_unstable();
        assert_eq!(k, ["L", "branch", "i", "j", "k", "next", "q"]);
        let next = nd["next"].as_array().unwrap();
        if nd["i"].as_u64().unwrap() as usize == p.n() {
            assert!(next.is_empty());
        } else {
            assert_eq!(next.len(), 2 * d + 1);
            let kk = nd["k"].as_i64().unwrap();
            for (e, s) in next.iter().enumerate() {
                let kp = kk - d as i64 + e as i64;
                assert_eq!(s.as_i64().unwrap() == -1, kp.abs() > o as i64);
            }
        }
    }
}

#[test]
fn impossible_plans_name_the_point_offset_and_reason() {
    let model = RobotModel::panda();
    // Offsets of +-0.5 m leave the workspace.
    let path = Path::paper_circle(10.0, 0.01).unwrap();
    let cfg = PlanConfig {
        grid: GridSpec {
            offset_min_m: -0.5,
            offset_max_m: 0.5,
            ..paper_spec(120)
        },
        ..PlanConfig::default()
    };
    let e = plan(&model, &path, &cfg, &mut NoProgress).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, PlanError::NoNode { i: 0, .. }), "{msg}");
    assert!(
        msg.contains("sampling point 0")
            && msg.contains("offset index")
            && msg.contains("flexpath map"),
        "{msg}"
    );

    // A circle in 0.5 s is far too fast to follow even at constant offset.
    let path = Path::paper_circle(0.5, 0.01).unwrap();
    let cfg = PlanConfig {
        grid: paper_spec(360),
        ..PlanConfig::default()
    };
    let e = plan(&model, &path, &cfg, &mut NoProgress).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, PlanError::NoPlan { .. }), "{msg}");
    assert!(
        msg.contains("d_max = -1") && msg.contains("velocity-feasible"),
        "{msg}"
    );
}

#[test]
fn start_q_picks_the_nearest_start_node() {
    let model = RobotModel::panda();
    let path = Path::paper_circle(10.0, 0.02).unwrap();
    let free = plan_circle(
        GridSpec {
            dt_s: 0.02,
            ..paper_spec(360)
        },
        PolicyRule::MinMotion,
    );
    let mut want = free.nodes[0].q;
    want[6] = (want[6] + 1.0).min(2.5);
    let cfg = PlanConfig {
        grid: GridSpec {
            dt_s: 0.02,
            ..paper_spec(360)
        },
        policy: PolicyRule::MinMotion,
        start_q: Some(want),
        collision: None,
        layer_memory_bytes: None,
    };
    let (p, _) = plan(&model, &path, &cfg, &mut NoProgress).unwrap();
    verify(&p).unwrap();
    assert!((p.nodes[0].q[6] - want[6]).abs() < (free.nodes[0].q[6] - want[6]).abs());
    assert!(p.d <= p.d_max);
    // Written block by block as it is planned: the same file (with this start's own d).
    let mut file = Vec::new();
    flexpath_core::plan::plan_to_file(&model, &path, &cfg, &mut NoProgress, &mut file).unwrap();
    assert!(file == p.to_bytes());
}

/// Planning with the finished layers spilled to the temporary file (a budget of one byte:
/// every layer but the one being added goes out, and comes back in the forward pass) gives
/// the same plan, byte for byte, as planning in memory: for every policy, with self-collision
/// records (which are spilled too), and for the iiwa.
#[test]
fn a_small_memory_budget_gives_the_same_plan_byte_for_byte() {
    let model = RobotModel::panda();
    let path = Path::paper_circle(10.0, 0.02).unwrap();
    let collision =
        flexpath_core::plan::CollisionSetup::for_robot(&model, None, 0.03, true, 0.002).unwrap();
    for (policy, collision) in [
        (PolicyRule::MinMotion, None),
        (PolicyRule::SmoothQ7, None),
        (PolicyRule::MaxL, collision),
    ] {
        let cfg = PlanConfig {
            grid: GridSpec {
                dt_s: 0.02,
                ..paper_spec(360)
            },
            policy,
            collision,
            layer_memory_bytes: Some(u64::MAX),
            ..PlanConfig::default()
        };
        let (free, free_stats) = plan(&model, &path, &cfg, &mut NoProgress).unwrap();
        assert_eq!(free_stats.spilled_bytes, 0);
        let tight = PlanConfig {
            layer_memory_bytes: Some(1),
            ..cfg.clone()
        };
        let (spilled, stats) = plan(&model, &path, &tight, &mut NoProgress).unwrap();
        assert!(
            stats.spilled_bytes > 1 << 20,
            "{policy:?}: {} bytes",
            stats.spilled_bytes
        );
        assert!(free.d >= 1, "{policy:?}");
        assert!(
            free.to_bytes() == spilled.to_bytes(),
            "{policy:?}: the plans differ"
        );
        // Planned straight into the file, block by block (the plan never whole in memory):
        // the same bytes, with either budget.
        for c in [&cfg, &tight] {
            let mut file = Vec::new();
            let (head, st, bytes) =
                flexpath_core::plan::plan_to_file(&model, &path, c, &mut NoProgress, &mut file)
                    .unwrap();
            assert_eq!(bytes as usize, file.len());
            assert_eq!(head, free.head);
            assert_eq!(st.nodes_kept, free.nodes.len() as u64);
            assert!(
                file == free.to_bytes(),
                "{policy:?}: the plan written block by block differs"
            );
        }
        assert!(free.nodes.len() > 4 * 65_536 || policy != PolicyRule::MinMotion);
    }
    let iiwa = RobotModel::iiwa14();
    let path =
        Path::paper_circle_with(10.0, 0.01, flexpath_core::path::PAPER_CIRCLE_CENTER_M, 0.75)
            .unwrap();
    let cfg = PlanConfig {
        grid: GridSpec {
            param_samples: 180,
            ..GridSpec::default()
        },
        ..PlanConfig::default()
    };
    let a = plan(&iiwa, &path, &cfg, &mut NoProgress);
    let b = plan(
        &iiwa,
        &path,
        &PlanConfig {
            layer_memory_bytes: Some(1),
            ..cfg.clone()
        },
        &mut NoProgress,
    );
    match (a, b) {
        (Ok((a, _)), Ok((b, _))) => assert!(a.to_bytes() == b.to_bytes()),
        (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string()),
        _ => panic!("the budget changed whether the iiwa has a plan"),
    }
}

/// The paper circle for a KUKA LBR arm: the same circle with 0.75 probe turns (one turn is
/// more than its joints can absorb).
fn plan_kuka_circle(model: &RobotModel, spec: GridSpec) -> Plan {
    let path = Path::paper_circle_with(10.0, spec.dt_s, [0.6, 0.0, 0.1], 0.75).unwrap();
    let cfg = PlanConfig {
        grid: spec,
        ..PlanConfig::default()
    };
    plan(model, &path, &cfg, &mut NoProgress).unwrap().0
}

#[test]
fn the_iiwa_plans_the_circle_verifies_and_the_verifier_rejects_corruption() {
    let model = RobotModel::iiwa14();
    let good = plan_kuka_circle(
        &model,
        GridSpec {
            dt_s: 0.02,
            ..paper_spec(360)
        },
    );
    assert!(good.d >= 1 && good.d < 20, "d = {}", good.d);
    assert_eq!(good.parameter().name, "psi");
    let r = verify(&good).unwrap();
    assert_eq!(r.nodes_checked, good.nodes.len());
    // Every node's joints and parameter: psi of the configuration is its grid value, its
    // label is its branch.
    let ik = ArmIk::new(&model).unwrap();
    for nd in &good.nodes {
        let psi = ik.param_of(&nd.q);
        let grid = good.param_values_rad[nd.j as usize];
        assert!(ik.parameter().diff(psi, grid).abs() < 1e-9);
        assert_eq!(ik.branch_of(&nd.q).id(), nd.branch);
    }
    // The whole circle in one turn of the probe cannot be planned, and the error names the
    // point where the arm runs out of joint range.
    let path = Path::paper_circle(10.0, 0.02).unwrap();
    let cfg = PlanConfig {
        grid: GridSpec {
            dt_s: 0.02,
            ..paper_spec(360)
        },
        ..PlanConfig::default()
    };
    match plan(&model, &path, &cfg, &mut NoProgress) {
        Err(e @ PlanError::NoPlan { .. }) => {
            let text = e.to_string();
            assert!(text.contains("sampling point"), "{text}");
        }
        other => panic!("expected no plan, got {:?}", other.map(|p| p.0.d)),
    }

    let mid = good.nodes.iter().position(|n| n.i == 250).unwrap();
    // A node moved off the pose.
    let mut bad = good.clone();
    bad.nodes[mid].q[1] += 1e-3;
    let e = verify(&bad).unwrap_err();
    assert!(e.what.contains("FK"), "{e}");
    // A node labelled with another psi sample than its configuration has.
    let mut bad = good.clone();
    let m = good.param_values_rad.len() as u32;
    bad.nodes[mid].j = (bad.nodes[mid].j + 1) % m;
    let e = verify(&bad).unwrap_err();
    assert!(e.what.contains("psi"), "{e}");
    assert_eq!(e.node, mid);
    // The file round-trips (standard DH robot in the header) and still verifies.
    let bytes = good.to_bytes();
    let back = Plan::from_bytes(&bytes).unwrap();
    assert_eq!(back, good);
    verify(&back).unwrap();
}

#[test]
fn the_share_of_the_parameter_velocity_an_edge_can_use_is_reported() {
    use flexpath_core::plan::param_velocity_use;
    // The Panda at the CLI's default 360 samples of q7 and 10 ms: one sample per step.
    let panda = RobotModel::panda();
    let spec = GridSpec {
        param_samples: 360,
        ..GridSpec::default()
    };
    let u = param_velocity_use(&panda, &spec).unwrap().unwrap();
    let l = panda.limits();
    let spacing = (l.q_max_rad[6] - l.q_min_rad[6]) / 359.0;
    let step = EnforcedLimits::new(&panda, &spec).qd_max_rad_s[6] * spec.dt_s;
    assert_eq!(u.joint, 6);
    assert!((u.spacing_rad - spacing).abs() < 1e-12 && (u.step_rad - step).abs() < 1e-15);
    assert_eq!(u.window, (step / spacing).floor() as usize);
    assert!((u.share - u.window as f64 * spacing / step).abs() < 1e-12);
    // The suggestion lies within half and twice the samples and keeps its promise.
    assert!((180..=720).contains(&u.suggested_samples) && u.suggested_share > 0.99);
    let again = GridSpec {
        param_samples: u.suggested_samples,
        ..spec.clone()
    };
    let v = param_velocity_use(&panda, &again).unwrap().unwrap();
    assert!((v.share - u.suggested_share).abs() < 1e-12 && v.share <= 1.0);
    // The Gen3's q3 (1.3963 rad/s: 0.014 rad per step) at 360 samples of 2 pi (0.0175 rad
    // apart) cannot move at all.
    let g = param_velocity_use(&RobotModel::gen3(), &spec)
        .unwrap()
        .unwrap();
    assert_eq!((g.joint, g.window), (2, 0));
    assert_eq!(g.share, 0.0);
    // The arm angle psi has no single joint velocity.
    assert!(param_velocity_use(&RobotModel::iiwa14(), &spec)
        .unwrap()
        .is_none());
}

#[test]
fn a_streamed_plan_file_holds_the_same_nodes_and_refuses_what_from_bytes_refuses() {
    use flexpath_core::plan::{PlanSource, StreamedPlan};
    let p = plan_circle(
        GridSpec {
            dt_s: 0.02,
            ..paper_spec(360)
        },
        PolicyRule::MinMotion,
    );
    let bytes = p.to_bytes();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("p.fxp");
    let open = |b: &[u8]| {
        std::fs::write(&file, b).unwrap();
        StreamedPlan::open(&file)
    };
    let s = open(&bytes).unwrap();
    assert_eq!(PlanSource::head(&s), &p.head);
    // The verifier reading the file a block at a time finds what it finds in memory; a file
    // changed after its checking pass is refused by name.
    let mut blocks = flexpath_core::plan::PlanBlocks::open(&file).unwrap();
    assert_eq!(
        flexpath_core::verify::verify_blocks(&mut blocks, &mut flexpath_core::plan::NoProgress)
            .unwrap(),
        Some(verify(&p).unwrap())
    );
    let mut blocks = flexpath_core::plan::PlanBlocks::open(&file).unwrap();
    let mut changed = bytes.clone();
    let at = bytes.len() - 100;
    changed[at] = changed[at].wrapping_add(1);
    std::fs::write(&file, &changed).unwrap();
    let e = flexpath_core::verify::verify_blocks(&mut blocks, &mut flexpath_core::plan::NoProgress)
        .unwrap_err();
    assert!(e.what.contains("changed after it was checked"), "{e}");
    std::fs::write(&file, &bytes).unwrap();
    // Every node and successor, as the plan in memory, the window moved along (five blocks
    // of 65 536 nodes; it holds the layers of 4 s of the path ahead of the node held).
    assert!(p.nodes.len() > 4 * 65_536, "{} nodes", p.nodes.len());
    for x in 0..p.nodes.len() as u32 {
        if s.node(x).is_none() {
            s.prepare(x);
        }
        assert_eq!(s.node(x), Some(p.nodes[x as usize]));
        for k in -p.o() - 1..=p.o() + 1 {
            assert_eq!(s.successor(x, k), p.successor(x, k), "node {x}, k {k}");
        }
    }
    assert_eq!(s.node(p.nodes.len() as u32), None);
    assert_eq!(s.joint_speeds(3), p.joint_speeds(3));
    drop(s);
    // The zero-offset policy read through a small window (it moves the window along) is the
    // one in memory.
    let small = flexpath_core::plan::StreamOptions {
        read_ahead_s: 0.5,
        ..Default::default()
    };
    let s = StreamedPlan::open_with(&file, small).unwrap();
    let chain = flexpath_core::plan::zero_offset_chain(&s);
    assert_eq!(chain.len(), p.path.len());
    assert_eq!(chain, flexpath_core::plan::zero_offset_chain(&p));
    assert!(s.blocks_read() as usize > s.window_blocks());
    // Again with the window left at the plan's end: the walk brings it back to the start.
    s.prepare(p.nodes.len() as u32 - 1);
    assert_eq!(flexpath_core::plan::zero_offset_chain(&s), chain);
    drop(s);
    // Corrupt files: refused, with or without a recomputed file checksum, never a panic.
    let with_crc = |mut b: Vec<u8>| {
        let n = b.len() - 4;
        let crc = crc32fast::hash(&b[..n]);
        b[n..].copy_from_slice(&crc.to_le_bytes());
        b
    };
    let h_len = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]) as usize;
    let body = 16 + h_len;
    for at in (body..bytes.len() - 4).step_by((bytes.len() - body) / 31 + 1) {
        let mut b = bytes.clone();
        b[at] = b[at].wrapping_add(1);
        assert!(open(&b).is_err(), "byte {at}");
        assert!(
            open(&with_crc(b)).is_err(),
            "byte {at}, checksum recomputed"
        );
    }
    for cut in [0, 7, 20, body, bytes.len() / 2, bytes.len() - 1] {
        assert!(open(&bytes[..cut]).is_err(), "cut at {cut}");
    }
    assert!(matches!(
        open(b"not a plan at all"),
        Err(PlanFileError::NotAPlan)
    ));
    // Version 1 files are read whole (`Plan::from_bytes`), not streamed.
    assert!(matches!(
        open(&write_v1(&p, &bytes[16..body])),
        Err(PlanFileError::Version { found: 1 })
    ));
}
