#!/usr/bin/env bash
# The Python package's tests: builds the package from this checkout into a fresh virtual
# environment (`pip install .`, maturin from PyPI, target/ shared with cargo) and runs pytest
# on python/tests against it. Needs the release binary for the comparisons with the command
# line (built here if missing).
#
#   scripts/test_python.sh [VENV_DIR]     (default: target/py-venv)
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${1:-${CARGO_TARGET_DIR:-$PWD/target}/py-venv}"
export PIP_DISABLE_PIP_VERSION_CHECK=1
rm -rf "$venv"
python3 -m venv "$venv"
# The MCAP readers of the independent read-back (python/tests/test_mcap.py), pinned as in
# shared/MCAP.md.
"$venv/bin/pip" install --quiet . pytest matplotlib mcap==1.6.0 mcap-ros2-support==0.6.0 rosbags==0.11.9
if [ ! -x "${CARGO_TARGET_DIR:-$PWD/target}/release/flexpath" ]; then
  cargo build --release -p flexpath-cli
fi
# The README example plots with matplotlib: installed above, so its test must not skip.
FLEXPATH_REQUIRE_MATPLOTLIB=1 "$venv/bin/pytest" -q python/tests
