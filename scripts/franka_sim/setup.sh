#!/usr/bin/env bash
# Installs franka-sim 1.1.7 into its own virtual environment (it pins numpy 1.26.4 and
# mujoco < 3.3) and builds the offline FR3 model. Usage: setup.sh DIR
# Afterwards: DIR/venv/bin/python is the interpreter, DIR/fr3.xml the model.
set -euo pipefail
dir=${1:?usage: setup.sh DIR}
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$dir"
if [ ! -x "$dir/venv/bin/python" ]; then
  python3 -m venv "$dir/venv"
fi
"$dir/venv/bin/pip" install --quiet --disable-pip-version-check franka-sim==1.1.7
"$dir/venv/bin/python" "$here/make_mjcf.py" "$dir/fr3.xml"
