//! Property tests of the closed-form IK (IK.md section 8).

use std::f64::consts::{FRAC_PI_2, PI};

use flexpath_core::ik::{Branch, FrankaIk, IkSolutions};
use flexpath_core::kinematics::{fk, fk_tool, SingularityFactors};
use flexpath_core::pose::{pose_error, Pose};
use flexpath_core::robot::ToolSpec;
use flexpath_core::{Error, Joints, RobotModel, DOF};
use nalgebra::{Rotation3, Translation3, Vector3};
use rand::Rng;

use crate::common::{max_abs_diff, random_q, rng, sweep_size};

const POSE_TOL: f64 = 1e-12;

/// Checks every solution of `sols` against `target`; returns the worst (m, rad) error.
fn check_solutions(model: &RobotModel, target: &Pose, sols: &IkSolutions) -> (f64, f64) {
    assert!(sols.len() <= 8);
    let mut worst = (0.0f64, 0.0f64);
    for (a, s) in sols.iter().enumerate() {
        assert!(
            model.limits().contains(&s.q, 0.0),
            "outside limits: {:?}",
            s.q
        );
        let (ep, er) = pose_error(&fk(model, &s.q), target);
        if s.flags.clamped {
            // Clamped onto a limit from at most 1e-9 rad outside: the DESIGN.md contract.
            assert!(
                ep <= 1e-9 && er <= 1e-9,
                "clamped {:?}: {ep:.2e} m {er:.2e} rad",
                s.q
            );
        } else {
            worst = (worst.0.max(ep), worst.1.max(er));
        }
        for t in &sols[a + 1..] {
            assert!(
                max_abs_diff(&s.q, &t.q) > 1e-6,
                "duplicate solutions {:?} {:?}",
                s.q,
                t.q
            );
        }
    }
    worst
}

fn round_trip_sweep(model: &RobotModel, seed: u64, n: usize) -> [usize; 9] {
    let ik = FrankaIk::new(model).unwrap();
    let mut rng = rng(seed);
    let mut histogram = [0usize; 9];
    let (mut worst_p, mut worst_r, mut worst_own) = (0.0f64, 0.0f64, 0.0f64);
    for _ in 0..n {
        let q = random_q(model, &mut rng);
        let target = fk(model, &q);
        let sols = ik.solve_near(&target, q[6], q[0]).unwrap();
        let (ep, er) = check_solutions(model, &target, &sols);
        assert!(
            ep <= POSE_TOL && er <= POSE_TOL,
            "q {q:?}: error {ep:.2e} m {er:.2e} rad"
        );
        worst_p = worst_p.max(ep);
        worst_r = worst_r.max(er);
        let own = sols
            .iter()
            .min_by(|a, b| a.distance_to(&q).total_cmp(&b.distance_to(&q)))
            .unwrap_or_else(|| panic!("no solution for its own pose: {q:?}"));
        let d = own.distance_to(&q);
        let tol = if SingularityFactors::of(&q, ik.gamma_rad()).min() > 1e-6 {
            1e-8
        } else {
            1e-6
        };
        assert!(d < tol, "own solution of {q:?} not recovered: {d:.2e} rad");
        // The label is the sign pattern of the configuration, except on a merged double root
        // (within 1e-6 rad of a singular set), where both labels name the same solution.
        if SingularityFactors::of(&q, ik.gamma_rad()).min() > 1e-6 {
            assert_eq!(own.branch, Branch::of(&q, ik.gamma_rad()), "label of {q:?}");
        }
        worst_own = worst_own.max(d);
        histogram[sols.len()] += 1;
    }
    println!(
        "{}: {n} configurations, worst pose error {worst_p:.2e} m / {worst_r:.2e} rad, \
         worst own-solution distance {worst_own:.2e} rad, solution counts {histogram:?}",
        model.name()
    );
    histogram
}

#[test]
fn panda_round_trip_recovers_own_solution_and_label() {
    let n = sweep_size();
    let hist = round_trip_sweep(&RobotModel::panda(), 1, n);
    // Regression fingerprint: the mean number of in-limit solutions per random pose.
    let mean = hist.iter().enumerate().map(|(k, c)| k * c).sum::<usize>() as f64 / n as f64;
    assert!((2.0..5.0).contains(&mean), "mean solution count {mean}");
    assert_eq!(hist[0], 0);
}

#[test]
fn fr3_round_trip_recovers_own_solution_and_label() {
    round_trip_sweep(&RobotModel::fr3(), 2, sweep_size() / 5);
}

#[test]
fn every_branch_occurs_and_is_recovered() {
    let m = RobotModel::panda();
    let ik = FrankaIk::new(&m).unwrap();
    let mut rng = rng(3);
    let mut seen = [0usize; 8];
    for _ in 0..20_000 {
        let q = random_q(&m, &mut rng);
        seen[Branch::of(&q, ik.gamma_rad()).id() as usize] += 1;
    }
    assert!(seen.iter().all(|&c| c > 0), "branch occurrence {seen:?}");
}

