#!/usr/bin/env python3
"""Writes a torso as a closed triangle mesh (binary STL) and two scene files around it.

    scripts/torso_mesh.py OUT_DIR [--triangles N] [--patient]

OUT_DIR/torso.stl is the torso of examples/bed_torso_lamp.toml as one smooth body: an
elliptic cross-section (half width A = 0.17 m across x, height B = 0.21 m above the bed top,
flat underneath) swept along y from -0.30 to 0.30 m, narrowing to 90 % over the pelvis, with
flat end caps; about N triangles (default 100 000). OUT_DIR/mesh.toml is the bed, that torso
and the lamp; OUT_DIR/box.toml the same scene with the torso's bounding box instead (the
"box version" of BENCHMARKS.md "Meshes in scenes"). Robot base frame, metres.

With --patient, the torso is the one of examples/patient/scene.toml (the demo's patient scan;
its bed top at z = -0.10 m) with `touch = true`, and the two scenes are that
scene's other objects (bed, head, arms, lamp, monitor) with the torso as the mesh or as its box.
"""
import math
import os
import struct
import sys

BED_TOP, CX = -0.21, 0.60
A, B = 0.17, 0.21
Y0, Y1 = -0.30, 0.30


def scale(y):
    return 0.95 + 0.05 * math.tanh((y + 0.16) / 0.02)


def torso(n_triangles):
    # 2 * arc * (rings - 1) side triangles + 2 * arc cap triangles.
    arc = max(8, int(round(math.sqrt(n_triangles * 1.25 / 2))))
    rings = max(2, int(round(n_triangles / (2 * arc))) )
    verts, tris = [], []
    for r in range(rings):
        y = Y0 + (Y1 - Y0) * r / (rings - 1)
        s = scale(y)
        for k in range(arc):
            # k = 0 .. arc-1 around the half ellipse; the last edge (arc-1 -> 0) is the flat
            # bottom on the bed.
            phi = -math.pi / 2 + math.pi * k / (arc - 1)
            verts.append((CX + A * s * math.sin(phi), y, BED_TOP + B * s * math.cos(phi)))
    at = lambda r, k: r * arc + k % arc
    for r in range(rings - 1):
        for k in range(arc):
            a, b, c, d = at(r, k), at(r, k + 1), at(r + 1, k + 1), at(r + 1, k)
            tris += [(a, b, c), (a, c, d)]
    for r, flip in [(0, False), (rings - 1, True)]:
        y = verts[at(r, 0)][1]
        verts.append((CX, y, BED_TOP + 0.5 * B * scale(y)))
        c = len(verts) - 1
        for k in range(arc):
            t = (c, at(r, k + 1), at(r, k))
            tris.append(t[::-1] if flip else t)
    return verts, tris


def write_stl(path, verts, tris):
    with open(path, "wb") as f:
        f.write(b"flexpath torso (scripts/torso_mesh.py)".ljust(80, b" "))
        f.write(struct.pack("<I", len(tris)))
        for t in tris:
            f.write(struct.pack("<3f", 0.0, 0.0, 0.0))
            for i in t:
                f.write(struct.pack("<3f", *verts[i]))
            f.write(b"\0\0")


BED = """[[object]]
name = "bed"
shape = "box"
center = [0.6, 0.0, -0.260]
half_extents = [0.35, 0.9, 0.05]
"""
LAMP = """[[object]]
name = "lamp"
shape = "cylinder"
center = [0.25, 0.45, 0.45]
axis = [0.0, 0.0, 1.0]
half_length = 0.45
radius = 0.05
"""


def patient_others():
    """The demo's patient scene without its four convex torso pieces."""
    here = os.path.dirname(os.path.abspath(__file__))
    text = open(os.path.join(here, "..", "examples", "patient", "scene.toml")).read()
    blocks = text.split("[[object]]")[1:]
    torso = ("chest", "upper abdomen", "lower abdomen", "pelvis")
    keep = [b for b in blocks if not any(f'name = "{n}"' in b for n in torso)]
    return ["[[object]]" + b.rstrip() + "\n" for b in keep]


def main():
    global BED_TOP, CX, BED, LAMP
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    out = sys.argv[1]
    touch = ""
    if "--patient" in sys.argv:
        BED_TOP, CX = -0.10, 0.50
        others = patient_others()
        BED, LAMP = others[0], "\n".join(others[1:])
        touch = "touch = true\n"
    n = int(sys.argv[sys.argv.index("--triangles") + 1]) if "--triangles" in sys.argv else 100_000
    os.makedirs(out, exist_ok=True)
    verts, tris = torso(n)
    write_stl(os.path.join(out, "torso.stl"), verts, tris)
    head = "# Written by scripts/torso_mesh.py: the scene with the torso {}.\n\n"
    with open(os.path.join(out, "mesh.toml"), "w") as f:
        f.write(head.format(f"as a mesh of {len(tris)} triangles") + BED + "\n")
        f.write('[[object]]\nname = "torso"\nshape = "mesh"\nfile = "torso.stl"\n' + touch + "\n" + LAMP)
    xs = [v[0] for v in verts]
    zs = [v[2] for v in verts]
    c = [(min(xs) + max(xs)) / 2, 0.0, (min(zs) + max(zs)) / 2]
    h = [(max(xs) - min(xs)) / 2, (Y1 - Y0) / 2, (max(zs) - min(zs)) / 2]
    with open(os.path.join(out, "box.toml"), "w") as f:
        f.write(head.format("as its bounding box") + BED + "\n")
        f.write('[[object]]\nname = "torso"\nshape = "box"\n'
                f"center = [{c[0]:.4f}, {c[1]:.4f}, {c[2]:.4f}]\n"
                f"half_extents = [{h[0]:.4f}, {h[1]:.4f}, {h[2]:.4f}]\n" + touch + "\n" + LAMP)
    print(f"{out}/torso.stl: {len(tris)} triangles, {len(verts)} vertices")


if __name__ == "__main__":
    main()
