"""Issue 24: parametric sensitivities of an optimum, the tangential predictor, and the predictor's answers.

Small configuration: plans in the paper profile on the configured first mesh (20 intervals per phase) without
refinement (the sensitivities are those of the NLP solved, whatever its mesh; at 8 intervals its KKT matrix is
singular); the library test builds a one-point library.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from biped_planner.core.answer import plan_with_library
from biped_planner.core.errors import VerificationError
from biped_planner.core.library.build import build_library
from biped_planner.core.library.lookup import GaitLibrary
from biped_planner.core.library.store import LibraryGrid
from biped_planner.core.planner import Planner
from biped_planner.core.pool import PlannerSpec
from biped_planner.core.request import PlanRequest
from biped_planner.core.sensitivity import SENSITIVITY_PARAMS, PrimalDual, predict

pytestmark = pytest.mark.slow

TIGHT = {"ipopt.tol": 1e-11, "ipopt.mu_init": 1e-9}  # re-solves for finite differences: converged far
FD_REL = 1e-4  # finite-difference step, relative to the parameter


@pytest.fixture(scope="module")
def small():
    """A planner of its own (its NLPs built once for this module)."""
    return Planner(ipopt_options={"ipopt.max_wall_time": 60.0})


def _converged(planner: Planner, request: PlanRequest, **kwargs):
    """IPOPT's optimum of the coarse NLP (the gate judges published plans; this mesh is only the NLP under test,
    so a plan the gate refuses for its coarse mesh is taken as the optimum it is)."""
    try:
        return planner.plan(request, refine_mesh=False, check_reachable=False, **kwargs)
    except VerificationError as exc:
        assert exc.plan is not None
        return exc.plan


def _optimum(planner: Planner, request: PlanRequest, start=None):
    """A converged plan of `request` on the first mesh, re-solved tightly (from `start` when given)."""
    first = start or _converged(planner, request)
    return _converged(planner, request, start_from=first, mesh=first.mesh, solver_options=TIGHT)


@pytest.mark.parametrize("gait, speed, step", [("two_phase", 0.5119, 0.4095), ("three_phase", 0.6, 0.45)])
def test_sensitivities_match_finite_differences_of_resolved_optima(small, gait, speed, step):
    request = PlanRequest(gait, speed, step, profile="paper")
    base = _optimum(small, request)
    sensitivity = small.sensitivity(base)
    for k, name in enumerate(SENSITIVITY_PARAMS):
        h = FD_REL * getattr(request, name)
        up = _optimum(small, replace(request, **{name: getattr(request, name) + h}), start=base)
        down = _optimum(small, replace(request, **{name: getattr(request, name) - h}), start=base)
        finite = (up.raw_solution - down.raw_solution) / (2 * h)
        error = np.linalg.norm(sensitivity.dx[:, k] - finite) / np.linalg.norm(finite)
        assert error < 0.02, f"{gait} d x / d {name}: relative error {error:.3g} against finite differences"


def test_predictor_one_grid_step_away_is_closer_than_the_entry(small):
    request = PlanRequest("two_phase", 0.5119, 0.4095, profile="paper")
    base = _optimum(small, request)
    point = PrimalDual(base.raw_solution, base.raw_multipliers["lam_g"], base.raw_multipliers["lam_x"])
    sensitivity = small.sensitivity(base)
    for change in ({"speed_m_s": 0.5119 * 1.04}, {"step_length_m": 0.4095 * 1.04}):  # the library's 4 % spacing
        target = replace(base.request, **change)
        resolved = _optimum(small, target, start=base)
        predicted = predict(point, sensitivity, base.request, target)
        to_entry = np.linalg.norm(base.raw_solution - resolved.raw_solution)
        to_prediction = np.linalg.norm(predicted.x - resolved.raw_solution)
        assert to_prediction < to_entry, (change, to_prediction, to_entry)


def test_a_request_answered_by_the_predictor_alone_passes_the_gate(tmp_path, params):
    """A one-point library (configured mesh, its sensitivities stored); a request 0.005 % away is answered by
    the prediction, judged by the unchanged gate, with no IPOPT solve; further away it is corrected."""
    grid = LibraryGrid(speeds_m_s=(0.5119,), step_lengths_m=(0.4095,), gaits=("two_phase",), profiles=("paper",))
    summary = build_library(tmp_path, grid, spec=PlannerSpec(), workers=1, neighbour_passes=0)
    assert summary.verified == 1
    planner = Planner()
    library = GaitLibrary.load(tmp_path)
    entry = library.entries[0]
    assert entry.load_arrays().sensitivity is not None and entry.raw_multipliers is not None
    planner.solver_for("two_phase", entry.counts, "paper").variant("predicted")  # as the node's warm-up does
    # 0.005 % away: the prediction's collocation violation grows with the square of the distance (measured at 0.01 %:
    # 4.6e-7 before the gate checked each joint's missing torque, 1.7e-6 since, the build's plan converging elsewhere
    # by 4e-3 in its residual; the tolerance is 1e-6).
    near = PlanRequest("two_phase", 0.5119 * 1.00005, 0.4095, profile="paper")
    found = plan_with_library(planner, library, near, check_reachable=False)
    assert found.source == "predictor", found.describe()
    plan = found.plan
    assert plan.solver.iterations == 0 and not plan.verification_failures
    thresholds = params.verification
    assert plan.verification["max_constraint_violation"] <= thresholds.collocation_violation
    assert plan.verification["max_dynamics_residual"] <= thresholds.dynamics_residual_rel
    assert plan.verification["periodicity_error"] <= thresholds.periodicity
    assert abs(plan.period_s - near.step_length_m / near.speed_m_s) < 1e-12  # fixed durations on their bounds
    # 0.2 % away (1 % before the gate checked each joint's missing torque: the build's refinement now splits other
    # intervals, and on this entry's mesh ten constraints enter the active set within 0.2 %, so that a prediction
    # 0.5-1 % away is no longer worth starting; measured 0.2 / 0.5 / 1 %: corrected in 6 / - / - iterations).
    farther = PlanRequest("two_phase", 0.5119 * 1.002, 0.4095, profile="paper")
    corrected = plan_with_library(planner, library, farther, check_reachable=False)
    assert corrected.source == "predictor_corrector", corrected.describe()
    # Against the start it replaces (IPOPT from the entry itself, same request): fewer iterations to the same
    # optimum. Measured: 6 against 23 (at 1 %, before: 15 against 21; the benchmark's radius rows have the other
    # offsets).
    start = planner.plan(farther, start_from=library.start_plan(planner, entry), check_reachable=False)
    assert corrected.plan.solver.iterations < start.solver.iterations, (corrected.plan.solver.iterations,
                                                                        start.solver.iterations)
    assert corrected.plan.solver.objective == pytest.approx(start.solver.objective, rel=1e-6)
