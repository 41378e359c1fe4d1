"""FK, Jacobian and IK through the Python API against Pinocchio's values."""

from __future__ import annotations

import json

import numpy as np
import pytest

import flexpath
from conftest import REPO

ORACLE = json.loads(
    (REPO / "crates/flexpath-core/tests/data/panda_fk_cases.json").read_text()
)["cases"]


def test_fk_and_jacobian_match_pinocchio() -> None:
    robot = flexpath.Robot("panda")
    assert len(ORACLE) == 200
    for n, c in enumerate(ORACLE):
        T = robot.fk(c["q"])
        assert T.shape == (4, 4)
        np.testing.assert_allclose(T, c["T"], rtol=0, atol=1e-12, err_msg=f"case {n}")
        J = robot.jacobian(np.array(c["q"]))
        assert J.shape == (6, 7)
        np.testing.assert_allclose(J, c["J"], rtol=0, atol=1e-12, err_msg=f"case {n}")


def test_fk_batch_equals_fk_and_pinocchio() -> None:
    robot = flexpath.Robot("panda")
    Q = np.array([c["q"] for c in ORACLE])
    Ts = robot.fk_batch(Q)
    assert Ts.shape == (200, 4, 4)
    np.testing.assert_allclose(Ts, np.array([c["T"] for c in ORACLE]), rtol=0, atol=1e-12)
    for q, T in zip(Q[:10], Ts[:10]):
        assert np.array_equal(robot.fk(q), T)


def test_ik_recovers_every_pinocchio_configuration() -> None:
    robot = flexpath.Robot("panda")
    for n, c in enumerate(ORACLE):
        q = np.array(c["q"])
        sols = robot.ik(np.array(c["T"]), q7=q[6], q1_ref=q[0])
        assert sols, f"case {n}: no solution"
        best = min(np.abs(s.q - q).max() for s in sols)
        assert best < 1e-8, f"case {n}: closest solution {best:.3e} rad away"
        for s in sols:
            np.testing.assert_allclose(robot.fk(s.q), c["T"], atol=1e-9)
            assert s.branch == robot.branch_of(s.q)
        assert abs(robot.param_of(q) - q[6]) < 1e-12


def test_kuka_ik_takes_the_arm_angle() -> None:
    robot = flexpath.Robot("iiwa14")
    assert robot.param_name == "psi"
    q = np.array([0.3, 0.5, -0.2, -1.2, 0.4, 0.9, -0.5])
    psi = robot.param_of(q)
    sols = robot.ik(robot.fk(q), param=psi)
    assert min(np.abs(s.q - q).max() for s in sols) < 1e-9
    assert {s.branch for s in sols} >= {robot.branch_of(q)}
    with pytest.raises(flexpath.FlexpathError, match="this robot's is psi"):
        robot.ik(robot.fk(q), q7=0.1)


def test_bad_input_raises_with_the_argument_named() -> None:
    robot = flexpath.Robot("panda")
    with pytest.raises(flexpath.FlexpathError, match=r"q\[2\] is not finite"):
        robot.fk([0, 0, np.nan, -1, 0, 1, 0])
    with pytest.raises(flexpath.FlexpathError, match=r"q must have shape \(7,\), got \(3,\)"):
        robot.fk([0, 0, 0])
    with pytest.raises(flexpath.FlexpathError, match=r"Q must have shape \(N, 7\), got \(4, 6\)"):
        robot.fk_batch(np.zeros((4, 6)))
    with pytest.raises(flexpath.FlexpathError, match=r"Q\[1, 3\] is not finite"):
        Q = np.zeros((2, 7))
        Q[1, 3] = np.inf
        robot.fk_batch(Q)
    with pytest.raises(flexpath.FlexpathError, match="unknown robot `ur5`"):
        flexpath.Robot("ur5")
    T = robot.fk([0, 0, 0, -1.5, 0, 1.5, 0.7])
    bad = T.copy()
    bad[0, 0] += 0.1
    with pytest.raises(flexpath.FlexpathError, match="T: not a rotation matrix"):
        robot.ik(bad, q7=0.7)
    with pytest.raises(flexpath.FlexpathError, match="missing the redundancy parameter"):
        robot.ik(T)
    # An error is a ValueError too, for code that catches those.
    assert issubclass(flexpath.FlexpathError, ValueError)
