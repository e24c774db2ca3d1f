#!/usr/bin/env bash
# The main job: set up (idempotent), start the real node, plan both gaits of the paper case through its
# service, record the bags under bags/, print the two gaits side by side.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
exec .venv/bin/python -m biped_planner.main_job "$@"
