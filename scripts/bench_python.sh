#!/usr/bin/env bash
# The Python package's call costs against the Rust ones, in one run on this machine
# (BENCHMARKS.md, "Python package"): builds the package into a venv, runs
# python/bench/bench_python.py, then the criterion bench of the same FK loop in Rust.
#
#   scripts/bench_python.sh [VENV_DIR]     (default: target/py-bench-venv)
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${1:-${CARGO_TARGET_DIR:-$PWD/target}/py-bench-venv}"
export PIP_DISABLE_PIP_VERSION_CHECK=1
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/pip" install --quiet .
echo "== Python (the package)"
(cd /tmp && "$venv/bin/python" "$OLDPWD/python/bench/bench_python.py")
echo "== Rust (criterion): the same FK loop"
cargo bench -q -p flexpath-core --bench kinematics -- "fk_batch_row_major 100k" 2>&1 | grep -E "time:|fk_batch" || true