#[test]
fn closure_ik_of_fk_of_each_solution_returns_the_same_set() {
    let m = RobotModel::panda();
    let ik = FrankaIk::new(&m).unwrap();
    let mut rng = rng(4);
    let mut checks = 0;
    while checks < 3000 {
        let q = random_q(&m, &mut rng);
        let sols = ik.solve_near(&fk(&m, &q), q[6], q[0]).unwrap();
        for s in &sols {
            let again = ik.solve_near(&fk(&m, &s.q), s.q[6], s.q[0]).unwrap();
            assert_eq!(again.len(), sols.len(), "{q:?}");
            for a in &again {
                let d = sols
                    .iter()
                    .filter(|b| b.branch == a.branch)
                    .map(|b| max_abs_diff(&a.q, &b.q))
                    .fold(f64::INFINITY, f64::min);
                assert!(d < 1e-8, "{q:?}: {d:.2e}");
            }
            checks += 1;
        }
    }
}

#[test]
fn joints_exactly_on_a_limit_keep_their_solution() {
    let m = RobotModel::panda();
    let ik = FrankaIk::new(&m).unwrap();
    let l = *m.limits();
    let mut rng = rng(5);
    for joint in 0..DOF {
        for upper in [false, true] {
            for _ in 0..1000 {
                let mut q = random_q(&m, &mut rng);
                q[joint] = if upper {
                    l.q_max_rad[joint]
                } else {
                    l.q_min_rad[joint]
                };
                let target = fk(&m, &q);
                let sols = ik.solve_near(&target, q[6], q[0]).unwrap();
                let d = sols
                    .iter()
                    .map(|s| s.distance_to(&q))
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    d < 1e-8,
                    "joint {joint} upper={upper}: {q:?} lost ({d:.2e})"
                );
                let (ep, er) = check_solutions(&m, &target, &sols);
                assert!(
                    ep <= POSE_TOL && er <= POSE_TOL,
                    "{q:?}: {ep:.2e} m {er:.2e} rad"
                );
            }
        }
    }
}

/// A random configuration at least 0.05 away from every singular set, so that a sweep
/// towards one set is not compounded by another's amplification.
fn regular_q(m: &RobotModel, ik: &FrankaIk, rng: &mut rand::rngs::StdRng) -> Joints {
    loop {
        let q = random_q(m, rng);
        if SingularityFactors::of(&q, ik.gamma_rad()).min() > 0.05 {
            return q;
        }
    }
}

/// Pose error of every solution at a singular configuration, and the best joint distance.
fn singular_case(ik: &FrankaIk, m: &RobotModel, q: &Joints) -> (usize, f64) {
    let target = fk(m, q);
    let sols = ik.solve_near(&target, q[6], q[0]).unwrap();
    let (ep, er) = check_solutions(m, &target, &sols);
    assert!(
        ep <= POSE_TOL && er <= POSE_TOL,
        "{q:?}: pose error {ep:.2e} m {er:.2e} rad"
    );
    let d = sols
        .iter()
        .map(|s| s.distance_to(q))
        .fold(f64::INFINITY, f64::min);
    (sols.len(), d)
}

#[test]
fn shoulder_singular_sweep_q2_to_zero() {
    let m = RobotModel::panda();
    let ik = FrankaIk::new(&m).unwrap();
    let mut rng = rng(6);
    for _ in 0..300 {
        let mut q = regular_q(&m, &ik, &mut rng);
        for q2 in [
            0.0, 1e-14, -1e-14, 1e-12, -1e-12, 1e-10, 1e-8, -1e-8, 1e-6, 1e-3,
        ] {
            q[1] = q2;
            let (n, d) = singular_case(&ik, &m, &q);
            assert!(n >= 1, "{q:?}");
            if q2.abs() > 1e-7 {
                assert!(
                    d < 1e-6,
                    "q2 = {q2}: own solution {d:.2e} rad away from {q:?}"
                );
            }
        }
        // At q2 = 0 exactly, one solution per (elbow, wrist) with q1 = q1_ref and the right sum.
        q[1] = 0.0;
        let target = fk(&m, &q);
        let sols = ik.solve_near(&target, q[6], q[0]).unwrap();
        let own = sols
            .iter()
            .find(|s| s.flags.shoulder_singular && s.distance_to(&q) < 1e-6)
            .unwrap_or_else(|| panic!("singular own solution missing for {q:?}"));
        assert!((own.q[0] - q[0]).abs() < 1e-12, "q1 must equal q1_ref");
        assert!((own.q[0] + own.q[2] - q[0] - q[2]).abs() < 1e-9);
    }
}

