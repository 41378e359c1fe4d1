"""MCAP files read back by readers nobody here wrote: the `mcap` container reader with
`mcap-ros2-support`'s decoder, and rosbags (its own .msg parser and CDR codec, its RIHS01 type
hashes of the ROS 2 Jazzy types, and `rosbags-convert`)."""

from __future__ import annotations

import csv
import pathlib
import shutil
import subprocess
import sys
from collections import Counter

import mcap.reader as mcap_reader
import mcap_ros2.decoder as mcap_ros2
import numpy as np
import pytest
import rosbags.highlevel as rosbags_highlevel
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

import flexpath
from conftest import REPO, cli

JAZZY = get_typestore(Stores.ROS2_JAZZY)


def decoded(file: pathlib.Path) -> tuple[dict, dict]:
    """Every message of `file` decoded by mcap-ros2-support: per topic the (log time, message)
    pairs, and the summary's statistics."""
    out: dict = {}
    with open(file, "rb") as f:
        r = mcap_reader.make_reader(
            f, validate_crcs=True, decoder_factories=[mcap_ros2.DecoderFactory()]
        )
        header = r.get_header()
        assert header.profile == "ros2"
        summary = r.get_summary()
        assert summary is not None and summary.statistics is not None
        for schema, channel, message, msg in r.iter_decoded_messages(log_time_order=False):
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            out.setdefault(channel.topic, []).append((message.log_time, msg))
        stats = {
            "messages": summary.statistics.message_count,
            "channels": {c.topic: c for c in summary.channels.values()},
        }
    return out, stats


def rosbags_check(file: pathlib.Path) -> Counter:
    """Every message decoded by rosbags, every schema hashed as the Jazzy type; per type the
    number of messages."""
    n: Counter = Counter()
    with rosbags_highlevel.AnyReader([file], default_typestore=JAZZY) as r:
        for conn in r.connections:
            # The schema text in the file, parsed by rosbags, must be the real ROS 2 type.
            mine = get_typestore(Stores.EMPTY)
            mine.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
            assert mine.hash_rihs01(conn.msgtype) == JAZZY.hash_rihs01(conn.msgtype), conn.msgtype
        for conn, _t, raw in r.messages():
            r.deserialize(raw, conn.msgtype)
            n[conn.msgtype] += 1
    return n


def pose_matrix(translation, rotation) -> np.ndarray:
    x, y, z, w = rotation.x, rotation.y, rotation.z, rotation.w
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    m[:3, 3] = [translation.x, translation.y, translation.z]
    return m


def chain(transforms: dict, static: dict, root: str, frame: str) -> np.ndarray:
    """The pose of `frame` in `root`, composed along the parents of /tf and /tf_static."""
    m = np.eye(4)
    while frame != root:
        parent, t = transforms.get(frame) or static[frame]
        m = t @ m
        frame = parent
    return m


def tf_table(msgs) -> dict:
    return {
        t.child_frame_id: (t.header.frame_id, pose_matrix(t.transform.translation, t.transform.rotation))
        for t in msgs.transforms
    }


@pytest.fixture(scope="module")
def force_run(cli_plan, work) -> pathlib.Path:
    """`flexpath simulate --mcap` of force following on breathing tissue."""
    file, _ = cli_plan
    cli(
        "simulate", str(file), "--offsets", "force", "--surface", "sine:0.005,4",
        "--out", "mcap-force", "--no-plots", "--mcap", cwd=work,
    )
    return work / "mcap-force"


