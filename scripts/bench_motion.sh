#!/usr/bin/env bash
# Motion quality on plan H (the paper circle, dt 10 ms, 720 q7 samples, +-20 mm, o = 10; with the
# default min-motion policy, and as HS with --policy smooth-q7), both compensators, the simulate
# defaults (manifold interpolation, path-rate ramps) but at the robot's full acceleration and
# jerk limits (--limit-use 1, as in the paper; the default is 0.9): the tables of BENCHMARKS.md "Motion
# quality at 1 kHz". Each run's figures come from flexpath's summary.json
# and, independently, from scripts/motion_check.py (its own FK, the analytic circle, backward
# differences of the CSV's commanded positions).
# Usage: scripts/bench_motion.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p flexpath-cli
bin=target/release/flexpath
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
$bin plan --q7-samples 720 --policy min-motion --out "$out/H.fxp" > /dev/null
$bin plan --q7-samples 720 --policy smooth-q7 --out "$out/HS.fxp" > /dev/null

run() { # plan, name, then simulate flags
  local plan=$1 name=$2
  shift 2
  $bin simulate "$out/$plan.fxp" --out "$out/$name" --no-plots --limit-use 1 "$@" > /dev/null
}

# The offsets of a case: zero, or breathing (+-10 mm at 0.25 Hz, in metres).
offsets_of() {
  if [ "$1" = zero ]; then flags=(--offsets zero); else flags=(--offsets sine --amplitude 0.01 --period 4); fi
}

echo "### Whole runs, from rest to rest"
echo
printf '| plan | offsets | compensator | distance from the offset path, whole run [m] (check) | time-indexed error [m] | p99 qdd/limit (check) | p99 qddd/limit (check) | steady p99 qdd / qddd | acceleration sign changes per s (steady) | run - path [s] | cycles over a limit | compute p99 [us] |\n'
printf '|---|---|---|---|---|---|---|---|---|---|---|---|\n'
for plan in H HS; do
for off in zero breathing; do
  for comp in paper ruckig; do
    offsets_of "$off"
    run "$plan" "$plan-$off-$comp" "${flags[@]}" --compensator "$comp"
    python3 scripts/motion_check.py "$out/$plan-$off-$comp/sim.csv" --json > "$out/check.json"
    python3 - "$plan" "$off" "$comp" "$out/$plan-$off-$comp/summary.json" "$out/check.json" <<'PY'
import json, sys
plan, off, comp, f, c = sys.argv[1:6]
s, k = json.load(open(f)), json.load(open(c))
m = s["smoothness"]
ch = m["steady_qdd_sign_changes_per_s"]
print(f"| {plan} | {off} | {comp} | {s['path_distance']['max_m']:.1e} ({k['max_path_distance_m']:.1e}) | {s['error']['max_m']:.1e} | "
      f"{m['qdd_p99']:.3f} ({k['qdd_p99']:.3f}) | {m['qddd_p99']:.4f} ({k['qddd_p99']:.4f}) | {m['steady_qdd_p99']:.3f} / {m['steady_qddd_p99']:.4f} | "
      f"{min(ch):.1f}-{max(ch):.1f} | {s['duration']['extra_s']:.3f} | {s['cycles_over_limit']} | {s['compute']['p99_us']:.1f} |")
PY
  done
done
done

echo
echo "### A stop requested at 5 s (simulate --stop-at 5)"
echo
printf '| plan | offsets | compensator | stop mode | at rest after [s] (check) | largest distance from the path while stopping [m] (check) | whole run [m] | cycles over a limit |\n'
printf '|---|---|---|---|---|---|---|---|\n'
for plan in H HS; do
for off in zero breathing; do
  for comp in paper ruckig; do
    offsets_of "$off"
    run "$plan" "stop-$plan-$off-$comp" "${flags[@]}" --compensator "$comp" --stop-at 5
    python3 scripts/motion_check.py "$out/stop-$plan-$off-$comp/sim.csv" --stop-at 5 --json > "$out/check.json"
    python3 - "$plan" "$off" "$comp" "$out/stop-$plan-$off-$comp/summary.json" "$out/check.json" <<'PY'
import json, sys
plan, off, comp, f, c = sys.argv[1:6]
s, k = json.load(open(f)), json.load(open(c))
st = s["stop"]
print(f"| {plan} | {off} | {comp} | {st['mode']} | {st['time_to_rest_s']:.3f} ({k['stop_time_to_rest_s']:.3f}) | "
      f"{st['max_path_distance_m']:.1e} ({k['stop_max_path_distance_m']:.1e}) | {s['path_distance']['max_m']:.1e} | {s['cycles_over_limit']} |")
PY
  done
done
done

echo
echo "### Random walks in metres against the run's own estimate of the unavoidable error"
echo
printf '| plan | steps up to | seed | compensator | time-indexed error, steady part [m] | distance from the path, whole run [m] | offset_bound [m] | error / bound | path distance / bound | cycles over a limit |\n'
printf '|---|---|---|---|---|---|---|---|---|---|\n'
for plan in H HS; do
for mm in 0.1 0.2; do
  for seed in 1 2 3; do
    for comp in paper ruckig; do
      run "$plan" "walk-$plan-$mm-$seed-$comp" --offsets random-m --step-mm "$mm" --seed "$seed" --compensator "$comp"
      python3 - "$plan" "$mm" "$seed" "$comp" "$out/walk-$plan-$mm-$seed-$comp/summary.json" <<'PY'
import json, sys
plan, mm, seed, comp, f = sys.argv[1:6]
s = json.load(open(f))
b = s["offset_bound"]["max_m"]
e = s["steady_error"]["max_m"]
d = s["path_distance"]["max_m"]
print(f"| {plan} | {mm} mm | {seed} | {comp} | {e:.2e} | {d:.2e} | {b:.2e} | {e / b:.2f} | {d / b:.2f} | {s['cycles_over_limit']} |")
PY
    done
  done
done
done
