#!/usr/bin/env bash
# Meshes in scenes (BENCHMARKS.md "Meshes in scenes"): the headline plan H (paper circle, 720
# q7 samples) with a bed, a lamp and a torso, once as a closed STL mesh (50 000 and 100 000
# triangles, scripts/torso_mesh.py) and once as the torso's bounding box, alternating, twice
# each; the demo's patient scan the same way (its four convex torso pieces, the torso's box, the
# torso as a mesh the probe tip may touch: scripts/torso_mesh.py --patient); then `verify` on
# the H plans and a simulated run of the mesh plans with their clearance guard.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p flexpath-cli
bin=target/release/flexpath
out=${1:-target/bench-mesh}
mkdir -p "$out"
row() { # label, scene, plan file, then more plan arguments (default: H)
  local label=$1 scene=$2 plan=$3; shift 3
  local args=("$@"); [ ${#args[@]} -gt 0 ] || args=(--q7-samples 720)
  "$bin" plan "${args[@]}" --scene "$scene" --json -o "$plan" > "$out/s.json"
  python3 - "$label" "$out/s.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[2])); st = s["stats"]
print(f"| {sys.argv[1]} | {s['d']} | {st['total_s']:.2f} | {st['ik_s']:.2f} | {st['dp_s']:.2f} | "
      f"{st['edges_full']} | {s['plan_file_bytes'] / 2**20:.1f} |")
PY
}
echo "| H with the scene | d | total s | IK + distances s | DP s | edges needing the full certificate | file MiB |"
echo "|---|---|---|---|---|---|---|"
for n in 50000 100000; do
  python3 scripts/torso_mesh.py "$out/t$n" --triangles "$n" > /dev/null
  for rep in 1 2; do
    row "torso as its bounding box" "$out/t$n/box.toml" "$out/t$n/box.fxp"
    row "torso as a mesh of $n triangles" "$out/t$n/mesh.toml" "$out/t$n/mesh.fxp"
  done
done
P=(--robot examples/patient/robot_probe.toml --path examples/patient/scan.json --q7-samples 360 --offset-range=-0.015,0.015)
python3 scripts/torso_mesh.py "$out/patient" --patient > /dev/null
for rep in 1 2; do
  row "patient scan, torso as four convex pieces" examples/patient/scene.toml "$out/patient/convex.fxp" "${P[@]}"
  row "patient scan, torso as its bounding box" "$out/patient/box.toml" "$out/patient/box.fxp" "${P[@]}"
  row "patient scan, torso as a mesh of 100000 triangles" "$out/patient/mesh.toml" "$out/patient/mesh.fxp" "${P[@]}"
done
for f in box mesh; do
  /usr/bin/time -f "verify $f (100 000 triangles): %e s, %M KiB peak" "$bin" verify "$out/t100000/$f.fxp" 2>&1 | tail -3
done
sim() { # label, plan, scene, offsets
  "$bin" simulate "$2" --scene "$3" --offsets "$4" --seed 2 --no-plots -o "$out/sim" > /dev/null
  python3 - "$1" "$out/sim/summary.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[2])); c = s["clearance"]
print(f"simulate {sys.argv[1]}: {s['stop']['reason']}; closest command "
      f"{c['min_scene_m'] * 1e3:.1f} mm from the scene, certified margin "
      f"{c['certified_margin_m'] * 1e3:.1f} mm")
PY
}
sim "H, mesh, random offsets" "$out/t100000/mesh.fxp" "$out/t100000/mesh.toml" random
sim "patient scan, mesh, sine (breathing) offsets" "$out/patient/mesh.fxp" "$out/patient/mesh.toml" sine
sim "patient scan, mesh, random offsets" "$out/patient/mesh.fxp" "$out/patient/mesh.toml" random
