#!/usr/bin/env bash
# Tracking-error table of BENCHMARKS.md: plan H (and H with 0.5 mm offset steps), simulate each
# offset kind with both compensators and both interpolations, print the distance from the path,
# the errors and the acceleration p99; at the robot's full acceleration and jerk limits
# (--limit-use 1, as in the paper; the default is 0.9).
# Usage: scripts/bench_sim.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p flexpath-cli
bin=target/release/flexpath
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
printf "| plan | offsets | compensator, interpolation | cycles over a limit | max distance from the path, whole run [m] | max error, whole run [m] | max error, steady [m] | p99 qdd/limit | max interpolation [m] | p99 compute [us] |\n"
printf '|---|---|---|---|---|---|---|---|---|---|\n'
for cfg in "720 10" "720 40"; do
  set -- $cfg
  m=$1
  o=$2
  $bin plan --q7-samples "$m" --offset-steps "$o" --out "$out/p.fxp" --json > "$out/plan.json"
  d=$(python3 -c "import json;print(json.load(open('$out/plan.json'))['d'])")
  runs=("--offsets zero")
  if [ "$o" = 10 ]; then steps=$(seq 1 "$d"); else steps="1 4 8 $d"; fi
  for s in $steps; do runs+=("--offsets random --step $s --seed 1"); done
  runs+=("--offsets sine --amplitude 0.01 --period 4")
  runs+=("--offsets random-m --step-mm 0.5 --seed 1")
  for r in "${runs[@]}"; do
    for ci in "paper manifold" "ruckig manifold" "paper joint" "ruckig joint"; do
      set -- $ci
      # shellcheck disable=SC2086
      $bin simulate "$out/p.fxp" $r --compensator "$1" --interpolation "$2" --limit-use 1 --out "$out/s" --no-plots > /dev/null || true
      python3 - "$m" "$o" "$d" "$2" "$out/s/summary.json" <<'PY'
import json, sys
m, o, d, interp, f = sys.argv[1:6]
s = json.load(open(f))
step = 40 / (2 * int(o))
fin = "" if s["finished"] else " (did not finish)"
print(f"| m = {m}, o = {o} ({step:g} mm steps), d = {d} | {s['offsets']} | {s['compensator']}, {interp}{fin} | "
      f"{s['cycles_over_limit']} | {s['path_distance']['max_m']:.2e} | {s['error']['max_m']:.2e} | "
      f"{s['steady_error']['max_m']:.2e} | {s['smoothness']['qdd_p99']:.3f} | {s['interpolation_error']['max_m']:.2e} | {s['compute']['p99_us']:.1f} |")
PY
    done
  done
done
