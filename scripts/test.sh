#!/usr/bin/env bash
# The tests: set up (idempotent), lint, then the whole suite (core physics, real nodes over DDS, bags) on both
# cores (pytest-xdist; each worker has its own ROS domain, tests/ros_helpers.py).
#   bash scripts/test.sh            everything (CI)
#   bash scripts/test.sh --quick    ruff, the core tests and one node test: the inner loop (<= 3 min)
# Other arguments go to pytest (e.g. -k walk, -x).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
QUICK=(
  tests/test_architecture.py tests/test_model.py tests/test_request.py tests/test_stability.py tests/test_urdf.py
  tests/test_joint_pd.py tests/test_walk.py tests/test_cli_args.py
  "tests/test_node.py::test_good_request_answers_with_a_controller_ready_trajectory"
)
args=()
quick=0
for a in "$@"; do
  if [ "$a" = "--quick" ]; then quick=1; else args+=("$a"); fi
done
if [ "$quick" = 1 ]; then
  exec .venv/bin/python -m pytest -ra -n 2 --dist loadfile "${QUICK[@]}" ${args[@]+"${args[@]}"}
fi
# The timed replay tests run first and alone, on a machine nothing else has loaded yet: a depth-10 reliable reader
# at 400 Hz has 25 ms of slack, and other processes descheduling the replay or its subscribers would be measured as
# the replay's lateness (at CI, after the parallel suite, every reader was 21-36 ms late with the replay 26 ms late).
status=0
.venv/bin/python -m pytest -ra -m timed ${args[@]+"${args[@]}"} || { s=$?; [ "$s" = 5 ] || status=$s; }
.venv/bin/python -m pytest -ra -n 2 --dist loadfile --durations=15 -m "not timed" ${args[@]+"${args[@]}"} || {
  s=$?; [ "$s" = 5 ] || status=$s; }
exit "$status"