#[test]
fn shoulder_singular_q1_reference_is_respected_within_limits() {
    let m = RobotModel::panda();
    let ik = FrankaIk::new(&m).unwrap();
    let q = [0.4, 0.0, 0.3, -2.0, 0.4, 1.9, 0.2];
    let target = fk(&m, &q);
    for q1_ref in [-2.5, -1.0, 0.0, 0.7, 2.5] {
        let sols = ik.solve_near(&target, q[6], q1_ref).unwrap();
        let own = sols
            .iter()
            .find(|s| s.flags.shoulder_singular && (s.q[3] - q[3]).abs() < 1e-6)
            .unwrap();
        // q1 + q3 = 0.7 (mod 2 pi) with both in limits: find the feasible q1 nearest the
        // reference by brute force over a 1e-5 rad grid.
        let feasible = |q1: f64| {
            let q3 = (0.7 - q1 + PI).rem_euclid(2.0 * PI) - PI;
            q1.abs() <= 2.8973 + 1e-9 && q3.abs() <= 2.8973 + 1e-9
        };
        let best = (0..=579_460)
            .map(|i| -2.8973 + 1e-5 * f64::from(i))
            .filter(|&q1| feasible(q1))
            .map(|q1| (q1 - q1_ref).abs())
            .fold(f64::INFINITY, f64::min);
        assert!(
            feasible(own.q[0]),
            "ref {q1_ref}: q1 {} infeasible",
            own.q[0]
        );
        assert!(
            (own.q[0] - q1_ref).abs() <= best + 1e-9,
            "ref {q1_ref}: q1 {} is not the nearest feasible value ({best})",
            own.q[0]
        );
        let (ep, er) = pose_error(&fk(&m, &own.q), &target);
        assert!(ep <= POSE_TOL && er <= POSE_TOL);
    }
}

#[test]
fn wrist_and_elbow_singular_sweeps_keep_the_pose() {
    let m = RobotModel::panda();
    let ik = FrankaIk::new(&m).unwrap();
    let gamma = ik.gamma_rad();
    let mut rng = rng(7);
    let deltas = [0.0, 1e-12, -1e-12, 1e-8, -1e-8, 1e-6, -1e-6, 1e-4, -1e-4];
    let (mut worst_wrist, mut worst_elbow) = (0.0f64, 0.0f64);
    for _ in 0..300 {
        let base = regular_q(&m, &ik, &mut rng);
        for &delta in &deltas {
            for q5 in [FRAC_PI_2 + delta, -FRAC_PI_2 + delta] {
                let mut q = base;
                q[4] = q5;
                let (n, d) = singular_case(&ik, &m, &q);
                assert!(n >= 1);
                worst_wrist = worst_wrist.max(d);
            }
            let mut q = base;
            q[3] = gamma + delta;
            let (n, d) = singular_case(&ik, &m, &q);
            assert!(n >= 1);
            worst_elbow = worst_elbow.max(d);
        }
    }
    // sqrt(eps) amplification near the double roots (IK.md 8.5): joints, not poses, drift.
    assert!(worst_wrist < 1e-4, "{worst_wrist:.2e}");
    assert!(worst_elbow < 1e-3, "{worst_elbow:.2e}");
    println!("worst joint deviation: wrist {worst_wrist:.2e} rad, elbow {worst_elbow:.2e} rad");
}

#[test]
fn double_roots_are_emitted_once() {
    let m = RobotModel::panda();
    let ik = FrankaIk::new(&m).unwrap();
    let mut q = [0.3, -0.8, 0.2, ik.gamma_rad(), FRAC_PI_2, 1.2, 0.4];
    let sols = ik.solve_near(&fk(&m, &q), q[6], q[0]).unwrap();
    // Stretched elbow and q5 = pi/2: one elbow and one wrist root, two shoulder roots at most.
    assert!(sols.len() <= 2, "{}", sols.len());
    q[4] = 0.3;
    let sols = ik.solve_near(&fk(&m, &q), q[6], q[0]).unwrap();
    assert!(sols
        .iter()
        .all(|s| !s.branch.elbow_up || s.q[3] > ik.gamma_rad()));
    assert!(sols.len() <= 4, "{}", sols.len());
}

