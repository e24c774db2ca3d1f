#!/usr/bin/env bash
# The tests: set up (idempotent), lint, then the whole suite (core physics, real nodes over DDS, bags).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
exec .venv/bin/python -m pytest -ra "$@"
