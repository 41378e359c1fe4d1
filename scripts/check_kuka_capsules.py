#!/usr/bin/env python3
"""Checks that flexpath's KUKA LBR capsules enclose lbr-stack's collision meshes.

The meshes are lbr-stack lbr_fri_ros2_stack's `lbr_description/meshes/<arm>/collision/
link_{0..7}.stl` (binary STL). Their URDF places each collision mesh at minus its link's q = 0
origin, so the vertices are base coordinates of the arm at q = 0. The capsules come from
`flexpath robot --robot <arm> --format json` (the frames the checker uses: joint k's axis as
z), placed at q = 0 by this script's own forward kinematics of the standard DH rows. Prints,
per arm and link, the number of vertices and how far the farthest one lies outside its
capsule (negative: inside); exits 1 if any vertex is outside by more than 1e-6 m.

Usage: scripts/check_kuka_capsules.py MESH_ROOT [FLEXPATH_BINARY]
  MESH_ROOT holds <arm>/collision/link_<k>.stl (lbr_description/meshes of lbr_fri_ros2_stack).
"""

import json
import math
import struct
import subprocess
import sys


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def rz_tz(theta, d):
    c, s = math.cos(theta), math.sin(theta)
    return [[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, d], [0, 0, 0, 1]]


def tx_rx(a, alpha):
    c, s = math.cos(alpha), math.sin(alpha)
    return [[1, 0, 0, a], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]]


def checker_frames(dh, q):
    """Frame k (1..7): the standard product up to joint k-1, then Rz(q_k) Tz(d_k)."""
    t = [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)]
    frames = [t]
    for row, qk in zip(dh, q):
        f = matmul(t, rz_tz(qk + row["theta_offset_rad"], row["d_m"]))
        frames.append(f)
        t = matmul(f, tx_rx(row["a_m"], row["alpha_rad"]))
    return frames


def apply(f, p):
    return [sum(f[i][k] * p[k] for k in range(3)) + f[i][3] for i in range(3)]


def stl_vertices(path):
    data = open(path, "rb").read()
    (n,) = struct.unpack_from("<I", data, 80)
    if 84 + 50 * n != len(data):
        raise SystemExit(f"{path}: not a binary STL ({len(data)} bytes for {n} triangles)")
    vs = set()
    for t in range(n):
        o = 84 + 50 * t + 12
        for v in range(3):
            vs.add(struct.unpack_from("<3f", data, o + 12 * v))
    return vs


def outside(p, a, b, r):
    ab = [b[i] - a[i] for i in range(3)]
    ap = [p[i] - a[i] for i in range(3)]
    L2 = sum(x * x for x in ab)
    u = 0.0 if L2 == 0 else max(0.0, min(1.0, sum(ap[i] * ab[i] for i in range(3)) / L2))
    c = [a[i] + u * ab[i] for i in range(3)]
    return math.dist(p, c) - r


def main():
    root = sys.argv[1]
    exe = sys.argv[2] if len(sys.argv) > 2 else "target/release/flexpath"
    worst = -math.inf
    for arm in ["iiwa7", "iiwa14", "med7", "med14"]:
        spec = json.loads(subprocess.check_output([exe, "robot", "--robot", arm, "--format", "json"]))
        assert spec["dh_convention"] == "standard"
        frames = checker_frames(spec["dh"], [0.0] * 7)
        for cap in spec["geometry"]["capsules"]:
            k = cap["link"]
            f = frames[k]
            a, b = apply(f, cap["a_m"]), apply(f, cap["b_m"])
            verts = stl_vertices(f"{root}/{arm}/collision/link_{k}.stl")
            excess = max(outside(v, a, b, cap["radius_m"]) for v in verts)
            worst = max(worst, excess)
            print(f"{arm} link {k}: {len(verts)} vertices, farthest {excess * 1e3:+.3f} mm "
                  f"from the capsule surface (r {cap['radius_m']} m)")
    print(f"worst: {worst * 1e3:+.3f} mm")
    sys.exit(1 if worst > 1e-6 else 0)


if __name__ == "__main__":
    main()
