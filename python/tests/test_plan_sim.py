"""Planning, verification, simulation and the executor through the Python API, compared with
the command-line tool on the same grid."""

from __future__ import annotations

import json
import pathlib
import signal
import struct
import threading
import time

import numpy as np
import pytest

import flexpath
from conftest import SMALL, cli


def test_plan_d_equals_the_cli_on_the_same_grid(cli_plan, py_plan, work) -> None:
    file, summary = cli_plan
    assert py_plan.d == summary["d"] > 0
    assert py_plan.d_max == summary["d_max"]
    s = py_plan.summary
    for key in ["path_points", "param", "param_samples", "offset_steps", "d_mm_per_s", "branches"]:
        assert s[key] == summary[key], key
    assert s["stats"]["nodes_kept"] == summary["stats"]["nodes_kept"]
    # The same planner on the same input: the same file, byte for byte.
    py_plan.save(str(work / "py.fxp"))
    assert (work / "py.fxp").read_bytes() == file.read_bytes()


def test_plan_files_round_trip_and_verify(cli_plan, work) -> None:
    file, summary = cli_plan
    plan = flexpath.load_plan(file)
    assert plan.d == summary["d"]
    report = plan.verify()
    assert report["d"] == plan.d and report["edges_checked"] > 0
    assert plan.n_points == summary["path_points"]
    assert plan.robot.name == "panda"
    nodes = plan.nodes()
    assert nodes["q"].shape == (len(nodes["point"]), 7)
    assert nodes["next"].shape[1] == 2 * plan.d + 1
    start = nodes["start"]
    assert np.array_equal(nodes["q"][start], plan.start_q)
    assert plan.export()["d"] == plan.d
    assert plan.path.poses.shape == (plan.n_points, 4, 4)
    # The file checked without loading it: the same report.
    assert flexpath.verify_file(file) == report


