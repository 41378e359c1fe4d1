//! The locked-joint solver ([`LockedIk`]) against the two hand-derived closed forms: the
//! Franka solver with q7 locked (the same parameter: the same solution sets), the SRS solver
//! on the KUKA arms with q3 locked (a different parameter: every solution of one is a
//! solution of the other at its own parameter value), and round trips on random in-limit
//! configurations.

use flexpath_core::ik::{FrankaIk, IkSolutions, LockedFamily, LockedIk, RedundantIk, SrsIk};
use flexpath_core::kinematics::{fk, fk_tool};
use flexpath_core::pose::pose_error;
use flexpath_core::{Error, Joints, Pose, RobotModel};

use crate::common::{max_abs_diff, random_q, rng, sweep_size};

fn worst_pose_error(model: &RobotModel, target: &Pose, sols: &IkSolutions) -> f64 {
    sols.iter()
        .map(|s| {
            let (dp, dr) = pose_error(&fk(model, &s.q), target);
            dp.max(dr)
        })
        .fold(0.0, f64::max)
}

fn contains(sols: &IkSolutions, q: &Joints, tol: f64) -> bool {
    sols.iter().any(|s| max_abs_diff(&s.q, q) < tol)
}

/// With q7 locked, the Panda and the FR3 are the reversed family, and the locked solver gives
/// the Franka solver's solutions, one for one.
#[test]
fn locked_q7_gives_the_franka_solutions() {
    for model in [RobotModel::panda(), RobotModel::fr3()] {
        let franka = FrankaIk::new(&model).unwrap();
        let locked = LockedIk::new(&model, 6).unwrap();
        assert_eq!(locked.family(), LockedFamily::Reversed);
        assert_eq!(locked.parameter(), franka.parameter());
        let mut r = rng(71);
        let (mut worst_q, mut worst_pose, mut franka_pose, mut total) = (0.0f64, 0.0f64, 0.0f64, 0);
        for _ in 0..2000 {
            let q = random_q(&model, &mut r);
            let target = fk(&model, &q);
            let a = RedundantIk::solve(&franka, &target, q[6]).unwrap();
            let b = locked.solve(&target, q[6]).unwrap();
            assert_eq!(a.len(), b.len(), "{q:?}: franka {a:#?} locked {b:#?}");
            for s in &a {
                let best = b
                    .iter()
                    .map(|t| max_abs_diff(&s.q, &t.q))
                    .fold(f64::INFINITY, f64::min);
                worst_q = worst_q.max(best);
            }
            worst_pose = worst_pose.max(worst_pose_error(&model, &target, &b));
            franka_pose = franka_pose.max(worst_pose_error(&model, &target, &a));
            assert!(contains(&b, &q, 1e-9), "{q:?} not recovered: {b:#?}");
            total += b.len();
        }
        eprintln!(
            "{}: {total} solutions; locked vs Franka at most {worst_q:.2e} rad; pose error at \
             most {worst_pose:.2e} (the Franka solver's {franka_pose:.2e})",
            model.name()
        );
        assert!(worst_q < 1e-9, "{worst_q}");
        assert!(worst_pose < 1e-12, "{worst_pose}");
    }
}

/// With q3 locked the KUKA arms are the forward family; the SRS solver (psi) and the locked
/// solver (q3) find each other's solutions.
#[test]
fn locked_q3_and_the_srs_solver_agree_on_the_kuka_arms() {
    for model in [RobotModel::iiwa14(), RobotModel::med7()] {
        let srs = SrsIk::new(&model).unwrap();
        let locked = LockedIk::new(&model, 2).unwrap();
        assert_eq!(locked.family(), LockedFamily::Forward);
        assert_eq!(locked.parameter().name, "q3");
        let mut r = rng(72);
        let (mut worst_pose, mut checked) = (0.0f64, 0);
        for _ in 0..1000 {
            let q = random_q(&model, &mut r);
            let target = fk(&model, &q);
            let by_q3 = locked.solve(&target, q[2]).unwrap();
            assert!(
                contains(&by_q3, &q, 1e-9),
                "{q:?} not recovered: {by_q3:#?}"
            );
            worst_pose = worst_pose.max(worst_pose_error(&model, &target, &by_q3));
            // Every q3 solution is an SRS solution at its own psi ...
            for s in &by_q3 {
                let by_psi = RedundantIk::solve(&srs, &target, srs.param_of(&s.q)).unwrap();
                assert!(contains(&by_psi, &s.q, 1e-8), "{:?}: {by_psi:#?}", s.q);
                checked += 1;
            }
            // ... and every SRS solution a q3 solution at its own q3.
            let by_psi = RedundantIk::solve(&srs, &target, srs.param_of(&q)).unwrap();
            for s in &by_psi {
                let back = locked.solve(&target, s.q[2]).unwrap();
                assert!(contains(&back, &s.q, 1e-8), "{:?}: {back:#?}", s.q);
                checked += 1;
            }
        }
        eprintln!(
            "{}: {checked} cross-checked solutions; pose error at most {worst_pose:.2e}",
            model.name()
        );
        assert!(worst_pose < 1e-12, "{worst_pose}");
    }
}

