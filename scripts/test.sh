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
# The timed replay tests run alone afterwards: a depth-10 reliable reader at 400 Hz has 25 ms of slack, and the
# other worker's solves descheduling the test's subscriber would be measured as the replay's loss.
status=0
.venv/bin/python -m pytest -ra -n 2 --dist loadfile --durations=15 -m "not timed" ${args[@]+"${args[@]}"} || status=$?
# The parallel run's own processes (nodes, Ray workers) finish exiting first (at most 30 s), then 3 s to settle.
for _ in $(seq 30); do pgrep -f "biped_planner_node|ray::|raylet" >/dev/null || break; sleep 1; done
sleep 3
.venv/bin/python -m pytest -ra -m timed ${args[@]+"${args[@]}"} || { s=$?; [ "$s" = 5 ] || status=$s; }
exit "$status"
