"""A transient step's attempt gives up early: after walk.max_transient_iterations, or when IPOPT makes no progress
(core.planner._Run.stalled), so the next attempt (timing, mesh) starts instead of the 120 s wall-time limit."""

from __future__ import annotations

import numpy as np
import pytest

from biped_planner.core.config import ConfigError, _walk_params
from biped_planner.core.errors import SolverFailedError
from biped_planner.core.planner import STALL_MIN_PRIMAL, STALL_OBJECTIVE_REL, STALL_PRIMAL_REL, _Run
from biped_planner.core.request import PlanRequest


def _run(stall: int | None) -> _Run:
    run = _Run(None, None, 1e9, None, stall)
    run.lbg, run.ubg = np.zeros(3), np.zeros(3)
    run.lbx, run.ubx = np.full(2, -1.0), np.full(2, 1.0)
    return run


def _iterate(run: _Run, primal: float, objective: float) -> bool:
    return run.on_iteration({"x": np.zeros(2), "g": np.array([primal, 0.0, 0.0]), "f": objective})


def test_a_solve_that_makes_no_progress_stops_after_the_stall_window():
    run = _run(stall=5)
    stops = [_iterate(run, 2.339e-4, 183.3388) for _ in range(12)]
    assert stops.index(True) == 5  # the 6th iteration: 5 since the reference was taken
    assert run.capped and run.capped_status == "Stalled"


@pytest.mark.parametrize("case", ["primal falls", "objective moves", "primal below the floor", "no window"])
def test_a_solve_that_progresses_is_never_stalled(case):
    run = _run(stall=None if case == "no window" else 5)
    for k in range(40):
        primal, objective = 1e-2, 10.0
        if case == "primal falls":
            primal *= (1 - 2 * STALL_PRIMAL_REL) ** k
        elif case == "objective moves":
            objective *= 1 + 2 * STALL_OBJECTIVE_REL * k
        elif case == "primal below the floor":
            primal = STALL_MIN_PRIMAL / 2
        assert not _iterate(run, primal, objective), k
    assert not run.capped


def test_the_iteration_cap_fails_the_solve_with_its_status(planner, params):
    request = PlanRequest(gait_type="two_phase", speed_m_s=params.paper_speed_m_s,
                          step_length_m=params.paper_step_length_m)
    with pytest.raises(SolverFailedError) as caught:
        planner.plan(request, max_iterations=4)
    assert caught.value.status == "Maximum_Iterations_Exceeded" and caught.value.iterations <= 5


def test_the_caps_come_from_planner_yaml_and_bad_ones_are_refused():
    walk = _walk_params({"max_transient_iterations": {"transition": 50}, "transient_stall_iterations": 7})
    assert walk.transient_iteration_cap("transition") == 50 and walk.transient_iteration_cap("initiation") is None
    assert walk.transient_stall_iterations == 7
    for bad in ({"transition": 0}, {"standing": 10}, {"transition": 2.5}, [300]):
        with pytest.raises(ConfigError, match="max_transient_iterations"):
            _walk_params({"max_transient_iterations": bad})
    with pytest.raises(ConfigError):
        _walk_params({"transient_stall_iterations": 0})
