#!/usr/bin/env bash
# Installs the simulator the Franka control loop runs against: franka-sim 1.1.7 (PyPI; a MuJoCo
# FR3 that speaks the robot's network protocol, with mujoco and numpy). Needs python3 with pip;
# nothing is downloaded at run time (the arm model is franka/sim/fr3v2_nomesh.xml).
set -euo pipefail
python3 -m pip install --quiet --disable-pip-version-check "franka-sim==1.1.7"
python3 -c "import franka_sim, mujoco; print('franka-sim', franka_sim.__name__, 'mujoco', mujoco.__version__)"