def test_a_run_reads_back_and_equals_its_csv(force_run) -> None:
    msgs, stats = decoded(force_run / "run.mcap")
    rows = list(csv.DictReader(open(force_run / "sim.csv")))
    n = len(rows)
    assert stats["messages"] == sum(len(v) for v in msgs.values())
    for topic in ["/joint_states", "/tf", "/flexpath/pose/commanded", "/flexpath/pose/expected",
                  "/flexpath/offset", "/flexpath/force", "/flexpath/force/normal",
                  "/flexpath/surface"]:
        assert len(msgs[topic]) == n, topic
    for topic in ["/tf_static", "/flexpath/markers", "/flexpath/path", "/flexpath/band/lower",
                  "/flexpath/band/upper"]:
        assert len(msgs[topic]) == 1, topic
        qos = stats["channels"][topic].metadata["offered_qos_profiles"]
        assert "durability: 1" in qos  # transient local: latched on playback
    # The joint positions are the CSV's (its 10 significant digits), names from the model.
    q_csv = np.array([[float(r[f"q{j}"]) for j in range(1, 8)] for r in rows])
    q_mcap = np.array([m.position for _, m in msgs["/joint_states"]])
    assert msgs["/joint_states"][0][1].name == [f"panda_joint{j}" for j in range(1, 8)]
    np.testing.assert_allclose(q_mcap, q_csv, rtol=1e-8, atol=1e-9)
    # Header stamps equal log times and are the run's clock (the CSV's t).
    t_csv = np.array([float(r["t"]) for r in rows])
    for log_ns, m in msgs["/joint_states"][:: max(1, n // 50)]:
        assert log_ns == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
    np.testing.assert_allclose(
        [t for t, _ in msgs["/joint_states"]], np.round(t_csv * 1e9), atol=1.0
    )
    # The target frame from /tf composed with /tf_static is the CSV's commanded pose.
    static = tf_table(msgs["/tf_static"][0][1])
    xyz_csv = np.array([[float(r[c]) for c in "xyz"] for r in rows])
    for k in range(0, n, max(1, n // 100)):
        tf = tf_table(msgs["/tf"][k][1])
        m = chain(tf, static, "panda_link0", "panda_flange")
        np.testing.assert_allclose(m[:3, 3], xyz_csv[k], atol=1e-8)
        p = msgs["/flexpath/pose/commanded"][k][1].pose
        np.testing.assert_allclose([p.position.x, p.position.y, p.position.z], xyz_csv[k], atol=1e-8)
        np.testing.assert_allclose(pose_matrix(p.position, p.orientation), m, atol=1e-8)
        e = msgs["/flexpath/pose/expected"][k][1].pose.position
        np.testing.assert_allclose([e.x, e.y, e.z], [float(rows[k][c]) for c in ("ex", "ey", "ez")], atol=1e-8)
    # The force and the events.
    f_csv = np.array([float(r["force_n"]) for r in rows])
    np.testing.assert_allclose([m.data for _, m in msgs["/flexpath/force/normal"]], f_csv, rtol=1e-8)
    events = [m.data for _, m in msgs["/flexpath/events"]]
    assert events[0].startswith("start:") and "contact" in events
    assert events[-1] == "at rest, finished", events
    # The arm's capsules ride on their link frames, the scene on the base.
    frames = {mk.header.frame_id for mk in msgs["/flexpath/markers"][0][1].markers}
    assert {"panda_link0", "panda_link4", "panda_link7"} <= frames, frames
    # rosbags reads every message, and every schema is the real ROS 2 type.
    counts = rosbags_check(force_run / "run.mcap")
    assert sum(counts.values()) == stats["messages"]
    assert counts["geometry_msgs/msg/WrenchStamped"] == n


def test_the_cli_and_the_python_package_write_the_same_file(cli_plan, force_run, work) -> None:
    # `flexpath mcap RUN_DIR` (from the CSV) gives the messages of `--mcap` (from memory).
    cli("mcap", str(force_run), "--out", str(work / "again.mcap"), cwd=work)
    a, _ = decoded(force_run / "run.mcap")
    b, _ = decoded(work / "again.mcap")
    assert {k: len(v) for k, v in a.items()} == {k: len(v) for k, v in b.items()}
    # Python: Run.to_mcap and Plan.to_mcap.
    file, _ = cli_plan
    plan = flexpath.load_plan(file)
    run = flexpath.simulate(plan, "sine")
    run.to_mcap(str(work / "py-run.mcap"))
    msgs, _ = decoded(work / "py-run.mcap")
    np.testing.assert_allclose(np.array([m.position for _, m in msgs["/joint_states"]]), run.q)
    plan.to_mcap(str(work / "py-plan.mcap"))
    cli("mcap", str(file), "--out", str(work / "cli-plan.mcap"), cwd=work)
    assert (work / "py-plan.mcap").read_bytes() == (work / "cli-plan.mcap").read_bytes()


def test_a_plan_reads_back_with_its_trajectory(cli_plan, work) -> None:
    file, _ = cli_plan
    cli("mcap", str(file), "--out", str(work / "plan.mcap"), cwd=work)
    msgs, _ = decoded(work / "plan.mcap")
    traj = msgs["/flexpath/plan/joint_trajectory"][0][1]
    states = msgs["/joint_states"]
    assert len(traj.points) == len(states) > 100
    plan = flexpath.load_plan(file)
    nodes = plan.nodes()
    np.testing.assert_allclose(traj.points[0].positions, nodes["q"][nodes["start"]])
    for p, (_, s) in zip(traj.points[::50], states[::50]):
        np.testing.assert_allclose(p.positions, s.position)
    last = traj.points[-1].time_from_start
    assert abs(last.sec + last.nanosec * 1e-9 - (len(traj.points) - 1) * 0.01) < 1e-9
    assert rosbags_check(work / "plan.mcap")["trajectory_msgs/msg/JointTrajectory"] == 1


def test_the_scene_is_drawn_as_markers(cli_plan, work) -> None:
    file, _ = cli_plan
    scene = REPO / "examples" / "bed_lamp.toml"
    cli("mcap", str(file), "--scene", str(scene), "--out", str(work / "scene.mcap"), cwd=work)
    msgs, _ = decoded(work / "scene.mcap")
    markers = [m for m in msgs["/flexpath/markers"][0][1].markers if m.ns == "scene"]
    # The bed: a box as a triangle list (12 triangles); the lamp: a cylinder of 5 cm radius,
    # 0.9 m long, upright at (0.25, 0.45, 0.45).
    tri = [m for m in markers if m.type == 11]
    cyl = [m for m in markers if m.type == 3]
    assert len(tri) == 1 and len(tri[0].points) == 36, [len(m.points) for m in tri]
    zs = [p.z for p in tri[0].points]
    assert min(zs) == pytest.approx(-0.1) and max(zs) == pytest.approx(0.0)
    assert len(cyl) == 1
    c = cyl[0]
    assert (c.scale.x, c.scale.y, c.scale.z) == pytest.approx((0.1, 0.1, 0.9))
    assert (c.pose.position.x, c.pose.position.y, c.pose.position.z) == pytest.approx((0.25, 0.45, 0.45))
    assert all(m.header.frame_id == "panda_link0" and m.frame_locked for m in markers)


def test_rosbags_convert_makes_a_rosbag2_directory(force_run, work) -> None:
    exe = pathlib.Path(sys.executable).parent / "rosbags-convert"
    if not exe.exists():
        exe = pathlib.Path(shutil.which("rosbags-convert") or "rosbags-convert")
    out = work / "converted"
    shutil.rmtree(out, ignore_errors=True)
    r = subprocess.run([str(exe), "--src", str(force_run / "run.mcap"), "--dst", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    meta = (out / "metadata.yaml").read_text()
    assert "/joint_states" in meta and "sensor_msgs/msg/JointState" in meta
    with rosbags_highlevel.AnyReader([out], default_typestore=JAZZY) as rd:
        assert sum(1 for _ in rd.messages()) > 0
