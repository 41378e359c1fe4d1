#!/usr/bin/env python3
"""Independent check of a run of the paper circle: recomputes, from the CSV alone and with its
own forward kinematics (the Panda's modified DH table, written out here, not flexpath's code),
what the motion-quality goals are about.

- the largest distance of the commanded flange from the offset path over the whole run: the
  paper circle (centre (0.6, 0), radius 0.1 m, height 0.1 m) shifted along its normal
  (0, 0, -1) by the run's requested offset at that cycle (column offset_m) -- a geometric
  distance (to the circle), which needs no path time and no interpolation of flexpath's;
- the p99 over the run of max_j |qdd_j| / limit and max_j |qddd_j| / limit, from backward
  differences of the commanded positions at 1 ms (starting from rest at the first row);
- the same after the start ramp (path rate 1), and the sign changes per second of each joint's
  acceleration there (values below 0.1 % of the limit count as zero);
- the run's duration (first moving cycle to rest) and, for a stop, the time from the request to
  rest and the largest distance from the path meanwhile.

Usage: motion_check.py sim.csv [--robot panda|fr3] [--stop-at SECONDS] [--json]
Needs only the Python standard library.
"""

import csv
import json
import math
import sys

# Modified (Craig) DH: (a, alpha, d) per joint, then the flange's d.
DH = [
    (0.0, 0.0, 0.333),
    (0.0, -math.pi / 2, 0.0),
    (0.0, math.pi / 2, 0.316),
    (0.0825, math.pi / 2, 0.0),
    (-0.0825, -math.pi / 2, 0.384),
    (0.0, math.pi / 2, 0.0),
    (0.088, math.pi / 2, 0.0),
]
FLANGE_D = 0.107
LIMITS = {
    "panda": {
        "qdd": [15, 7.5, 10, 12.5, 15, 20, 20],
        "qddd": [7500, 3750, 5000, 6250, 7500, 10000, 10000],
    },
    "fr3": {"qdd": [10] * 7, "qddd": [5000] * 7},
}


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def dh(a, alpha, d, theta):
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
    # RotX(alpha) TransX(a) RotZ(theta) TransZ(d)
    return [
        [ct, -st, 0.0, a],
        [st * ca, ct * ca, -sa, -d * sa],
        [st * sa, ct * sa, ca, d * ca],
        [0.0, 0.0, 0.0, 1.0],
    ]


def flange_position(q):
    t = [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)]
    for (a, alpha, d), qi in zip(DH, q):
        t = matmul(t, dh(a, alpha, d, qi))
    t = matmul(t, dh(0.0, 0.0, FLANGE_D, 0.0))
    return t[0][3], t[1][3], t[2][3]


def distance_from_circle(p, offset_m):
    """Distance from p to the paper circle shifted by offset_m along (0, 0, -1)."""
    x, y, z = p
    radial = math.hypot(x - 0.6, y) - 0.1
    return math.hypot(radial, z - (0.1 - offset_m))


def p99(values):
    if not values:
        return 0.0
    v = sorted(values)
    return v[round((len(v) - 1) * 0.99)]


def main(argv):
    args = argv[1:]
    robot = "panda"
    stop_at = None
    as_json = False
    files = []
    i = 0
    while i < len(args):
        if args[i] == "--robot":
            robot = args[i + 1]
            i += 2
        elif args[i] == "--stop-at":
            stop_at = float(args[i + 1])
            i += 2
        elif args[i] == "--json":
            as_json = True
            i += 1
        else:
            files.append(args[i])
            i += 1
    if len(files) != 1:
        sys.exit(__doc__)
    lim = LIMITS[robot]
    rows = list(csv.DictReader(open(files[0])))
    q = [[float(r[f"q{j}"]) for j in range(1, 8)] for r in rows]
    t = [float(r["t"]) for r in rows]
    rate = [float(r["rate"]) for r in rows]
    offset = [float(r["offset_m"]) for r in rows]
    h = 1e-3
    # Backward differences, from rest at the first row's position.
    qs = [q[0], q[0], q[0]] + q
    qdd_r, qddd_r, qdd_steady, qddd_steady = [], [], [], []
    qdd_all = []
    for k in range(3, len(qs)):
        a = [(qs[k][j] - 2 * qs[k - 1][j] + qs[k - 2][j]) / h**2 for j in range(7)]
        jk = [
            (qs[k][j] - 3 * qs[k - 1][j] + 3 * qs[k - 2][j] - qs[k - 3][j]) / h**3
            for j in range(7)
        ]
        ra = max(abs(a[j]) / lim["qdd"][j] for j in range(7))
        rj = max(abs(jk[j]) / lim["qddd"][j] for j in range(7))
        qdd_r.append(ra)
        qddd_r.append(rj)
        qdd_all.append(a)
        if rate[k - 3] >= 1.0 - 1e-12:
            qdd_steady.append(ra)
            qddd_steady.append(rj)
    dist = [distance_from_circle(flange_position(qk), y) for qk, y in zip(q, offset)]
    steady_idx = [k for k in range(len(rows)) if rate[k] >= 1.0 - 1e-12]
    changes = []
    for j in range(7):
        last, n = 0.0, 0
        for k in steady_idx:
            v = qdd_all[k][j]
            if abs(v) < 1e-3 * lim["qdd"][j]:
                continue
            s = math.copysign(1.0, v)
            if last != 0.0 and s != last:
                n += 1
            last = s
        changes.append(n / max(len(steady_idx) * h, 1e-9))
    moving = next((k for k in range(1, len(q)) if q[k] != q[k - 1]), 0)
    out = {
        "rows": len(rows),
        "max_path_distance_m": max(dist),
        "qdd_p99": p99(qdd_r),
        "qddd_p99": p99(qddd_r),
        "steady_qdd_p99": p99(qdd_steady),
        "steady_qddd_p99": p99(qddd_steady),
        "steady_qdd_sign_changes_per_s": [round(c, 1) for c in changes],
        "duration_s": t[-1] - (t[moving] - h),
    }
    if stop_at is not None:
        during = [d for tk, d in zip(t, dist) if tk >= stop_at]
        out["stop_time_to_rest_s"] = t[-1] - stop_at
        out["stop_max_path_distance_m"] = max(during) if during else 0.0
    if as_json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")


if __name__ == "__main__":
    main(sys.argv)
