#!/usr/bin/env bash
# Planner benchmark: the headline configuration H and the scaling table of BENCHMARKS.md.
# Each configuration runs in its own process so that peak memory is per configuration.
# Usage: scripts/bench_plan.sh [runs per configuration, default 3]
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-3}
cargo build --release -q -p flexpath-cli
bin=target/release/flexpath
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT

# name | flags (H = paper circle, dt 10 ms, 720 q7 samples, +-20 mm with o = 10, all branches)
configs=(
  "H|--dt 0.01 --q7-samples 720 --offset-steps 10"
  "H, one branch|--dt 0.01 --q7-samples 720 --offset-steps 10 --branches single"
  "H, --policy smooth-q7|--dt 0.01 --q7-samples 720 --offset-steps 10 --policy smooth-q7"
  "n x2 (dt 5 ms)|--dt 0.005 --q7-samples 720 --offset-steps 10"
  "n x2 and m x2|--dt 0.005 --q7-samples 1440 --offset-steps 10"
  "m x2 (1440 q7)|--dt 0.01 --q7-samples 1440 --offset-steps 10"
  "o x2 (o = 20)|--dt 0.01 --q7-samples 720 --offset-steps 20"
)
printf '| configuration | d | d [mm/step] | nodes built | nodes kept | total [s] | IK [s] | total / IK | peak RSS [MiB] | plan file [MiB] |\n'
printf '|---|---|---|---|---|---|---|---|---|---|\n'
for c in "${configs[@]}"; do
  name=${c%%|*}
  flags=${c#*|}
  best=""
  for r in $(seq "$runs"); do
    # shellcheck disable=SC2086
    $bin plan $flags --no-self-collision --out "$out/p.fxp" --json > "$out/s.json"
    t=$(python3 -c "import json;print(json.load(open('$out/s.json'))['stats']['total_s'])")
    if [ -z "$best" ] || python3 -c "import sys; sys.exit(0 if $t < $best else 1)"; then
      best=$t
      cp "$out/s.json" "$out/best.json"
    fi
  done
  python3 - "$name" "$out/best.json" <<'PY'
import json, sys
name, f = sys.argv[1], sys.argv[2]
s = json.load(open(f))
st = s["stats"]
print(f"| {name} | {s['d']} | {s['d_mm_per_step']:.1f} | {st['nodes_built']:,} | {st['nodes_kept']:,} | "
      f"{st['total_s']:.2f} | {st['ik_s']:.2f} | {s['ik_ratio']:.2f} | {s['peak_rss_mib']:.0f} | "
      f"{s['plan_file_bytes'] / 2**20:.1f} |")
PY
done
