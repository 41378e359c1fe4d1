#!/usr/bin/env bash
# Both successor policies on the plans of BENCHMARKS.md "The default policy": d, planning time,
# nodes kept, plan file size, and whether `flexpath verify` accepts the plan.
# Usage: scripts/bench_policy.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p flexpath-cli
bin=target/release/flexpath
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
printf '| plan | policy | d | total [s] | total / IK | nodes kept | file [KiB] | verify |\n'
printf '|---|---|---|---|---|---|---|---|\n'
one() { # name, policy, then plan flags
  local name=$1 pol=$2
  shift 2
  if $bin plan --policy "$pol" "$@" --out "$out/p.fxp" --json > "$out/s.json" 2> "$out/err.txt"; then
    if $bin verify "$out/p.fxp" > /dev/null 2>&1; then v=verified; else v="**failed**"; fi
    python3 - "$name" "$pol" "$out/s.json" "$v" <<'PY'
import json, sys
name, pol, f, v = sys.argv[1:]
s = json.load(open(f)); st = s["stats"]
print(f"| {name} | {pol} | {s['d']} | {st['total_s']:.2f} | {st['total_s'] / st['ik_s']:.2f} | "
      f"{st['nodes_kept']:,} | {s['plan_file_bytes'] // 1024:,} | {v} |")
PY
  else
    printf '| %s | %s | no plan: %s | | | | | |\n' "$name" "$pol" "$(head -1 "$out/err.txt")"
  fi
}
P=(--robot examples/patient/robot_probe.toml --path examples/patient/scan.json --q7-samples 360 --offset-range=-0.015,0.015 --scene examples/patient/scene.toml)
for pol in min-motion smooth-q7; do
  one "H" "$pol" --q7-samples 720
  one "H, scene bed_torso_lamp" "$pol" --q7-samples 720 --scene examples/bed_torso_lamp.toml
  one "FR3 paper circle" "$pol" --robot fr3
  one "patient scan, patient scene" "$pol" "${P[@]}"
  one "iiwa 14, 0.75 probe turns" "$pol" --robot iiwa14 --probe-turns 0.75 --no-self-collision
  one "Med 7, 0.75 probe turns" "$pol" --robot med7 --probe-turns 0.75 --no-self-collision
done
