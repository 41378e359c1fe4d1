//! Benchmarks of FK, FK + Jacobian and the all-branch IK on random reachable poses.
#![allow(clippy::unwrap_used, missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use flexpath_core::ik::{FrankaIk, LockedIk, NumericIk, RedundantIk, SrsIk};
use flexpath_core::kinematics::{fk, fk_batch_row_major, jacobian};
use flexpath_core::robot::chain;
use flexpath_core::{Joints, RobotModel};
use rand::{rngs::StdRng, Rng, SeedableRng};
use std::hint::black_box;

fn random_configurations(model: &RobotModel, n: usize) -> Vec<Joints> {
    let mut rng = StdRng::seed_from_u64(42);
    (0..n)
        .map(|_| {
            model
                .limits()
                .from_unit(&std::array::from_fn(|_| rng.random()))
        })
        .collect()
}

fn kinematics(c: &mut Criterion) {
    let m = RobotModel::panda();
    let ik = FrankaIk::new(&m).unwrap();
    let qs = random_configurations(&m, 1024);
    let poses: Vec<_> = qs.iter().map(|q| (fk(&m, q), q[6])).collect();

    let mut i = 0usize;
    c.bench_function("fk", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            black_box(fk(&m, black_box(&qs[i])))
        })
    });
    // What the Python package's Robot.fk_batch runs after converting its input: 100 000
    // configurations into row-major poses.
    let batch: Vec<f64> = random_configurations(&m, 100_000)
        .into_iter()
        .flatten()
        .collect();
    c.bench_function("fk_batch_row_major 100k", |b| {
        b.iter(|| black_box(fk_batch_row_major(&m, black_box(&batch))))
    });
    c.bench_function("fk+jacobian", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            black_box(jacobian(&m, black_box(&qs[i])))
        })
    });
    c.bench_function("ik all branches", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            let (pose, q7) = &poses[i];
            black_box(ik.solve(black_box(pose), *q7))
        })
    });
}

/// The SRS (psi) IK of the KUKA LBR iiwa 14, all 8 branches, on the FK of random
/// configurations at their own psi; and psi of a configuration.
fn srs(c: &mut Criterion) {
    let m = RobotModel::iiwa14();
    let ik = SrsIk::new(&m).unwrap();
    let qs = random_configurations(&m, 1024);
    let poses: Vec<_> = qs.iter().map(|q| (fk(&m, q), ik.param_of(q))).collect();
    let mut i = 0usize;
    c.bench_function("srs ik all branches (iiwa14)", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            let (pose, psi) = &poses[i];
            black_box(ik.solve_near(black_box(pose), *psi, 0.0))
        })
    });
    c.bench_function("srs psi of a configuration", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            black_box(ik.param_of(black_box(&qs[i])))
        })
    });
}

/// The locked-joint IK (`LockedIk`, subproblems): the Panda with q7 locked (the same cases as
/// `ik all branches`), the iiwa 14 and the Gen3 with q3 locked and the xArm7 with q7 locked,
/// on the FK (of the tool frame) of random configurations at their own value of the locked
/// joint.
fn locked(c: &mut Criterion) {
    // The xArm7 as its URDF writes it (xarm7.urdf of example-robot-data 6.0.0: origins
    // `xyz`, `rpy` with 1.5708 for every right angle, axes z), fitted into DH as `flexpath
    // robot --from-urdf` does: the shoulder axes then miss one point by 1.1 um, so the solver
    // is the snapped copy's closed form, each solution refined by Newton's method.
    let r: f64 = "1.5708".parse().unwrap();
    let origins: [([f64; 3], f64); 7] = [
        ([0.0, 0.0, 0.267], 0.0),
        ([0.0; 3], -r),
        ([0.0, -0.293, 0.0], r),
        ([0.0525, 0.0, 0.0], r),
        ([0.0775, -0.3425, 0.0], r),
        ([0.0; 3], r),
        ([0.076, 0.097, 0.0], -r),
    ];
    let chain = chain::SerialChain {
        joints: origins
            .iter()
            .enumerate()
            .map(|(i, (xyz, roll))| chain::ChainJoint {
                name: format!("joint{}", i + 1),
                parent_from_joint: chain::pose_from_xyz_rpy(*xyz, [*roll, 0.0, 0.0]),
                axis: [0.0, 0.0, 1.0],
            })
            .collect(),
        link7_from_tip: flexpath_core::Pose::identity(),
    };
    let rounded = RobotModel::new(
        chain::fit_dh(&chain)
            .unwrap()
            .to_spec("xarm7-urdf", *RobotModel::xarm7().limits()),
    )
    .unwrap();
    for (m, lock, name) in [
        (RobotModel::panda(), 6, "locked ik all branches (panda, q7)"),
        (
            RobotModel::iiwa14(),
            2,
            "locked ik all branches (iiwa14, q3)",
        ),
        (RobotModel::xarm7(), 6, "locked ik all branches (xarm7, q7)"),
        (RobotModel::gen3(), 2, "locked ik all branches (gen3, q3)"),
        (
            rounded,
            6,
            "locked ik all branches (xarm7 with 1.5708, q7, refined)",
        ),
    ] {
        let ik = LockedIk::new(&m, lock)
            .or_else(|_| LockedIk::new_near(&m, lock))
            .unwrap();
        assert_eq!(ik.is_snapped(), name.contains("refined"), "{name}");
        let qs = random_configurations(&m, 1024);
        let poses: Vec<_> = qs
            .iter()
            .map(|q| (flexpath_core::kinematics::fk_tool(&m, q), q[lock]))
            .collect();
        let mut i = 0usize;
        c.bench_function(name, |b| {
            b.iter(|| {
                i = (i + 1) & 1023;
                let (pose, theta) = &poses[i];
                black_box(ik.solve(black_box(pose), *theta))
            })
        });
    }
}

