#!/usr/bin/env python3
"""Fits one enclosing capsule per link of the UFACTORY xArm7 to its URDF's collision meshes.

The meshes are example-robot-data's `robots/xarm_description/meshes/xarm7/visual/
{link_base,link1..link7}.stl` (binary STL, metres), which its `xarm7.urdf` uses as collision
geometry at the identity origin of each link. Each URDF link frame k is the modified DH frame
k of flexpath's built-in xArm7 (the script checks this: every joint origin of the URDF against
the DH row, to the URDF's rounding of pi/2 to 1.5708), so the vertices are already in the
frames flexpath's capsules use (joint k's axis as z).

Fit (as ARMS-MORE.md section 1.5 does for the KUKA arms): over the convex hull's vertices, for
a given axis direction and axis line the smallest radius and segment that enclose every
vertex have a closed form; the volume is minimised over the axis (direction and line) and the
radius by Nelder-Mead from the principal axes and the link frame's axes. Where two capsules
(the vertices split by a plane across one of the link frame's axes, the parts overlapping by
5 mm) take less than 0.7 of one's volume, the link gets two (an L-shaped link). Printed: per
capsule the row of flexpath's table `(link, radius, a, b)` (rounded outward: the radius is
rounded up to 0.1 mm after adding the rounding of the ends), and per link how far the farthest
vertex lies from the surface of its capsules (negative: inside). About 10 minutes.

Usage: pip install numpy scipy; scripts/fit_xarm7_capsules.py MESH_DIR [URDF]
  MESH_DIR holds link_base.stl and link1.stl .. link7.stl.
"""

import math
import re
import struct
import sys

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import ConvexHull

DH = [  # a, alpha, d (modified DH), flexpath's built-in xarm7
    (0.0, 0.0, 0.267),
    (0.0, -math.pi / 2, 0.0),
    (0.0, math.pi / 2, 0.293),
    (0.0525, math.pi / 2, 0.0),
    (0.0775, math.pi / 2, 0.3425),
    (0.0, math.pi / 2, 0.0),
    (0.076, -math.pi / 2, 0.097),
]


def stl_vertices(path):
    data = open(path, "rb").read()
    (n,) = struct.unpack_from("<I", data, 80)
    if 84 + 50 * n != len(data):
        raise SystemExit(f"{path}: not a binary STL ({len(data)} bytes for {n} triangles)")
    v = np.frombuffer(data, dtype=np.uint8, offset=84).reshape(n, 50)[:, 12:48]
    pts = np.frombuffer(v.tobytes(), dtype="<f4").reshape(-1, 3).astype(np.float64)
    return np.unique(pts, axis=0)


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def check_urdf(urdf):
    """Every revolute joint's origin equals the DH row's RotX(alpha) TransX(a) TransZ(d)."""
    text = open(urdf).read()
    worst = 0.0
    for k, (a, alpha, d) in enumerate(DH, start=1):
        m = re.search(
            rf'<joint name="joint{k}" type="revolute">\s*<origin rpy="([^"]+)" xyz="([^"]+)"', text
        )
        rpy = [float(x) for x in m.group(1).split()]
        xyz = np.array([float(x) for x in m.group(2).split()])
        assert rpy[1] == 0 and rpy[2] == 0, rpy
        want = np.array([a, 0, 0]) + rot_x(alpha) @ np.array([0, 0, d])
        worst = max(worst, np.abs(xyz - want).max(), abs(rpy[0] - alpha))
    print(f"URDF joint origins vs the DH rows: largest difference {worst:.2e} (1.5708 vs pi/2)")


def direction(th, ph):
    return np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)])