/// Every configuration is recovered at its own parameter value, on its own branch, and the
/// labels of a solution are those [`RedundantIk::branch_of`] gives it.
#[test]
fn locked_solver_recovers_every_configuration_on_its_branch() {
    let cases = [
        (RobotModel::panda(), 6),
        (RobotModel::fr3(), 6),
        (RobotModel::iiwa14(), 2),
        (RobotModel::iiwa7(), 0),
        (RobotModel::iiwa14(), 4),
        (RobotModel::med14(), 6),
        (RobotModel::gen3(), 2),
        (RobotModel::gen3(), 0),
    ];
    for (model, lock) in cases {
        let ik = LockedIk::new(&model, lock).unwrap();
        let mut r = rng(73 + lock as u64);
        let n = sweep_size() / 10;
        let mut worst = 0.0f64;
        for _ in 0..n {
            let q = random_q(&model, &mut r);
            let target = fk_tool(&model, &q);
            let sols = ik.solve(&target, ik.param_of(&q)).unwrap();
            let own = sols
                .iter()
                .find(|s| s.branch == ik.branch_of(&q))
                .unwrap_or_else(|| panic!("{}: {q:?} branch {}", model.name(), ik.branch_of(&q)));
            // Near a double root the joints move like 1 / factor per unit of pose error.
            let f = own.factors;
            let tol = (1e-10 / (f.elbow * f.wrist * f.shoulder)).clamp(1e-9, 1e-4);
            worst = worst.max(max_abs_diff(&own.q, &q));
            assert!(
                own.distance_to(&q) < tol,
                "{}: {q:?}: {sols:#?}",
                model.name()
            );
            let mut labels: Vec<u8> = sols.iter().map(|s| s.branch.id()).collect();
            labels.sort_unstable();
            labels.dedup();
            assert_eq!(
                labels.len(),
                sols.len(),
                "one solution per branch: {sols:#?}"
            );
            for s in &sols {
                // Away from a double root the label is the configuration's own.
                if s.factors.min() > 1e-6 {
                    assert_eq!(ik.branch_of(&s.q), s.branch, "{s:#?}");
                    let f = ik.factors_of(&s.q);
                    assert!((f.elbow - s.factors.elbow).abs() < 1e-9, "{f:?} {s:#?}");
                    assert!((f.wrist - s.factors.wrist).abs() < 1e-9, "{f:?} {s:#?}");
                    assert!(
                        (f.shoulder - s.factors.shoulder).abs() < 1e-9,
                        "{f:?} {s:#?}"
                    );
                }
            }
        }
        eprintln!(
            "{} with q{} locked: {n} configurations recovered to {worst:.2e} rad",
            model.name(),
            lock + 1
        );
    }
}