/// The numeric locked-joint IK (`NumericIk`, damped Newton from 48 fixed seeds), on the FK of
/// random configurations at their own q7: the Sawyer of the tests (no closed form for any
/// locked joint) and the Panda (for comparison with the closed forms above); and one Newton
/// track step from a configuration 1 ms of joint travel away (what the executor does per
/// cycle on such an arm).
fn numeric(c: &mut Criterion) {
    let sawyer = RobotModel::from_toml_str(include_str!("../tests/data/sawyer-dh.toml")).unwrap();
    for (m, name) in [
        (sawyer, "numeric ik all branches (sawyer, q7, 48 seeds)"),
        (
            RobotModel::panda(),
            "numeric ik all branches (panda, q7, 48 seeds)",
        ),
    ] {
        let ik = NumericIk::new(&m, 6).unwrap();
        let qs = random_configurations(&m, 1024);
        let poses: Vec<_> = qs
            .iter()
            .map(|q| (flexpath_core::kinematics::fk_tool(&m, q), q[6]))
            .collect();
        let mut i = 0usize;
        c.bench_function(name, |b| {
            b.iter(|| {
                i = (i + 1) & 1023;
                let (pose, theta) = &poses[i];
                black_box(ik.solve(black_box(pose), *theta))
            })
        });
        if name.contains("sawyer") {
            let near: Vec<_> = qs.iter().map(|q| q.map(|x| x + 1e-3)).collect();
            c.bench_function("numeric ik track (sawyer, from 1 mrad away)", |b| {
                b.iter(|| {
                    i = (i + 1) & 1023;
                    let (pose, theta) = &poses[i];
                    black_box(ik.track(black_box(pose), *theta, &near[i]))
                })
            });
        }
    }
}

/// The floor of FK with the platform's libm: seven `sin_cos` calls; and eight `atan2`.
fn trig(c: &mut Criterion) {
    let qs: Vec<[f64; 7]> = (0..1024)
        .map(|k| std::array::from_fn(|j| f64::from(k * 7 + j as i32) * 0.001 - 2.0))
        .collect();
    let mut i = 0usize;
    c.bench_function("7 sin_cos", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            let mut s = 0.0;
            for x in black_box(&qs[i]) {
                let (a, b) = x.sin_cos();
                s += a * b;
            }
            black_box(s)
        })
    });
    // What FK uses since session 6: the seven pairs at once.
    c.bench_function("sin_cos_7 (flexpath_core::trig)", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            black_box(flexpath_core::trig::sin_cos_7(black_box(&qs[i])))
        })
    });
    // What the locked-joint IK takes its angles with: eight (sin, cos) pairs of random angles,
    // by libm one at a time and by `atan2_8` at once.
    let pairs: Vec<([f64; 8], [f64; 8])> = (0..1024)
        .map(|k| {
            let a: [f64; 8] =
                std::array::from_fn(|j| (f64::from(k * 8 + j as i32) * 0.618_034).sin() * 3.1);
            (a.map(f64::sin), a.map(f64::cos))
        })
        .collect();
    c.bench_function("8 atan2", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            let (y, x) = black_box(&pairs[i]);
            black_box(std::array::from_fn::<f64, 8, _>(|k| y[k].atan2(x[k])))
        })
    });
    c.bench_function("atan2_8 (flexpath_core::trig)", |b| {
        b.iter(|| {
            i = (i + 1) & 1023;
            let (y, x) = black_box(&pairs[i]);
            black_box(flexpath_core::trig::atan2_8(y, x))
        })
    });
}

criterion_group!(benches, kinematics, srs, locked, numeric, trig);
criterion_main!(benches);
