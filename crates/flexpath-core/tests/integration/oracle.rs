//! FK and Jacobian against Pinocchio's values (tests/data/panda_fk_cases.json).

use flexpath_core::ik::FrankaIk;
use flexpath_core::kinematics::{fk, jacobian, manipulability};
use flexpath_core::{Joints, RobotModel};
use serde::Deserialize;

#[derive(Deserialize)]
struct Case {
    q: Joints,
    #[serde(rename = "T")]
    t: [[f64; 4]; 4],
    #[serde(rename = "J")]
    j: [[f64; 7]; 6],
    manipulability: f64,
}

#[derive(Deserialize)]
struct Oracle {
    cases: Vec<Case>,
}

fn oracle() -> Oracle {
    let text = include_str!("../data/panda_fk_cases.json");
    serde_json::from_str(text).unwrap()
}

#[test]
fn fk_matches_pinocchio_to_1e_12() {
    let m = RobotModel::panda();
    let cases = oracle().cases;
    assert_eq!(cases.len(), 200);
    let mut worst = 0.0f64;
    for (n, c) in cases.iter().enumerate() {
        let p = fk(&m, &c.q).to_homogeneous();
        for r in 0..4 {
            for k in 0..4 {
                let e = (p[(r, k)] - c.t[r][k]).abs();
                worst = worst.max(e);
                assert!(
                    e <= 1e-12,
                    "case {n} T[{r}][{k}]: {} vs {}",
                    p[(r, k)],
                    c.t[r][k]
                );
            }
        }
    }
    println!("FK worst element difference vs Pinocchio: {worst:.2e}");
}

#[test]
fn jacobian_and_manipulability_match_pinocchio() {
    let m = RobotModel::panda();
    let mut worst = 0.0f64;
    for (n, c) in oracle().cases.iter().enumerate() {
        let (_, j) = jacobian(&m, &c.q);
        for r in 0..6 {
            for k in 0..7 {
                let e = (j[(r, k)] - c.j[r][k]).abs();
                worst = worst.max(e);
                assert!(
                    e <= 1e-12,
                    "case {n} J[{r}][{k}]: {} vs {}",
                    j[(r, k)],
                    c.j[r][k]
                );
            }
        }
        let w = manipulability(&j);
        let rel = (w - c.manipulability).abs() / c.manipulability;
        assert!(
            rel <= 1e-10,
            "case {n}: manipulability {w} vs {}",
            c.manipulability
        );
    }
    println!("Jacobian worst element difference vs Pinocchio: {worst:.2e}");
}

#[test]
fn ik_recovers_every_oracle_configuration_from_pinocchio_poses() {
    let m = RobotModel::panda();
    let ik = FrankaIk::new(&m).unwrap();
    for (n, c) in oracle().cases.iter().enumerate() {
        let mut rows = [0.0; 16];
        for r in 0..4 {
            rows[4 * r..4 * r + 4].copy_from_slice(&c.t[r]);
        }
        // The oracle's rotation is orthonormal only to about 1e-16; it passes validation.
        let pose = flexpath_core::pose::pose_from_row_major(&rows).unwrap();
        let sols = ik.solve_near(&pose, c.q[6], c.q[0]).unwrap();
        let best = sols
            .iter()
            .map(|s| s.distance_to(&c.q))
            .fold(f64::INFINITY, f64::min);
        assert!(
            best < 1e-8,
            "case {n}: closest solution {best:.3e} rad away"
        );
    }
}
