#!/usr/bin/env bash
# Long paths in bounded memory (BENCHMARKS.md, "Long paths"): the headline configuration H
# and the paper circle stretched to 10, 30, 60 and 120 s at H's resolution (dt 10 ms, 720 q7
# samples, o = 10, joint limits only as in the planner table), each in its own process with
# a 64 MiB budget for the backward pass's layers (`--max-memory 64`; the default is 256):
# wall time, peak RSS
# (VmHWM), plan file size, total / IK; then `flexpath simulate` of each plan (random offsets of
# up to d steps, no figures; the plan read through a window of layers) and `flexpath verify`
# of it (the file read a block at a time): their wall times and peak RSS.
# Usage: scripts/bench_scale.sh [lengths in seconds, default "10 30 60 120"]
set -euo pipefail
cd "$(dirname "$0")/.."
lengths=${1:-10 30 60 120}
cargo build --release -q -p flexpath-cli
bin=target/release/flexpath
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
printf '| path | points | d | nodes kept | total [s] | IK [s] | total / IK | layers spilled [MiB] | peak RSS [MiB] | plan file [MiB] | simulate [s] | simulate peak RSS [MiB] | verify [s] | verify peak RSS [MiB] |\n'
printf '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n'
for t in $lengths; do
  $bin plan --dt 0.01 --samples 720 --offset-steps 10 --no-self-collision --tmax "$t" --max-memory 64 \
    --out "$out/p$t.fxp" --json > "$out/s.json"
  /usr/bin/time -f "%e %M" -o "$out/time" $bin simulate "$out/p$t.fxp" --offsets random --no-plots \
    --out "$out/sim$t" > /dev/null
  /usr/bin/time -f "%e %M" -o "$out/vtime" $bin verify "$out/p$t.fxp" > /dev/null
  python3 - "$t" "$out/s.json" "$out/time" "$out/vtime" <<'PY'
import json, sys
t, f, tf, vf = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4]
sim_s, sim_kb = open(tf).read().split()[-2:]
ver_s, ver_kb = open(vf).read().split()[-2:]
s = json.load(open(f))
st = s["stats"]
print(f"| paper circle, {t} s | {s['path_points']} | {s['d']} | {st['nodes_kept']:,} | {st['total_s']:.2f} | "
      f"{st['ik_s']:.2f} | {s['ik_ratio']:.2f} | {st['spilled_bytes'] / 2**20:.0f} | {s['peak_rss_mib']:.0f} | "
      f"{s['plan_file_bytes'] / 2**20:.1f} | {float(sim_s):.1f} | {int(sim_kb) / 1024:.0f} | "
      f"{float(ver_s):.1f} | {int(ver_kb) / 1024:.0f} |")
PY
done
