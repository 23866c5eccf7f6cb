#!/usr/bin/env bash
# Installs the simulator the Franka control-loop test runs against: franka-sim 1.1.7 (PyPI; a
# MuJoCo FR3 that speaks the robot's network protocol) and h5py (the recorder's data files are
# read back by the host tools' tests in h5py form too). Needs python3 with pip; nothing else is
# downloaded at run time (the arm model is franka/sim/fr3v2_nomesh.xml).
set -euo pipefail
python3 -m pip install --quiet --disable-pip-version-check "franka-sim==1.1.7"
python3 -c "import franka_sim, mujoco; print('franka-sim', franka_sim.__name__, 'mujoco', mujoco.__version__)"
