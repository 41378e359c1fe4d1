"""Force following through the Python API: simulate(offsets="force") against the command
line's own files, and a step-wise executor that takes a measured force."""

from __future__ import annotations

import json

import numpy as np
import pytest

import flexpath
from conftest import cli


def test_force_simulation_is_the_cli_one(cli_plan, work) -> None:
    file, _ = cli_plan
    plan = flexpath.load_plan(file)
    run = flexpath.simulate(plan, "force", surface="sine:0.005,4", force_noise=0.2, seed=2)
    cli(
        "simulate", str(file), "--offsets", "force", "--surface", "sine:0.005,4",
        "--force-noise", "0.2", "--seed", "2", "--out", "force-cli", "--no-plots", cwd=work,
    )
    # The same run, cycle for cycle, and the same summary (the baseline's force included).
    run.to_csv(str(work / "force-py.csv"))
    assert (work / "force-py.csv").read_bytes() == (work / "force-cli" / "sim.csv").read_bytes()
    s = json.loads((work / "force-cli" / "summary.json").read_text())
    assert run.summary["force"] == s["force"]
    f = run.summary["force"]
    assert f["rms_error_n"] < 0.5 and f["contact_lost_s"] == 0.0, f
    assert f["baseline"]["contact_lost_s"] > 0.5, f["baseline"]
    # The force columns as arrays.
    after = run.t >= f["first_contact_s"]
    assert np.all(run.contact[after])
    assert np.all(np.abs(run.force_true_n[after] - 5.0) < 1.5)
    assert np.all(run.force_target_n == 5.0)
    assert np.isfinite(run.surface_m).all() and np.abs(run.surface_m).max() <= 0.005 + 1e-12
    # Measured = true + noise: close but not equal.
    d = run.force_n[after] - run.force_true_n[after]
    assert 0.1 < np.std(d) < 0.35


def test_force_settings_are_refused_by_name(py_plan) -> None:
    for kwargs, words in [
        (dict(tissue="k=-1"), "--tissue"),
        (dict(surface="sine:0.5,4"), "outside the plan's offset band"),
        (dict(force_target=20.0), "--force-max"),
        (dict(force_bias=(1.0, 2.0)), "--force-bias"),
        (dict(force_sign=0.5), "--force-sign"),
    ]:
        with pytest.raises(flexpath.FlexpathError, match=words):
            flexpath.simulate(py_plan, "force", **kwargs)
    ex = py_plan.executor(force=True)
    with pytest.raises(flexpath.FlexpathError, match="not an offset"):
        ex.step(offset_m=0.001)
    with pytest.raises(flexpath.FlexpathError, match="wrench must have 6 numbers"):
        ex.step(wrench=[1.0, 2.0])
    with pytest.raises(flexpath.FlexpathError, match="Plan.executor\\(force=...\\)"):
        py_plan.executor().step(force_n=5.0)
    with pytest.raises(flexpath.FlexpathError, match="unknown force setting"):
        py_plan.executor(force={"force_gain": 1.0})


def test_an_executor_follows_a_force_from_your_own_tissue(py_plan) -> None:
    """Your own loop: a 1000 N/m spring under the path's start; the executor holds 5 N."""
    ex = py_plan.executor(force={"force_target": 5.0})
    forces = []
    y = 0.0  # the commanded offset (the probe's depth below the still skin)
    while not ex.done:
        f = 1000.0 * max(y, 0.0)
        cmd = ex.step(force_n=f)
        assert not cmd.violation
        forces.append(f)
        y = cmd.offset_m
    forces = np.array(forces)
    settled = forces[2000:-1500]
    assert np.all(np.abs(settled - 5.0) < 0.3), (settled.min(), settled.max())
    assert ex.force_stop is None