/// Where a spherical group's outer axes line up, only the sum of their angles is defined: the
/// Panda's shoulder (joints 1-3, q7 locked) at q2 = 0, the Gen3's wrist (joints 5-7, q3
/// locked) at q6 = 0. The solver takes the group's first angle from the reference it is
/// given (q1_ref for the shoulder, 0 for the wrist), flags the solution, and every solution
/// still reproduces the pose.
#[test]
fn locked_solver_handles_a_spherical_group_whose_outer_axes_line_up() {
    for (model, lock, middle, first) in [
        (RobotModel::panda(), 6, 1, 0),
        (RobotModel::gen3(), 2, 5, 4),
    ] {
        let ik = LockedIk::new(&model, lock).unwrap();
        let mut r = rng(11);
        for _ in 0..300 {
            let mut q = random_q(&model, &mut r);
            q[middle] = 0.0;
            if lock == 2 {
                q[first] = 0.0;
            }
            let target = fk_tool(&model, &q);
            let sols = ik.solve_unchecked(&target, q[lock], q[0]);
            for s in &sols {
                let (dp, dr) = pose_error(&fk_tool(&model, &s.q), &target);
                assert!(dp.max(dr) < 1e-12, "{}: {q:?}: {s:#?}", model.name());
            }
            let own = sols
                .iter()
                .find(|s| max_abs_diff(&s.q, &q) < 1e-9)
                .unwrap_or_else(|| panic!("{}: {q:?} not recovered: {sols:#?}", model.name()));
            assert!(own.flags.shoulder_singular, "{}: {own:#?}", model.name());
        }
    }
}

#[test]
fn locked_solver_says_what_does_not_fit() {
    // Franka with q3 locked: joints 1, 2 meet, but 5, 6, 7 do not (a7 = 0.088 m).
    let e = LockedIk::new(&RobotModel::panda(), 2).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, Error::UnsupportedGeometry { .. }), "{msg}");
    assert!(
        msg.contains("q3 locked") && msg.contains("axes 6 and 7"),
        "{msg}"
    );
    let ik = LockedIk::new(&RobotModel::panda(), 6).unwrap();
    let target = fk(&RobotModel::panda(), &[0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.7]);
    assert!(matches!(
        ik.solve(&target, 3.5),
        Err(Error::ParameterOutOfRange { name: "q7", .. })
    ));
    assert!(matches!(
        ik.solve(&target, f64::NAN),
        Err(Error::NonFinite { .. })
    ));
    // Out of reach: no solution, no error.
    let far = Pose::translation(2.0, 0.0, 0.5) * target.rotation;
    assert!(ik.solve(&far, 0.5).unwrap().is_empty());
}

/// The planner with the locked-joint solver (the robot file's `[ik] locked_joint = 7`) plans
/// the paper circle for the Panda as it does with the Franka solver: without the singularity
/// filter the same nodes and the same step bound, and the plan verifies; with it (0.05, the
/// default) the same step bound, the nodes kept differing a little because the two solvers'
/// factors are different measures of the same three singularities.
#[test]
fn planning_with_q7_locked_gives_the_franka_plan() {
    use flexpath_core::path::Path;
    use flexpath_core::plan::{plan, GridSpec, NoProgress, PlanConfig};
    use flexpath_core::robot::IkSpec;
    use flexpath_core::verify::verify;
    let franka = RobotModel::panda();
    let mut spec = franka.spec().clone();
    spec.ik = Some(IkSpec {
        locked_joint: 7,
        numeric: false,
    });
    let locked = RobotModel::new(spec).unwrap();
    let path = Path::paper_circle(10.0, GridSpec::default().dt_s).unwrap();
    for threshold in [0.0, 0.05] {
        let cfg = PlanConfig {
            grid: GridSpec {
                singularity_threshold: threshold,
                ..GridSpec::default()
            },
            ..PlanConfig::default()
        };
        let (a, sa) = plan(&franka, &path, &cfg, &mut NoProgress).unwrap();
        let (b, sb) = plan(&locked, &path, &cfg, &mut NoProgress).unwrap();
        eprintln!(
            "paper circle, 360 q7 samples, singularity threshold {threshold}: Franka solver \
             d = {}, {} nodes built, {} live; locked q7 d = {}, {} built, {} live",
            a.d, sa.nodes_built, sa.nodes_live, b.d, sb.nodes_built, sb.nodes_live
        );
        assert_eq!((a.d, a.d_max), (b.d, b.d_max));
        if threshold == 0.0 {
            assert_eq!(sa.nodes_built, sb.nodes_built);
            assert_eq!(sa.nodes_live, sb.nodes_live);
        } else {
            let rel = (sa.nodes_built as f64 - sb.nodes_built as f64).abs() / sa.nodes_built as f64;
            assert!(rel < 0.01, "{rel}");
        }
        verify(&b).unwrap();
    }
}

