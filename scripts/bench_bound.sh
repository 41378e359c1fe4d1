#!/usr/bin/env bash
# The achieved tracking error against the estimate of the error the offsets make unavoidable
# (summary.json's offset_bound), for random walks of several step sizes on plan H
# (paper compensator, manifold interpolation) and three seeds; at the robot's full acceleration
# and jerk limits (--limit-use 1, as in the paper; the default is 0.9).
# Usage: scripts/bench_bound.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p flexpath-cli
bin=target/release/flexpath
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
$bin plan --q7-samples 720 --out "$out/p.fxp" > /dev/null
printf '| random walk, steps up to | seed | max error, steady [m] | unavoidable (estimate) [m] | ratio | offset velocity step there [m/s] | tool acceleration along the normal there [m/s^2] |\n'
printf '|---|---|---|---|---|---|---|\n'
for mm in 0.05 0.1 0.15 0.2 0.3 0.5; do
  for seed in 1 2 3; do
    $bin simulate "$out/p.fxp" --offsets random-m --step-mm "$mm" --seed "$seed" --limit-use 1 --out "$out/s" --no-plots > /dev/null || true
    python3 - "$mm" "$seed" "$out/s/summary.json" <<'PY'
import json, sys
mm, seed, f = sys.argv[1:4]
s = json.load(open(f))
b = s["offset_bound"]
e = s["steady_error"]["max_m"]
print(f"| {mm} mm | {seed} | {e:.2e} | {b['max_m']:.2e} | {e / b['max_m']:.1f} | {b['dv_m_s']:.3f} | {b['accel_m_s2']:.1f} |")
PY
  done
done
