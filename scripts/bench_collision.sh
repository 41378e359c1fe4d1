#!/usr/bin/env bash
# Collision-aware planning, side by side in one run (BENCHMARKS.md "Collision checking"):
# the headline plan H (paper circle, 720 q7 samples) without collision checking, with
# self-collision only (the default), and with the scene examples/bed_torso_lamp.toml (a bed, a
# torso of four convex pieces, a lamp); then the patient scan of `flexpath demo` without and
# with its scene; and the verifier on the scene plans.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p flexpath-cli
bin=target/release/flexpath
out=${1:-target/bench-collision}
mkdir -p "$out"
row() { # label, then plan arguments
  local label=$1; shift
  "$bin" plan "$@" --json -o "$out/p.fxp" > "$out/s.json"
  python3 - "$label" "$out/s.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[2])); st = s["stats"]
print(f"| {sys.argv[1]} | {s['d']} | {st['total_s']:.2f} | {st['ik_s']:.2f} | {st['dp_s']:.2f} | "
      f"{st['forward_s']:.2f} | {st['nodes_built']} | {st['edges_full']} ({st['edge_full_s']:.2f} s) | "
      f"{s['plan_file_bytes'] / 2**20:.1f} |")
PY
}
echo "| plan | d | total s | IK + distances s | DP s | forward s | nodes built | edges needing the full certificate | file MiB |"
echo "|---|---|---|---|---|---|---|---|---|"
row "H, no collision checking" --q7-samples 720 --no-self-collision
row "H, self-collision (default)" --q7-samples 720
row "H, scene bed_torso_lamp + self" --q7-samples 720 --scene examples/bed_torso_lamp.toml
cp "$out/p.fxp" "$out/h-scene.fxp"
P=(--robot examples/patient/robot_probe.toml --path examples/patient/scan.json --q7-samples 360 --offset-range=-0.015,0.015)
row "patient scan, no collision checking" "${P[@]}" --no-self-collision
row "patient scan, self-collision" "${P[@]}"
row "patient scan, patient scene + self" "${P[@]}" --scene examples/patient/scene.toml
cp "$out/p.fxp" "$out/patient-scene.fxp"
for f in h-scene patient-scene; do
  /usr/bin/time -f "verify $f: %e s, %M KiB peak" "$bin" verify "$out/$f.fxp" | tail -2
done
