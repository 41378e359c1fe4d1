#!/usr/bin/env python3
"""Writes examples/patient/scene.toml: a patient lying on a bed in front of the arm.

The torso is four convex pieces, each the hull of an elliptic cross-section (half width
A = 0.17 m across x, height B = 0.21 m above the bed top) swept along y; the probe tip may
touch them (touch = true). The head, the arms, the bed, a lamp and a monitor beside the
robot may not be touched by anything. Robot base frame, metres.
"""
import math
import sys

BED_TOP = -0.10
CX = 0.50
A, B = 0.17, 0.21
PIECES = [("chest", 0.12, 0.30, 1.0), ("upper abdomen", -0.02, 0.12, 1.0),
          ("lower abdomen", -0.16, -0.02, 1.0), ("pelvis", -0.30, -0.16, 0.9)]


def section(scale):
    for k in range(9):
        phi = -math.pi / 2 + math.pi * k / 8
        yield CX + A * scale * math.sin(phi), BED_TOP + B * scale * math.cos(phi)


def obj(name, shape, **fields):
    out = ["[[object]]", f'name = "{name}"', f'shape = "{shape}"']
    for k, v in fields.items():
        out.append(f"{k} = {v}")
    return "\n".join(out) + "\n"


def main(path):
    parts = ["# A patient on a bed in front of the arm (robot base frame, metres); written by",
             "# scripts/patient_scene.py. The torso is four convex pieces that the probe tip may",
             "# touch; the head, the arms, the bed, a lamp and a monitor may not be touched.", ""]
    parts.append(obj("bed", "box", center=f"[{CX}, 0.0, {BED_TOP - 0.05:.3f}]",
                     half_extents="[0.35, 0.9, 0.05]"))
    for name, y0, y1, s in PIECES:
        pts = []
        for x, z in section(s):
            pts += [f"[{x:.4f}, {y0:.3f}, {z:.4f}]", f"[{x:.4f}, {y1:.3f}, {z:.4f}]"]
        parts.append(obj(name, "convex", touch="true", points="[" + ", ".join(pts) + "]"))
    parts.append(obj("head", "sphere", center=f"[{CX}, 0.45, -0.02]", radius="0.1"))
    for side, x in [("left arm", CX + 0.24), ("right arm", CX - 0.24)]:
        parts.append(obj(side, "capsule", a=f"[{x:.3f}, -0.25, -0.05]",
                         b=f"[{x:.3f}, 0.25, -0.05]", radius="0.045"))
    parts.append(obj("lamp", "cylinder", center="[0.05, 0.5, 0.45]", axis="[0.0, 0.0, 1.0]",
                     half_length="0.45", radius="0.04"))
    parts.append(obj("monitor", "box", center="[0.12, -0.32, 0.62]",
                     half_extents="[0.12, 0.06, 0.10]"))
    with open(path, "w") as f:
        f.write("\n".join(parts))


def bench(path):
    """The benchmark scene of BENCHMARKS.md for the paper circle: a bed, a torso of four
    convex pieces under the circle (its top 8 cm below the flange's lowest point), and a lamp
    beside the arm."""
    global BED_TOP, CX
    BED_TOP, CX = -0.21, 0.60
    parts = ["# The benchmark scene for the paper circle (BENCHMARKS.md; written by",
             "# scripts/patient_scene.py --bench): a bed, a torso of four convex pieces under the",
             "# circle, and a lamp beside the arm. Robot base frame, metres.", ""]
    parts.append(obj("bed", "box", center=f"[{CX}, 0.0, {BED_TOP - 0.05:.3f}]",
                     half_extents="[0.35, 0.9, 0.05]"))
    for name, y0, y1, s in PIECES:
        pts = []
        for x, z in section(s):
            pts += [f"[{x:.4f}, {y0:.3f}, {z:.4f}]", f"[{x:.4f}, {y1:.3f}, {z:.4f}]"]
        parts.append(obj(name, "convex", points="[" + ", ".join(pts) + "]"))
    parts.append(obj("lamp", "cylinder", center="[0.25, 0.45, 0.45]", axis="[0.0, 0.0, 1.0]",
                     half_length="0.45", radius="0.05"))
    with open(path, "w") as f:
        f.write("\n".join(parts))


if __name__ == "__main__":
    if sys.argv[1:2] == ["--bench"]:
        bench(sys.argv[2] if len(sys.argv) > 2 else "examples/bed_torso_lamp.toml")
    else:
        main(sys.argv[1] if len(sys.argv) > 1 else "examples/patient/scene.toml")