def basis(u):
    t = np.array([1.0, 0, 0]) if abs(u[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(u, t)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u, e1)


def capsule_for(pts, u, c, r):
    """The segment along u through c (perpendicular offset) with radius r enclosing pts."""
    e1, e2 = basis(u)
    rel = pts - (c[0] * e1 + c[1] * e2)
    t = rel @ u
    rho2 = np.sum(rel * rel, axis=1) - t * t
    r = max(r, math.sqrt(max(rho2.max(), 0.0)))
    s = np.sqrt(np.maximum(r * r - rho2, 0.0))
    t1 = np.max(t - s)
    t0 = np.min(t + s)
    if t0 > t1:
        t0 = t1 = 0.5 * (t0 + t1)
    base = c[0] * e1 + c[1] * e2
    return r, base + t0 * u, base + t1 * u


def volume(r, a, b):
    return math.pi * r * r * np.linalg.norm(b - a) + 4.0 / 3.0 * math.pi * r**3


def outside(pts, r, a, b):
    ab = b - a
    L2 = ab @ ab
    t = np.clip(((pts - a) @ ab) / L2, 0, 1) if L2 > 0 else np.zeros(len(pts))
    d = np.linalg.norm(pts - (a + t[:, None] * ab), axis=1)
    return (d - r).max()


def fit(pts, starts=3, maxfev=40000):
    hull = pts[ConvexHull(pts).vertices]
    centre = 0.5 * (hull.min(axis=0) + hull.max(axis=0))
    w, v = np.linalg.eigh(np.cov((hull - centre).T))
    best = None
    # Starts: the principal axes and the link frame's axes (the links are tubes along them).
    dirs = [v[:, k] for k in range(3)] + [np.eye(3)[k] for k in range(3)]
    for k, u0 in enumerate(dirs):
        th0, ph0 = math.acos(np.clip(u0[2], -1, 1)), math.atan2(u0[1], u0[0])
        e1, e2 = basis(u0)
        c0 = [centre @ e1, centre @ e2]
        for r_scale in (1.0, 0.8, 0.6)[:starts]:
            r0 = 0.0 if r_scale == 1.0 else r_scale * np.sqrt(w[(k + 1) % 3] + w[(k + 2) % 3]) * 1.25

            def f(x):
                u = direction(x[0], x[1])
                r, a, b = capsule_for(hull, u, x[2:4], abs(x[4]))
                return volume(r, a, b)

            # c is expressed in the basis of u, which moves with u: keep it in the start's
            # basis by refitting the base point from the centre each evaluation instead.
            def g(x):
                u = direction(x[0], x[1])
                e1u, e2u = basis(u)
                p = centre + x[2] * e1 + x[3] * e2
                r, a, b = capsule_for(hull, u, [p @ e1u, p @ e2u], abs(x[4]))
                return volume(r, a, b)

            res = minimize(
                g,
                [th0, ph0, 0.0, 0.0, r0],
                method="Nelder-Mead",
                options={"xatol": 1e-7, "fatol": 1e-12, "maxiter": maxfev, "maxfev": maxfev},
            )
            x = res.x
            u = direction(x[0], x[1])
            e1u, e2u = basis(u)
            p = centre + x[2] * e1 + x[3] * e2
            cap = capsule_for(hull, u, [p @ e1u, p @ e2u], abs(x[4]))
            vol = volume(*cap)
            if best is None or vol < best[0]:
                best = (vol, cap)
    return best[1]


def fit_link(pts):
    """One capsule, or two where two fit the link in less than 0.7 of one's volume (an
    L-shaped link): the vertices split by a plane across one of the link frame's axes."""
    one = fit(pts, starts=2)
    best = (volume(*one), [one])
    # The links are built along their frames' axes: cut across each of them.
    for k in range(3):
        t = pts[:, k]
        for q in (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8):
            cut = np.quantile(t, q)
            # Each part keeps the vertices within 5 mm of the cut, so the parts overlap.
            parts = [pts[t <= cut + 0.005], pts[t >= cut - 0.005]]
            if min(len(p) for p in parts) < 10:
                continue
            caps = [fit(p, starts=1, maxfev=3000) for p in parts]
            vol = sum(volume(*c) for c in caps)
            if vol < 0.7 * best[0] and (len(best[1]) == 1 or vol < best[0]):
                best = (vol, caps)
    return best[1]


def report(k, label, pts, caps):
    """Prints the table rows of link `k`'s capsules and how far its farthest vertex lies from
    their surface (negative: every vertex inside one of them); returns that distance."""
    dist = np.min(
        [
            np.linalg.norm(
                pts
                - (a + np.clip(((pts - a) @ (b - a)) / max((b - a) @ (b - a), 1e-18), 0, 1)[:, None] * (b - a)),
                axis=1,
            )
            - r
            for r, a, b in caps
        ],
        axis=0,
    )
    out = dist.max()
    fmt = lambda p: "[" + ", ".join(f"{x:.4f}" for x in p + 0.0) + "]"
    for r, a, b in caps:
        print(f"    ({k}, {r:.4f}, {fmt(a)}, {fmt(b)}),")
    print(
        f"link {k} ({label}, {len(caps)} capsule(s), volume "
        f"{sum(volume(*c) for c in caps) * 1e6:.0f} cm^3): farthest vertex {out:+.2e} m from the surface"
    )
    return out


def main():
    mesh_dir = sys.argv[1]
    if len(sys.argv) > 2:
        check_urdf(sys.argv[2])
    names = ["link_base"] + [f"link{k}" for k in range(1, 8)]
    for k, name in enumerate(names):
        pts = stl_vertices(f"{mesh_dir}/{name}.stl")
        caps = []
        for r, a, b in fit_link(pts):
            a4, b4 = np.round(a, 4), np.round(b, 4)
            slack = max(np.abs(a4 - a).max(), np.abs(b4 - b).max())
            caps.append((math.ceil((r + slack) * 1e4) / 1e4, a4, b4))
        out = report(k, f"{name}, {len(pts)} vertices", pts, caps)
        if out > 1e-9:
            raise SystemExit(f"link {k}: a vertex lies outside by {out:.2e} m")


if __name__ == "__main__":
    main()
