#!/usr/bin/env python3
"""Fits enclosing capsules to the Kinova Gen3 7-DoF's collision meshes, in the frames flexpath's
built-in `gen3` uses.

Source: Kinovarobotics/ros2_kortex @1fdbef3 (BSD-3), `kortex_description/arms/gen3/7dof/`:
`urdf/gen3_macro.xacro` (its collision geometry is `meshes/<link>.dae` at each link's identity
origin) and the meshes, each as `.dae` and `.STL` of the same geometry (the two agree to
0.02 mm; every vertex of both is enclosed). The bracelet (link 7) is fitted to the union of
`bracelet_with_vision_link` and `bracelet_no_vision_link`, so the capsules cover either.

Frames: flexpath's `gen3` is Kinova's DH table (modified convention, the base flipped), whose
frame k moves with link k but is not the URDF's link frame. The script builds both chains
(the URDF's joint origins as the xacro gives them, 7 DoF, with their rounded 1.5708 and
3.1416; flexpath's DH rows), finds for each link the fixed transform from the URDF link frame
to the DH frame (at q = 0), checks it is the same at 200 random configurations (the two
chains differ by the tables' rounding: the largest spread of a mesh vertex is printed and
added to every radius of that link), and checks the DH chain's flange against `flexpath`'s
own FK when the Python package is installed. Then the fit of `fit_xarm7_capsules.py`
(the volume minimised over the axis; two capsules where they take less than 0.7 of one's
volume), its output rows `(link, radius, a, b)` for `gen3_arm_geometry()`, and per link how
far the farthest vertex lies from the surface (negative: inside). About 10 minutes.

Usage: pip install numpy scipy; scripts/fit_gen3_capsules.py MESH_DIR
  MESH_DIR holds base_link, shoulder_link, half_arm_1_link, half_arm_2_link, forearm_link,
  spherical_wrist_1_link, spherical_wrist_2_link, bracelet_with_vision_link and
  bracelet_no_vision_link, each .STL and .dae.
"""

import math
import os
import re
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fit_xarm7_capsules import fit_link, report, stl_vertices  # noqa: E402

