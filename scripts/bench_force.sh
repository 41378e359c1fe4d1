#!/usr/bin/env bash
# Force-following table of BENCHMARKS.md (issue 21): the paper circle planned with offsets of
# -40..40 mm (720 q7 samples) and the demo's patient scan; `flexpath simulate --offsets force`
# on Kelvin-Voigt tissue under breathing, noise, contact loss and an advancing surface, with
# the position-only preload beside each; prints one row per case.
# Usage: scripts/bench_force.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p flexpath-cli
bin=target/release/flexpath
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
$bin plan --samples 720 --offset-range -0.04,0.04 --out "$out/c.fxp" > /dev/null
printf "| plan | tissue | skin | noise [N] | RMS error [N] | min..max [N] | contact lost [s] | ceiling events | k estimate [N/m] | cycles over a limit | finished | p99 compute [us] | preload: RMS, max [N], lost [s] |\n"
printf '|---|---|---|---|---|---|---|---|---|---|---|---|---|\n'
row() {
  plan=$1; tissue=$2; surface=$3; noise=$4
  $bin simulate "$out/$plan.fxp" --offsets force --tissue "$tissue" --surface "$surface" \
    --force-noise "$noise" --seed 1 --out "$out/s" --no-plots > /dev/null || true
  python3 - "$plan" "$tissue" "$surface" "$noise" "$out/s/summary.json" <<'PY'
import json, sys
plan, tissue, surface, noise, f = sys.argv[1:]
s = json.load(open(f))
F = s["force"]
b = F["baseline"]
print(f"| {'circle +-40 mm' if plan == 'c' else 'patient scan'} | {tissue} | {surface} | {noise} | "
      f"{F['rms_error_n']:.3f} | {F['min_n']:.2f}..{F['max_n']:.2f} | {F['contact_lost_s']:.3f} | "
      f"{F['ceiling_events']} | {F['follower']['stiffness_n_m']:.0f} | {s['cycles_over_limit']} | "
      f"{s['finished']} | {s['compute']['p99_us']:.2f} | {b['rms_error_n']:.2f}, {b['max_n']:.1f}, {b['contact_lost_s']:.2f} |")
PY
}
for k in 300 1000 5000; do
  row c "k=$k,b=10" sine:0.01,4 0
done
row c k=1000,b=10 sine:0.01,4 0.5
row c k=1000,b=10 sine:0.01,4 1.0
row c k=1000,b=10 retract:0.03,0.1,4 0
row c k=1000,b=10 advance:0.02,0.05,4 0
row c k=5000,b=10 advance:0.02,0.05,4 0
row c k=1000,b=10 still 0
row c "k=30000,b=3000,model=hc" sine:0.01,4 0
# The demo's patient scan (its plan: -15..15 mm, the probe as tool).
$bin demo --quick --out "$out/demo" > /dev/null
cp "$out/demo/patient/plan.fxp" "$out/p.fxp"
row p k=1000,b=10 sine:0.005,4 0
row p k=1000,b=10 sine:0.005,4 0.5