/// The xArm7 built in: its FK against the URDF's chain written out here (each joint
/// `Trans(xyz) RotX(roll) RotZ(q)`, the numbers of `xarm7.urdf` in example-robot-data 6.0.0,
/// with `pi / 2` for the file's 1.5708), and its IK (q7 locked) recovering random
/// configurations.
#[test]
fn the_xarm7_matches_its_urdf_and_its_ik_recovers_configurations() {
    use nalgebra::{Matrix4, Vector3};
    let h = std::f64::consts::FRAC_PI_2;
    // (xyz, roll) of joint1..joint7's <origin>; every rpy's pitch and yaw are 0.
    let origins: [([f64; 3], f64); 7] = [
        ([0.0, 0.0, 0.267], 0.0),
        ([0.0, 0.0, 0.0], -h),
        ([0.0, -0.293, 0.0], h),
        ([0.0525, 0.0, 0.0], h),
        ([0.0775, -0.3425, 0.0], h),
        ([0.0, 0.0, 0.0], h),
        ([0.076, 0.097, 0.0], -h),
    ];
    let urdf_fk = |q: &Joints, roll_scale: f64| -> Matrix4<f64> {
        let mut t = Matrix4::identity();
        for (i, (xyz, roll)) in origins.iter().enumerate() {
            let r = roll * roll_scale;
            let (sr, cr) = r.sin_cos();
            let (sq, cq) = q[i].sin_cos();
            #[rustfmt::skip]
            let origin = Matrix4::new(
                1.0, 0.0, 0.0, xyz[0],
                0.0, cr, -sr, xyz[1],
                0.0, sr, cr, xyz[2],
                0.0, 0.0, 0.0, 1.0,
            );
            #[rustfmt::skip]
            let joint = Matrix4::new(
                cq, -sq, 0.0, 0.0,
                sq, cq, 0.0, 0.0,
                0.0, 0.0, 1.0, 0.0,
                0.0, 0.0, 0.0, 1.0,
            );
            t = t * origin * joint;
        }
        t
    };
    let model = RobotModel::xarm7();
    let ik = LockedIk::new(&model, 6).unwrap();
    assert_eq!(ik.family(), LockedFamily::Reversed);
    let mut r = rng(74);
    let (mut worst_fk, mut worst_rounded, mut worst_q) = (0.0f64, 0.0f64, 0.0f64);
    for _ in 0..2000 {
        let q = random_q(&model, &mut r);
        let p = fk(&model, &q);
        let want = urdf_fk(&q, 1.0);
        let got = p.to_homogeneous();
        worst_fk = worst_fk.max((got - want).abs().max());
        // The file as written (1.5708 for pi / 2): what a URDF import keeps.
        #[allow(clippy::approx_constant)]
        let as_written = 1.5708;
        let rounded = urdf_fk(&q, as_written / h);
        let d =
            Vector3::new(rounded[(0, 3)], rounded[(1, 3)], rounded[(2, 3)]) - p.translation.vector;
        worst_rounded = worst_rounded.max(d.norm());
        let sols = ik.solve(&p, q[6]).unwrap();
        let own = sols.iter().find(|s| s.branch == ik.branch_of(&q)).unwrap();
        let f = own.factors;
        let tol = (1e-10 / (f.elbow * f.wrist * f.shoulder)).clamp(1e-9, 1e-4);
        assert!(own.distance_to(&q) < tol, "{q:?}: {sols:#?}");
        worst_q = worst_q.max(own.distance_to(&q));
        assert!(worst_pose_error(&model, &p, &sols) < 1e-12);
    }
    eprintln!(
        "xarm7: FK vs the URDF chain {worst_fk:.2e}; the file's rounded 1.5708 moves the flange \
         up to {worst_rounded:.2e} m; IK recovered to {worst_q:.2e} rad"
    );
    assert!(worst_fk < 1e-14, "{worst_fk}");
    // Joints 1, 3, 5, 7 over +-2 pi would need two representatives per angle: refused.
    let mut spec = model.spec().clone();
    spec.limits.q_min_rad[0] = -2.0 * std::f64::consts::TAU / 2.0 - 3.0;
    let wide = RobotModel::new(spec).unwrap();
    let e = LockedIk::new(&wide, 6).unwrap_err().to_string();
    assert!(e.contains("joint 1's range") && e.contains("2 pi"), "{e}");
}
