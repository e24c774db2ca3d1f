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


def test_a_transition_tries_each_timing_on_the_neighbours_mesh_then_the_uniform_mesh(planner, library_periodic,
                                                                                        monkeypatch):
    """solve_transient's order: the destination's timing on the neighbours' meshes, then on the uniform first mesh,
    then the source's the same way; every one failing leaves a splittable transition to be split (None), each
    attempt with the transition's iteration cap and the stall window."""
    from biped_planner.core.request import validate_request
    from biped_planner.core.transcription import Mesh
    from biped_planner.core.walk import TransientJob, solve_transient, transient_mesh, transition_requests

    src, dst = (library_periodic(PlanRequest("two_phase", v, 0.379355, profile="robust"))[0]
                for v in (0.457496, 0.521293))
    base = validate_request(src.request, planner.params, check_reachable=False)
    requests = transition_requests(base, src, dst)
    tried = []

    def failing(request, **kw):
        tried.append((request.speed_m_s, kw["mesh"].counts, kw["max_iterations"], kw["stall_iterations"]))
        raise SolverFailedError("Infeasible_Problem_Detected", 1, 0.0)

    monkeypatch.setattr(planner, "plan", failing)
    plan, _ = solve_transient(planner, TransientJob("transition", 0, 1, requests, src, dst, splittable=True))
    neighbours = transient_mesh(planner, requests[0].gait_type, src, dst).counts
    uniform = Mesh.uniform(planner.base_counts(requests[0].gait_type)).counts
    assert neighbours != uniform
    walk = planner.params.walk
    cap, stall = walk.transient_iteration_cap("transition"), walk.transient_stall_iterations
    assert plan is None and tried == [(0.521293, neighbours, cap, stall), (0.521293, uniform, cap, stall),
                                      (0.457496, neighbours, cap, stall), (0.457496, uniform, cap, stall)]
