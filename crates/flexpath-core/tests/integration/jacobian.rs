//! The Jacobian against finite differences and the closed-form determinant.

use flexpath_core::ik::{Branch, FrankaIk};
use flexpath_core::kinematics::{fk, jacobian, sigma_min_j6, SingularityFactors};
use flexpath_core::{RobotModel, DOF};
use nalgebra::{Matrix6, Vector3};

use crate::common::{random_q, rng};

#[test]
fn jacobian_matches_central_finite_differences() {
    let m = RobotModel::panda();
    let mut rng = rng(20);
    let h = 1e-6;
    let mut worst = 0.0f64;
    for _ in 0..2000 {
        let q = random_q(&m, &mut rng);
        let (_, j) = jacobian(&m, &q);
        for i in 0..DOF {
            let (mut qp, mut qm) = (q, q);
            qp[i] += h;
            qm[i] -= h;
            let (tp, tm) = (fk(&m, &qp), fk(&m, &qm));
            let v = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
            // R(q+h) R(q-h)^T = exp(2h [w]x); its skew part is sin(2h|w|) w/|w| (acos-free).
            let r = tp.rotation.matrix() * tm.rotation.matrix().transpose();
            let w = Vector3::new(
                r[(2, 1)] - r[(1, 2)],
                r[(0, 2)] - r[(2, 0)],
                r[(1, 0)] - r[(0, 1)],
            ) / (4.0 * h);
            for r in 0..3 {
                worst = worst.max((j[(r, i)] - v[r]).abs());
                worst = worst.max((j[(r + 3, i)] - w[r]).abs());
            }
        }
    }
    assert!(
        worst < 1e-8,
        "worst finite-difference deviation {worst:.2e}"
    );
}

#[test]
fn determinant_of_j6_has_the_closed_form_of_ik_md() {
    let m = RobotModel::panda();
    let ik = FrankaIk::new(&m).unwrap();
    let gamma = ik.gamma_rad();
    let (a4, d3, d5) = (0.0825f64, 0.316f64, 0.384f64);
    let rr = a4.hypot(d3) * a4.hypot(d5);
    let mut rng = rng(21);
    let mut sign_product = None;
    for _ in 0..5000 {
        let q = random_q(&m, &mut rng);
        let (_, j) = jacobian(&m, &q);
        let j6: Matrix6<f64> = j.fixed_view::<6, 6>(0, 0).into_owned();
        let det = j6.determinant();
        let wx = -(a4 * q[3].cos() + d3 * q[3].sin() - a4);
        let closed = rr * q[1].sin() * q[4].cos() * wx * (q[3] - gamma).sin();
        assert!((det.abs() - closed.abs()).abs() <= 1e-9 * closed.abs().max(1e-6));
        // The branch signs are exactly the signs of the determinant's factors.
        let b = Branch::of(&q, gamma);
        let signs = [b.shoulder_pos, b.wrist_pos, b.elbow_up]
            .iter()
            .map(|&p| if p { 1.0 } else { -1.0 })
            .product::<f64>();
        let rel = (det.signum() * signs) as i8;
        assert_eq!(
            *sign_product.get_or_insert(rel),
            rel,
            "sign of det vs label at {q:?}"
        );
        // And the cheap factors bound the smallest singular value from below away from 0.
        let f = SingularityFactors::of(&q, gamma);
        if f.min() > 0.3 {
            assert!(sigma_min_j6(&j) > 1e-4);
        }
    }
}

/// The tool-acceleration capacity against an independent solution of the same linear
/// program: the null vector from the eigen-decomposition of `J^T J`, the least-norm solution
/// from the SVD pseudo-inverse, and a fine scan along the null direction.
#[test]
fn tool_acceleration_capacity_solves_its_linear_program() {
    use flexpath_core::kinematics::max_tool_acceleration_along;
    use nalgebra::{SMatrix, SVector, Vector6};
    let m = RobotModel::panda();
    let a_max = m.limits().qdd_max_rad_s2;
    let mut rng = rng(31);
    let mut checked = 0;
    for _ in 0..300 {
        let q = random_q(&m, &mut rng);
        let (_, j) = jacobian(&m, &q);
        if sigma_min_j6(&j) < 0.05 {
            continue;
        }
        let dir = Vector3::new(
            rand::Rng::random_range(&mut rng, -1.0..1.0),
            rand::Rng::random_range(&mut rng, -1.0..1.0),
            rand::Rng::random_range(&mut rng, -1.0..1.0),
        )
        .normalize();
        let cap = max_tool_acceleration_along(&m, &q, &dir, &a_max);
        let jtj: SMatrix<f64, 7, 7> = j.transpose() * j;
        let eig = jtj.symmetric_eigen();
        let k = eig.eigenvalues.imin();
        let z: SVector<f64, 7> = eig.eigenvectors.column(k).into_owned();
        let b = Vector6::new(dir.x, dir.y, dir.z, 0.0, 0.0, 0.0);
        let x0 = j.svd(true, true).pseudo_inverse(1e-12).unwrap() * b;
        let f = |s: f64| {
            (0..DOF)
                .map(|c| (x0[c] + s * z[c]).abs() / a_max[c])
                .fold(0.0, f64::max)
        };
        // Coarse scan, then a fine one around the best point.
        let (mut best_s, mut best) = (0.0, f(0.0));
        for i in -20_000..=20_000 {
            let s = i as f64 * 1e-3;
            if f(s) < best {
                (best_s, best) = (s, f(s));
            }
        }
        for i in -2000..=2000 {
            let s = best_s + i as f64 * 1e-6;
            best = best.min(f(s));
        }
        let scan = 1.0 / best;
        assert!(
            (cap - scan).abs() <= 1e-4 * scan && cap >= scan * (1.0 - 1e-12),
            "capacity {cap} vs scan {scan}"
        );
        checked += 1;
    }
    assert!(checked > 80, "{checked}");
}
