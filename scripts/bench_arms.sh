#!/usr/bin/env bash
# The robots side by side on the paper circle (BENCHMARKS.md "Arms"): d, planning time and
# the parameter window, for the Franka arms (q7) and the KUKA LBR arms (psi). The KUKA arms
# plan the circle with 0.75 probe turns (one turn is more than their joints absorb; the
# first row of each shows the error). Usage: scripts/bench_arms.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p flexpath-cli
bin=target/release/flexpath
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
printf '| robot | path | samples m | d | d [mm/step] | total [s] | IK [s] | window [samples] | nodes built | plan file [MiB] |\n'
printf '|---|---|---|---|---|---|---|---|---|---|\n'
row() {
  local robot=$1 turns=$2 m=$3
  if $bin plan --robot "$robot" --probe-turns "$turns" --dt 0.01 --samples "$m" \
      --no-self-collision --out "$out/p.fxp" --json > "$out/s.json" 2> "$out/err.txt"; then
    python3 - "$robot" "$turns" "$m" "$out/s.json" <<'PY'
import json, sys
robot, turns, m, f = sys.argv[1:]
s = json.load(open(f)); st = s["stats"]
print(f"| {robot} | circle, {turns} probe turns | {m} | {s['d']} | {s['d_mm_per_step']:.1f} | "
      f"{st['total_s']:.2f} | {st['ik_s']:.2f} | {st['param_window']} | {st['nodes_built']:,} | "
      f"{s['plan_file_bytes'] / 2**20:.1f} |")
PY
  else
    where=$(grep -o 'sampling point [0-9]* (t = [0-9.]* s)' "$out/err.txt" | head -1)
    printf '| %s | circle, %s probe turns | %s | no plan: %s | | | | | | |\n' "$robot" "$turns" "$m" "$where"
  fi
}
for r in panda fr3; do
  row "$r" 1 360
  row "$r" 1 720
done
for r in iiwa14 iiwa7 med14 med7; do
  row "$r" 1 360
  row "$r" 0.75 360
  row "$r" 0.75 720
done
row iiwa14 0.75 1440
