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
# pytest exits 5 when it collected no test. The two runs split the suite by the timed marker, so a selection given
# as arguments (-k, -m, test paths) may lie wholly in one half: the other half then collects nothing and exits 5,
# and that alone is tolerated, only when arguments were given and the other run ran tests. Without arguments a run
# that collects nothing has lost its tests (a renamed marker, a broken conftest): a failure, as is a selection that
# matches nothing in either run.
timed=0
main=0
.venv/bin/python -m pytest -ra -m timed ${args[@]+"${args[@]}"} || timed=$?
.venv/bin/python -m pytest -ra -n 2 --dist loadfile --durations=15 -m "not timed" ${args[@]+"${args[@]}"} || main=$?
if [ "$timed" = 5 ] && [ "$main" = 5 ]; then
  echo "test.sh: no test collected (by the timed run nor the main run)" >&2
  exit 5
fi
if [ "${#args[@]}" -gt 0 ]; then  # a selection: the half it left empty is not a failure
  if [ "$timed" = 5 ]; then timed=0; fi
  if [ "$main" = 5 ]; then main=0; fi
fi
for s in "$timed" "$main"; do
  if [ "$s" != 0 ]; then
    if [ "$s" = 5 ]; then echo "test.sh: a run collected no test (exit 5) without a selection: its tests are lost" >&2; fi
    exit "$s"
  fi
done
exit 0