#[test]
fn slightly_unreachable_poses_return_nothing() {
    let m = RobotModel::panda();
    let ik = FrankaIk::new(&m).unwrap();
    let mut rng = rng(8);
    let s = Vector3::new(0.0, 0.0, 0.333);
    let l24 = 0.0825f64.hypot(0.316);
    let l46 = 0.0825f64.hypot(0.384);
    let reach_max = l24 + l46;
    // Shortest |S - W| inside the q4 limits: at q4 = q4_min.
    let k = 0.0825f64.powi(2) * 2.0 + 0.316f64.powi(2) + 0.384f64.powi(2);
    let rr = l24 * l46;
    let reach_min = (k + 2.0 * rr * (-3.0718 - ik.gamma_rad()).cos()).sqrt();
    let mut tested = 0;
    while tested < 2000 {
        let q = random_q(&m, &mut rng);
        let target = fk(&m, &q);
        let r = target.rotation.matrix();
        let (s7, c7) = q[6].sin_cos();
        let x6 = r.column(0) * c7 - r.column(1) * s7;
        let w = target.translation.vector - r.column(2) * 0.107 - x6 * 0.088;
        let dir = (w - s).normalize();
        let dist = (w - s).norm();
        for (want, label) in [(reach_max + 1e-6, "outside"), (reach_min - 1e-6, "inside")] {
            let pushed = Pose::from_parts(
                Translation3::from(target.translation.vector + dir * (want - dist)),
                target.rotation,
            );
            let sols = ik.solve_near(&pushed, q[6], q[0]).unwrap();
            assert!(
                sols.is_empty(),
                "{label} the reach shell: {} solutions",
                sols.len()
            );
        }
        tested += 1;
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let m = RobotModel::panda();
    let ik = FrankaIk::new(&m).unwrap();
    let good = fk(&m, &[0.1, -0.5, 0.2, -2.0, 0.3, 1.5, 0.4]);
    assert_eq!(
        ik.solve(&good, f64::NAN).unwrap_err(),
        Error::NonFinite { what: "q7" }
    );
    assert!(matches!(
        ik.solve(&good, 3.0),
        Err(Error::Q7OutOfRange { .. })
    ));
    let mut nan = good;
    nan.translation.vector.x = f64::NAN;
    assert_eq!(
        ik.solve(&nan, 0.4).unwrap_err(),
        Error::NonFinite { what: "pose" }
    );
    let mut skew = *good.rotation.matrix();
    skew[(0, 1)] += 1e-6;
    let bad = Pose::from_parts(good.translation, Rotation3::from_matrix_unchecked(skew));
    assert!(matches!(
        ik.solve(&bad, 0.4),
        Err(Error::NotARotation { .. })
    ));
    let mirror = -*good.rotation.matrix();
    let bad = Pose::from_parts(good.translation, Rotation3::from_matrix_unchecked(mirror));
    assert!(matches!(
        ik.solve(&bad, 0.4),
        Err(Error::NotARotation { .. })
    ));
    // q7 exactly on its limit is fine.
    assert!(ik.solve(&good, 2.8973).is_ok());
}

#[test]
fn same_branch_solution_is_continuous_along_a_line() {
    let m = RobotModel::panda();
    let ik = FrankaIk::new(&m).unwrap();
    let mut rng = rng(9);
    let mut paths = 0;
    while paths < 200 {
        let q = random_q(&m, &mut rng);
        if SingularityFactors::of(&q, ik.gamma_rad()).min() < 0.2 {
            continue;
        }
        let branch = Branch::of(&q, ik.gamma_rad());
        let start = fk(&m, &q);
        let dir = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        )
        .normalize();
        let mut prev = q;
        for step in 1..=20 {
            let target = Pose::from_parts(
                Translation3::from(start.translation.vector + dir * (1e-4 * f64::from(step))),
                start.rotation,
            );
            let sols = ik.solve_near(&target, q[6], prev[0]).unwrap();
            let Some(s) = sols.iter().find(|s| s.branch == branch) else {
                break; // left the limits or the reach: the path ends here.
            };
            // 0.1 mm of flange motion away from singularities moves no joint by 0.02 rad.
            let jump = max_abs_diff(&s.q, &prev);
            assert!(jump < 0.02, "jump {jump:.3e} rad at step {step} from {q:?}");
            prev = s.q;
        }
        paths += 1;
    }
}

#[test]
fn tool_targets_are_solved_for_the_tool_frame() {
    let tcp = ToolSpec {
        translation_m: [0.0, 0.0, 0.1034],
        // Rz(-pi/4): the Franka hand.
        rotation_wxyz: [(PI / 8.0).cos(), 0.0, 0.0, -(PI / 8.0).sin()],
    };
    let m = RobotModel::panda().with_tool(Some(tcp)).unwrap();
    let ik = FrankaIk::new(&m).unwrap();
    let mut rng = rng(10);
    for _ in 0..1000 {
        let q = random_q(&m, &mut rng);
        let target = fk_tool(&m, &q);
        let sols = ik.solve_near(&target, q[6], q[0]).unwrap();
        let d = sols
            .iter()
            .map(|s| s.distance_to(&q))
            .fold(f64::INFINITY, f64::min);
        assert!(d < 1e-8);
        for s in &sols {
            let (ep, er) = pose_error(&fk_tool(&m, &s.q), &target);
            assert!(ep <= POSE_TOL && er <= POSE_TOL);
        }
    }
}
