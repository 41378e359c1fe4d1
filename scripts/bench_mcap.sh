#!/usr/bin/env bash
# MCAP export of BENCHMARKS.md (issue 23): `flexpath mcap RUN_DIR` of a 10 s run of the paper
# circle with every topic (force following on simulated tissue: the force, the skin and the
# contact events too), the demo's patient scan (its scene as markers) and a plan; the time to
# write each file (from the CSV, best of 5), its size beside the CSV's, and its messages.
# (scripts/rerun_check.sh opens such files in rerun.)
# Usage: scripts/bench_mcap.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p flexpath-cli
bin=$PWD/target/release/flexpath
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
$bin plan --out "$out/c.fxp" > /dev/null
$bin simulate "$out/c.fxp" --offsets force --surface sine:0.01,4 --out "$out/force" --no-plots > /dev/null
$bin simulate "$out/c.fxp" --offsets sine --out "$out/sine" --no-plots > /dev/null
best() {
  local b=1e9
  for _ in 1 2 3 4 5; do
    local t0 t1
    t0=$(date +%s.%N)
    "$@" > /dev/null
    t1=$(date +%s.%N)
    b=$(python3 -c "print(min($b, $t1 - $t0))")
  done
  echo "$b"
}
printf "| input | cycles | write time [s] | MCAP [MiB] | CSV [MiB] | messages | topics |\n|---|---|---|---|---|---|---|\n"
for run in force sine; do
  t=$(best "$bin" mcap "$out/$run" --out "$out/$run.mcap")
  line=$("$bin" mcap "$out/$run" --out "$out/$run.mcap")
  python3 - "$run" "$t" "$out/$run.mcap" "$out/$run/sim.csv" "$line" <<'PY'
import os, re, sys
run, t, mcap, csv, line = sys.argv[1:]
cycles = sum(1 for _ in open(csv)) - 1
m = re.search(r"(\d+) messages over [\d.]+ s on (\d+) topics", line)
print(f"| 10 s circle, {run} offsets | {cycles} | {float(t):.3f} | {os.path.getsize(mcap)/2**20:.2f} | "
      f"{os.path.getsize(csv)/2**20:.2f} | {m.group(1)} | {m.group(2)} |")
PY
done
t=$(best "$bin" mcap "$out/c.fxp" --out "$out/plan.mcap")
line=$("$bin" mcap "$out/c.fxp" --out "$out/plan.mcap")
python3 - "$t" "$out/plan.mcap" "$line" <<'PY'
import os, re, sys
t, mcap, line = sys.argv[1:]
m = re.search(r"(\d+) messages over [\d.]+ s on (\d+) topics", line)
print(f"| plan of the 10 s circle (zero-offset policy, 100 Hz) | - | {float(t):.3f} | "
      f"{os.path.getsize(mcap)/2**20:.2f} | - | {m.group(1)} | {m.group(2)} |")
PY