PI = math.pi
H = PI / 2
# flexpath's built-in gen3 (crates/flexpath-core/src/robot/mod.rs): modified DH rows
# (a, alpha, d, theta offset).
DH = [
    (0.0, PI, -(0.1564 + 0.1284), 0.0),
    (0.0, H, -(0.0054 + 0.0064), PI),
    (0.0, H, -(0.2104 + 0.2104), PI),
    (0.0, H, -(0.0064 + 0.0064), PI),
    (0.0, H, -(0.2084 + 0.1059), PI),
    (0.0, H, 0.0, PI),
    (0.0, H, -(0.1059 + 0.0615), PI),
]
# gen3_macro.xacro, 7 DoF: joint_1 .. joint_7 origins (xyz, rpy), every axis z.
URDF = [
    ((0, 0, 0.15643), (3.1416, 2.7629e-18, -4.9305e-36)),
    ((0, 0.005375, -0.12838), (1.5708, 2.1343e-17, -1.1102e-16)),
    ((0, -0.21038, -0.006375), (-1.5708, 1.2326e-32, -2.9122e-16)),
    ((0, 0.006375, -0.21038), (1.5708, -6.6954e-17, -1.6653e-16)),
    ((0, -0.20843, -0.006375), (-1.5708, 2.2204e-16, -6.373e-17)),
    ((0, 0.00017505, -0.10593), (1.5708, 9.2076e-28, -8.2157e-15)),
    ((0, -0.10593, -0.00017505), (-1.5708, -5.5511e-17, 9.6396e-17)),
]
LIMITS = [PI, 2.24, PI, 2.57, PI, 2.09, PI]
MESHES = [
    ["base_link"],
    ["shoulder_link"],
    ["half_arm_1_link"],
    ["half_arm_2_link"],
    ["forearm_link"],
    ["spherical_wrist_1_link"],
    ["spherical_wrist_2_link"],
    ["bracelet_with_vision_link", "bracelet_no_vision_link"],
]


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def trans(x, y, z):
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def rpy(r, p, y):
    cr, sr, cp, sp, cy, sy = (math.cos(r), math.sin(r), math.cos(p), math.sin(p),
                              math.cos(y), math.sin(y))
    m = np.eye(4)
    m[:3, :3] = [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                 [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                 [-sp, cp * sr, cp * cr]]
    return m


def dh_frames(q):
    """Base-from-frame k, k = 0..7 (modified DH: RotX(alpha) TransX(a) RotZ(q + off) TransZ(d))."""
    t, out = np.eye(4), [np.eye(4)]
    for (a, alpha, d, off), qk in zip(DH, q):
        t = t @ rx(alpha) @ trans(a, 0, 0) @ rz(qk + off) @ trans(0, 0, d)
        out.append(t)
    return out


def urdf_frames(q):
    t, out = np.eye(4), [np.eye(4)]
    for (xyz, r), qk in zip(URDF, q):
        t = t @ trans(*xyz) @ rpy(*r) @ rz(qk)
        out.append(t)
    return out


def dae_vertices(path):
    text = open(path).read()
    if '<unit name="meter" meter="1"/>' not in text:
        raise SystemExit(f"{path}: not in metres")
    arrays = re.findall(r'<float_array[^>]*id="([^"]*positions[^"]*)"[^>]*>([^<]*)</float_array>', text)
    if not arrays:
        raise SystemExit(f"{path}: no positions")
    return np.vstack([np.array(a.split(), float).reshape(-1, 3) for _, a in arrays])


def main():
    mesh_dir = sys.argv[1]
    rng = np.random.default_rng(7)
    qs = [np.zeros(7)] + [rng.uniform(-np.array(LIMITS), LIMITS) for _ in range(200)]
    dh0, ur0 = dh_frames(qs[0]), urdf_frames(qs[0])
    fixed = [np.linalg.inv(dh0[k]) @ ur0[k] for k in range(8)]
    try:
        import flexpath

        robot = flexpath.Robot("gen3")
        worst = 0.0
        for q in qs[1:21]:
            # Robot.fk is the flange's pose: DH frame 7.
            want = dh_frames(q)[7]
            worst = max(worst, np.abs(robot.fk(list(q)) - want).max())
        print(f"the DH chain against flexpath's own FK (flange): largest difference {worst:.1e}")
        if worst > 1e-9:
            raise SystemExit("the DH chain here is not flexpath's gen3")
    except ImportError:
        print("(the flexpath Python package is not installed: its FK is not compared)")
    for k, names in enumerate(MESHES):
        pts = np.vstack(
            [stl_vertices(f"{mesh_dir}/{n}.STL") for n in names]
            + [dae_vertices(f"{mesh_dir}/{n}.dae") for n in names]
        )
        pts = np.unique(np.round(pts, 9), axis=0)
        homog = np.hstack([pts, np.ones((len(pts), 1))])
        local = (fixed[k] @ homog.T).T[:, :3]
        # The same body placed by the two chains at other configurations: the spread.
        spread = 0.0
        for q in qs[1:]:
            x = np.linalg.inv(dh_frames(q)[k]) @ urdf_frames(q)[k]
            spread = max(spread, np.abs(((x @ homog.T).T[:, :3] - local)).max() * math.sqrt(3))
        caps = []
        for r, a, b in fit_link(local):
            a4, b4 = np.round(a, 4), np.round(b, 4)
            slack = max(np.abs(a4 - a).max(), np.abs(b4 - b).max()) * math.sqrt(3)
            caps.append((math.ceil((r + slack + spread) * 1e4) / 1e4, a4, b4))
        out = report(
            k,
            f"{'+'.join(names)}, {len(pts)} vertices, chains' spread {spread * 1e3:.3f} mm",
            local,
            caps,
        )
        if out > -spread + 1e-9:
            raise SystemExit(f"link {k}: a vertex lies outside by {out:.2e} m")


if __name__ == "__main__":
    main()
