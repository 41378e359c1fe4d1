#!/usr/bin/env bash
# The soak of issue 26: the 10 s paper circle (default grid) simulated back to back for an
# hour of simulated time at 1 kHz (330 repetitions of 10.95 s), breathing offsets, the
# self-collision guard on; prints soak.json (memory after the first minute and at the end,
# the per-cycle compute p99 of the first and the last minute).
#
#   scripts/bench_soak.sh [REPETITIONS]     (default 330: 3614 s)
set -euo pipefail
cd "$(dirname "$0")/.."
reps="${1:-330}"
cargo build --release -q -p flexpath-cli
bin="${CARGO_TARGET_DIR:-$PWD/target}/release/flexpath"
dir="$(mktemp -d)"
"$bin" plan --out "$dir/circle.fxp" > /dev/null
/usr/bin/time -v "$bin" simulate "$dir/circle.fxp" --offsets sine --repeat "$reps" --no-plots \
  --out "$dir/soak" 2> "$dir/time.txt" | tail -1
grep -E "Maximum resident|Elapsed" "$dir/time.txt" || true
cat "$dir/soak/soak.json"
ls -l "$dir/soak"
rm -rf "$dir"
