#!/usr/bin/env bash
# Installs the robosuite bridge's Python side into a virtualenv (default: target/sim-venv in the
# workspace; set FORESIGHT_SIM_VENV to choose). `foresight bench-sim` finds it there, or at
# FORESIGHT_PYTHON. Needs Python 3.11 with venv and the PyPI registry; about 1-2 minutes.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${FORESIGHT_SIM_VENV:-$here/../../target/sim-venv}"
python3 -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$here/requirements.txt"
"$venv/bin/python" -c "import robosuite, mujoco; print('robosuite', robosuite.__version__, 'mujoco', mujoco.__version__)" 2>/dev/null
echo "bridge python: $venv/bin/python"
