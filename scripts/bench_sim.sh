#!/usr/bin/env bash
# Tracking-error table of BENCHMARKS.md: plan H (and a finer q7 grid), simulate each offset
# kind with both compensators, print max/RMS position error and limit use.
# Usage: scripts/bench_sim.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p flexpath-cli
bin=target/release/flexpath
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
printf '| plan | offsets | compensator | finished | cycles over a limit | max error [m] | RMS error [m] | max interpolation [m] | max compensation [m] | p99 compute [us] |\n'
printf '|---|---|---|---|---|---|---|---|---|---|\n'
for m in 720 2880; do
  $bin plan --q7-samples "$m" --out "$out/p.fxp" --json > "$out/plan.json"
  d=$(python3 -c "import json;print(json.load(open('$out/plan.json'))['d'])")
  runs=("--offsets zero")
  for s in $(seq 1 "$d"); do runs+=("--offsets random --step $s --seed 1"); done
  runs+=("--offsets sine --amplitude 0.01 --period 4")
  for r in "${runs[@]}"; do
    for c in paper ruckig; do
      # shellcheck disable=SC2086
      $bin simulate "$out/p.fxp" $r --compensator "$c" --out "$out/s" --no-plots > /dev/null || true
      python3 - "$m" "$d" "$out/s/summary.json" <<'PY'
import json, sys
m, d, f = sys.argv[1], sys.argv[2], sys.argv[3]
s = json.load(open(f))
print(f"| H, m = {m} (d = {d}) | {s['offsets']} | {s['compensator']} | {s['finished']} | {s['cycles_over_limit']} | "
      f"{s['error']['max_m']:.2e} | {s['error']['rms_m']:.2e} | {s['interpolation_error']['max_m']:.2e} | "
      f"{s['compensation_error']['max_m']:.2e} | {s['compute']['p99_us']:.1f} |")
PY
    done
  done
done