def test_corrupt_and_foreign_plan_files_are_refused(cli_plan, work) -> None:
    data = bytearray(cli_plan[0].read_bytes())
    flipped = bytearray(data)
    flipped[len(flipped) // 2] ^= 0x40
    (work / "flipped.fxp").write_bytes(flipped)
    with pytest.raises(flexpath.FlexpathError, match="flipped.fxp: corrupt plan file"):
        flexpath.load_plan(work / "flipped.fxp")
    other = bytearray(data)
    other[8:12] = struct.pack("<I", 99)
    (work / "v99.fxp").write_bytes(other)
    with pytest.raises(flexpath.FlexpathError, match="format version 99"):
        flexpath.load_plan(work / "v99.fxp")
    (work / "text.fxp").write_text("t,x,y,z\n")
    with pytest.raises(flexpath.FlexpathError, match="not a flexpath plan file"):
        flexpath.load_plan(work / "text.fxp")
    with pytest.raises(OSError, match="cannot read plan file"):
        flexpath.load_plan(work / "missing.fxp")
    # verify_file refuses the same files by name.
    with pytest.raises(flexpath.FlexpathError, match="flipped.fxp: corrupt plan file"):
        flexpath.verify_file(work / "flipped.fxp")
    with pytest.raises(flexpath.FlexpathError, match="format version 99"):
        flexpath.verify_file(work / "v99.fxp")
    with pytest.raises(flexpath.FlexpathError, match="not a flexpath plan file"):
        flexpath.verify_file(work / "text.fxp")
    with pytest.raises(OSError, match="cannot read plan file"):
        flexpath.verify_file(work / "missing.fxp")


def test_simulation_equals_the_cli_sim_csv(cli_plan, work) -> None:
    file, _ = cli_plan
    cli("simulate", str(file), "--offsets", "sine", "--out", "sim", "--no-plots", cwd=work)
    plan = flexpath.load_plan(file)
    run = flexpath.simulate(plan, "sine")
    assert run.finished and run.summary["cycles_over_limit"] == 0
    run.to_csv(str(work / "py_sim.csv"))
    expected = (work / "sim" / "sim.csv").read_bytes()
    assert (work / "py_sim.csv").read_bytes() == expected
    # The arrays are the CSV's columns, unrounded (the CSV keeps 7 to 10 digits).
    table = np.loadtxt(work / "sim" / "sim.csv", delimiter=",", skiprows=1)
    header = (work / "sim" / "sim.csv").read_text().split("\n", 1)[0].split(",")
    assert run.columns == header
    assert run.table.shape == table.shape == (len(run), 66)
    np.testing.assert_allclose(run.table, table, rtol=1e-6, atol=1e-12)
    col = {name: i for i, name in enumerate(header)}
    np.testing.assert_allclose(run.t, table[:, col["t"]], atol=5e-4)
    np.testing.assert_allclose(run.q, table[:, col["q1"] : col["q7"] + 1], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(run.qd, table[:, col["qd1"] : col["qd7"] + 1], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(run.error, table[:, col["error"]], rtol=1e-6, atol=1e-15)
    assert np.array_equal(run.point, table[:, col["point"]].astype(int))
    cli_summary = json.loads((work / "sim" / "summary.json").read_text())
    for key in ["cycles", "finished", "cycles_over_limit", "max_ratio", "error", "offsets"]:
        assert run.summary[key] == cli_summary[key], key


def test_a_plan_read_through_a_window_simulates_and_verifies_as_the_loaded_one(
    cli_plan, work
) -> None:
    file, summary = cli_plan
    whole = flexpath.load_plan(file)
    opened = flexpath.open_plan(file)
    assert (opened.d, opened.n_points, opened.robot.name) == (whole.d, whole.n_points, "panda")
    assert np.array_equal(opened.start_q, whole.start_q)
    assert opened.summary == whole.summary
    seq = whole.offsets("random", seed=4)
    assert np.array_equal(opened.offsets("random", seed=4), seq)
    a, b = flexpath.simulate(whole, seq), flexpath.simulate(opened, seq)
    assert a.finished and len(a) == len(b)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.error, b.error)
    # The executor over the window: the same commands as simulate.
    ex = opened.executor()
    q = []
    while not ex.done:
        q.append(ex.step(offset_index=int(seq[ex.point]) if ex.point < len(seq) else None).q)
    assert np.array_equal(np.array(q), a.q)
    assert opened.verify() == whole.verify()
    opened.to_mcap(str(work / "opened.mcap"))
    whole.to_mcap(str(work / "whole.mcap"))
    assert (work / "opened.mcap").read_bytes() == (work / "whole.mcap").read_bytes()
    # What needs the whole plan says so, and names load_plan.
    for call in [opened.nodes, opened.export, lambda: opened.save(str(work / "x.fxp"))]:
        with pytest.raises(flexpath.FlexpathError, match="load_plan reads it whole"):
            call()
    # Bad files are refused as load_plan refuses them.
    data = bytearray(file.read_bytes())
    data[len(data) // 2] ^= 0x40
    (work / "flipped2.fxp").write_bytes(data)
    with pytest.raises(flexpath.FlexpathError, match="flipped2.fxp: corrupt plan file"):
        flexpath.open_plan(work / "flipped2.fxp")
    with pytest.raises(OSError, match="cannot read plan file"):
        flexpath.open_plan(work / "missing.fxp")


def test_the_executor_reproduces_simulate_cycle_for_cycle(py_plan) -> None:
    seq = py_plan.offsets("sine", amplitude=0.01, period=2.0)
    run = flexpath.simulate(py_plan, seq)
    ex = py_plan.executor()
    assert np.array_equal(ex.start_q, py_plan.start_q)
    q, qdd, points = [], [], []
    while not ex.done:
        cmd = ex.step(offset_m=seq[ex.point] if ex.point < len(seq) else None)
        q.append(cmd.q)
        qdd.append(cmd.qdd)
        points.append(cmd.point)
        assert len(q) < 10 * len(run), "the executor did not come to rest"
    assert len(q) == len(run)
    assert np.array_equal(np.array(q), run.q)
    assert np.array_equal(np.array(qdd), run.qdd)
    assert np.array_equal(np.array(points), run.point)
    # Index offsets too (the paper's random test).
    seq = py_plan.offsets("random", seed=3)
    assert seq.dtype == np.int32
    run = flexpath.simulate(py_plan, seq)
    ex = py_plan.executor()
    q = []
    while not ex.done:
        q.append(ex.step(offset_index=int(seq[ex.point]) if ex.point < len(seq) else None).q)
    assert np.array_equal(np.array(q), run.q)


def test_executor_stop_comes_to_rest_within_the_limits(py_plan) -> None:
    ex = py_plan.executor()
    for _ in range(1500):
        cmd = ex.step(offset_index=0)
    ex.request_stop()
    n = 0
    while not ex.done:
        cmd = ex.step(offset_index=0)
        assert not cmd.violation
        n += 1
    assert 0 < n < 3000 and cmd.point < py_plan.n_points - 1


def test_paths_from_arrays_and_files(work) -> None:
    circle = flexpath.Path.paper_circle()
    p = flexpath.Path.from_arrays(circle.t, circle.poses, circle.normals)
    assert len(p) == len(circle)
    np.testing.assert_allclose(p.poses, circle.poses, atol=1e-12)
    a = flexpath.plan("panda", p, **SMALL)
    assert a.d == flexpath.plan("panda", circle, **SMALL).d
    rows = ["t,x,y,z,qw,qx,qy,qz", "0,0.6,0,0.3,0,1,0,0", "0.01,0.6,0,0.3,0,1,0,0", "0.02,0.6,0,nan,0,1,0,0"]
    (work / "bad.csv").write_text("\n".join(rows) + "\n")
    with pytest.raises(flexpath.FlexpathError, match=r"bad.csv: .*row 3"):
        flexpath.Path.from_csv(str(work / "bad.csv"))
    with pytest.raises(flexpath.FlexpathError, match=r"bad.csv: .*row 3"):
        flexpath.plan("panda", work / "bad.csv")
    bad = circle.poses.copy()
    bad[5, :3, :3] *= 1.01
    with pytest.raises(flexpath.FlexpathError, match=r"poses\[5\]: not a rotation matrix"):
        flexpath.Path.from_arrays(circle.t, bad)
    with pytest.raises(flexpath.FlexpathError, match=r"poses must have shape \(1001, 4, 4\)"):
        flexpath.Path.from_arrays(circle.t, circle.poses[:10])


def test_bad_options_and_offsets_are_refused(py_plan, work) -> None:
    with pytest.raises(flexpath.FlexpathError, match="unknown policy"):
        flexpath.plan("panda", policy="fastest")
    with pytest.raises(flexpath.FlexpathError, match="invalid grid parameter"):
        flexpath.plan("panda", q7_samples=0)
    with pytest.raises(flexpath.FlexpathError, match="offsets must have one entry per sampling point"):
        flexpath.simulate(py_plan, np.zeros(5))
    with pytest.raises(flexpath.FlexpathError, match="unknown offsets `wobble`"):
        flexpath.simulate(py_plan, "wobble")
    with pytest.raises(flexpath.FlexpathError, match="--limit-use must be in"):
        flexpath.simulate(py_plan, limit_use=2.0)
    with pytest.raises(flexpath.FlexpathError, match="unknown compensator"):
        py_plan.executor(compensator="pid")
    (work / "offsets.csv").write_text("t,y\n0,0.001\nzero,0.002\n")
    with pytest.raises(flexpath.FlexpathError, match="offsets file row 2: time `zero`"):
        flexpath.simulate(py_plan, str(work / "offsets.csv"))
    with pytest.raises(flexpath.FlexpathError, match="give either offset_m= or offset_index="):
        py_plan.executor().step(offset_m=0.0, offset_index=0)
    # NaN offsets are held (and counted), not an error.
    y = py_plan.offsets("zero").astype(float)
    y[10:20] = np.nan
    run = flexpath.simulate(py_plan, y)
    assert run.finished and run.held.any()


def test_planning_errors_name_the_path_point() -> None:
    # The circle moved out of reach: the planner names where it fails.
    with pytest.raises(flexpath.FlexpathError, match=r"point \d+"):
        flexpath.plan("panda", circle_center=(1.2, 0.0, 0.1))


def test_progress_callback_and_its_exception_stops_planning() -> None:
    seen = []

    def progress(stage: str, done: int, total: int) -> None:
        seen.append((stage, done, total))

    flexpath.plan("panda", progress=progress)
    assert seen and seen[-1][1] == seen[-1][2]
    assert {s for s, _, _ in seen} >= {"IK grid and dynamic program", "policy"}

    def stop_early(stage: str, done: int, total: int) -> None:
        if done > 20:
            raise RuntimeError("enough")

    with pytest.raises(RuntimeError, match="enough"):
        flexpath.plan("panda", progress=stop_early)


def test_ctrl_c_interrupts_planning_and_simulation() -> None:
    # Python's own Ctrl-C handler, also where pytest runs as a background job: a shell ignores
    # SIGINT in its asynchronous jobs, and Python then keeps it ignored.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)

    def interrupt_soon() -> None:
        time.sleep(0.3)
        signal.raise_signal(signal.SIGINT)

    try:
        t0 = time.monotonic()
        threading.Thread(target=interrupt_soon).start()
        with pytest.raises(KeyboardInterrupt):
            flexpath.plan("panda", tmax=60.0)
        # A 60 s plan takes several seconds here; interrupted, it returns within a layer or two.
        assert time.monotonic() - t0 < 5.0
    finally:
        signal.signal(signal.SIGINT, previous)


def test_ctrl_c_interrupts_verify(py_plan) -> None:
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        t0 = time.monotonic()
        py_plan.verify()
        whole = time.monotonic() - t0

        def interrupt_soon() -> None:
            time.sleep(whole / 5)
            signal.raise_signal(signal.SIGINT)

        t0 = time.monotonic()
        threading.Thread(target=interrupt_soon).start()
        with pytest.raises(KeyboardInterrupt):
            py_plan.verify()
        # Raised within the signal poll (50 ms) and a layer of the check, not at its end.
        assert time.monotonic() - t0 < whole / 5 + max(0.15, whole / 4), whole
    finally:
        signal.signal(signal.SIGINT, previous)


def test_the_gil_is_released_while_planning() -> None:
    ticks = 0
    done = threading.Event()

    def count() -> None:
        nonlocal ticks
        while not done.is_set():
            ticks += 1
            time.sleep(0.001)

    counter = threading.Thread(target=count)
    counter.start()
    t0 = time.monotonic()
    flexpath.plan("panda")
    elapsed = time.monotonic() - t0
    done.set()
    counter.join()
    # With the GIL held, the counter could not run at all during the call.
    assert elapsed > 0.2 and ticks > 0.2 * elapsed * 1000 / 2


def test_kuka_plan_and_simulation() -> None:
    # The README's KUKA circle: the paper's with 0.75 probe turns.
    plan = flexpath.plan("iiwa14", probe_turns=0.75)
    assert plan.summary["param"] == "psi"
    run = flexpath.simulate(plan, "sine")
    assert run.finished and run.summary["cycles_over_limit"] == 0
    with pytest.raises(flexpath.FlexpathError, match="give either samples= or q7_samples="):
        flexpath.plan("iiwa14", samples=10, q7_samples=10)


def test_readme_example_runs(tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The Python example of the README, as written there (matplotlib without a display).
    `.ci/run` installs matplotlib and sets FLEXPATH_REQUIRE_MATPLOTLIB=1, so it cannot skip."""
    import os

    from conftest import REPO

    if os.environ.get("FLEXPATH_REQUIRE_MATPLOTLIB") == "1":
        import matplotlib
    else:
        matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    text = (REPO / "README.md").read_text()
    start = text.index("<!-- python-example -->")
    block = text[start:].split("```python\n", 1)[1].split("```", 1)[0]
    monkeypatch.chdir(tmp_path)
    exec(compile(block, "README.md", "exec"), {})
    assert (tmp_path / "run.png").stat().st_size > 10_000
    assert flexpath.load_plan(tmp_path / "circle.fxp").d >= 1


def test_a_mesh_scene_plans_verifies_and_warns_about_an_open_surface(work) -> None:
    # An open OBJ surface (three faces of a tetrahedron) beside the circle: it plans and
    # verifies, and the reader says it is a surface, not a solid, as a UserWarning.
    (work / "meshes").mkdir(exist_ok=True)
    (work / "meshes" / "fin.obj").write_text(
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\n"
    )
    scene = work / "mesh_scene.toml"
    scene.write_text(
        '[[object]]\nname = "fin"\nshape = "mesh"\nfile = "meshes/fin.obj"\n'
        "scale = 0.1\ncenter = [0.1, 0.45, 0.5]\n"
    )
    with pytest.warns(UserWarning, match=r'object 1 \("fin"\), meshes/fin.obj: open surface'):
        p = flexpath.plan("panda", scene=str(scene), **SMALL)
    report = p.verify()
    assert report["min_clearance_m"] >= 0.03 - 1e-9
    # A broken mesh file is an error naming the object, the field and the line.
    (work / "meshes" / "fin.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 3\n")
    with pytest.raises(flexpath.FlexpathError, match=r"field file.*line 3"):
        flexpath.plan("panda", scene=str(scene), **SMALL)


def test_the_strict_guard_certifies_every_command_of_a_run(work) -> None:
    # The paper circle beside a bed and a lamp (the CLI test's scene), planned with it: the
    # default guard lets the breathing run finish; the strict one may stop it along the path
    # (its brake bound is conservative), and keeps every command clear, certified.
    scene = work / "lamp_scene.toml"
    scene.write_text(
        '[[object]]\nname = "bed"\nshape = "box"\ncenter = [0.6, 0.0, -0.05]\n'
        "half_extents = [0.3, 0.5, 0.05]\n\n"
        '[[object]]\nname = "lamp head"\nshape = "sphere"\ncenter = [0.4, 0.25, 0.45]\n'
        "radius = 0.05\n"
    )
    p = flexpath.plan("panda", scene=str(scene), dt=0.02, q7_samples=240)
    calm = flexpath.simulate(p, "sine")
    assert calm.summary["stop"]["mode"] == "end"
    strict = flexpath.simulate(p, "sine", guard_strict=True)
    reason = strict.summary["stop"]["reason"]
    assert strict.summary["stop"]["mode"] == "end" or "strict guard" in reason, reason
    assert strict.summary["clearance"]["below"] == 0
    assert strict.summary["guard_margin_m"] >= 0.0
    assert calm.summary["guard_margin_m"] >= 0.0
    # The step-by-step executor takes the same option.
    ex = p.executor(guard_strict=True)
    while not ex.done:
        ex.step(offset_m=0.0)
    assert ex.point > 0
    # Without collision checking there is nothing to guard: refused by name.
    bare = flexpath.plan("panda", dt=0.02, q7_samples=240, self_collision=False)
    with pytest.raises(flexpath.FlexpathError, match="guard_strict needs a clearance guard"):
        flexpath.simulate(bare, "sine", guard_strict=True)
    with pytest.raises(flexpath.FlexpathError, match="guard_strict needs a clearance guard"):
        bare.executor(guard_strict=True)


def test_a_run_among_another_scene_checks_the_plan_against_it_first(work) -> None:
    # A plan made without collision checking, run among a scene (as `simulate --scene`): far
    # from the arm, every node and edge passes and the run is guarded; across the path, the
    # plan is refused by name before anything runs, by simulate and by the executor.
    bare = flexpath.plan("panda", dt=0.02, q7_samples=240, self_collision=False)
    far = work / "far_scene.toml"
    far.write_text(
        '[[object]]\nname = "far box"\nshape = "box"\ncenter = [3.0, 0.0, 0.0]\n'
        "half_extents = [0.1, 0.1, 0.1]\n"
    )
    run = flexpath.simulate(bare, "sine", scene=str(far))
    assert run.finished
    assert run.summary["clearance"]["below"] == 0
    # (Distances beyond the clearance plus 5 cm are reported as that: a lower bound.)
    assert run.summary["clearance"]["min_scene_m"] >= 0.05
    ex = bare.executor(scene=str(far))
    while not ex.done:
        ex.step(offset_m=0.0)
    across = work / "across_scene.toml"
    across.write_text(
        '[[object]]\nname = "slab"\nshape = "box"\ncenter = [0.5, 0.0, 0.3]\n'
        "half_extents = [0.4, 0.4, 0.3]\n"
    )
    with pytest.raises(flexpath.FlexpathError, match="not made for scene .*across_scene"):
        flexpath.simulate(bare, "sine", scene=str(across))
    with pytest.raises(flexpath.FlexpathError, match="not made for scene"):
        bare.executor(scene=str(across))
    with pytest.raises(OSError, match="no_such_scene"):
        flexpath.simulate(bare, "sine", scene=str(work / "no_such_scene.toml"))
