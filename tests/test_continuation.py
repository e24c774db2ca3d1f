"""Continuation (issue 23): the run-time path through plan_with_library, the map driver on a tiny grid
(converges, resumable), the binding constraint of a refused point, and UNREACHABLE messages that name it."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest
import yaml

from biped_planner.analysis.feasibility import reachable_section, write_continuation_docs
from biped_planner.core.answer import plan_with_library
from biped_planner.core.config import default_config_dir, load_planner
from biped_planner.core.continuation import (
    BOUND_FAMILIES,
    ROW_FAMILIES,
    ContinuationError,
    binding,
    binding_family,
    multiplier_families,
)
from biped_planner.core.errors import PlannerError, SolverFailedError, UnreachableRequestError
from biped_planner.core.library.continuation_map import run_map
from biped_planner.core.library.lookup import GaitLibrary
from biped_planner.core.library.store import POINTS_DIR, GridPoint, LibraryEntry, LibraryGrid
from biped_planner.core.planner import Planner
from biped_planner.core.request import PlanRequest, refused_points, validate_request

# Three-phase, robust profile, at the shipped library's 0.2898 m row: 0.6 m/s starts from a library entry;
# 0.45 m/s (25 % slower) is reached from 0.6 by continuation. With IPOPT capped at 30 iterations the direct
# jump 0.6 -> 0.45 does not converge and 15 % steps do (measured: 3 solves, ~6 s).
STEP_M = 0.2898
SEEDED, CONTINUED = GridPoint("three_phase", "robust", 0.6, STEP_M), GridPoint("three_phase", "robust", 0.45, STEP_M)
FEW_ITERATIONS = 30
# A region row pair that holds 0.45 m/s at 0.2898 m (the shipped region starts at 0.6 m/s there).
ROWS = {"three_phase": ((0.25, 0.3, 1.2), (0.35, 0.3, 1.2))}


@pytest.fixture(scope="module")
def seeded_map(tmp_path_factory, shipped_library):
    """A one-point map (0.6 m/s x 0.2898 m, seeded from the shipped library): a gait library of one entry."""
    path = tmp_path_factory.mktemp("map1")
    grid = LibraryGrid((0.6,), (STEP_M,), ("three_phase",), ("robust",))
    summary = run_map(path, grid, library=shipped_library, workers=1)
    assert summary.per_gait == {"three_phase/robust": "1/1"}
    return path


def test_map_converges_and_resumes(tmp_path, seeded_map, shipped_library):
    grid = LibraryGrid((CONTINUED.speed_m_s, SEEDED.speed_m_s), (STEP_M,), ("three_phase",), ("robust",))
    (tmp_path / POINTS_DIR).mkdir()
    shutil.copy(seeded_map / POINTS_DIR / f"{SEEDED.key}.npz", tmp_path / POINTS_DIR)  # as if stopped after it
    t0 = time.perf_counter()
    summary = run_map(tmp_path, grid, library=shipped_library, workers=1)
    assert summary.per_gait == {"three_phase/robust": "2/2"} and summary.jobs == 1  # only the point left
    continued = LibraryEntry.read(tmp_path / POINTS_DIR / f"{CONTINUED.key}.npz")
    assert continued.verified and continued.source.startswith(f"continuation from {SEEDED.key}")
    assert continued.tried == (SEEDED.key,)
    again = run_map(tmp_path, grid, library=shipped_library, workers=1)  # nothing changes: nothing solved
    assert again.jobs == 0 and again.per_gait == summary.per_gait
    assert len(GaitLibrary.load(tmp_path)) == 2  # the map folder is a gait library
    assert time.perf_counter() - t0 < 120


def test_a_paper_map_seeds_from_robust_entries_with_seed_profiles(tmp_path, seeded_map):
    """The robust profile is the paper one plus the landing cone, so a robust plan starts a paper point; without
    seed_profiles a library with no paper entry seeds nothing (no job, nothing cold)."""
    grid = LibraryGrid((SEEDED.speed_m_s,), (STEP_M,), ("three_phase",), ("paper",))
    robust_only = GaitLibrary.load(seeded_map)
    unseeded = run_map(tmp_path / "own", grid, library=robust_only, workers=1)
    assert unseeded.jobs == 0 and unseeded.per_gait == {"three_phase/paper": "0/1"}
    summary = run_map(tmp_path / "cross", grid, library=robust_only, workers=1, seed_profiles=("paper", "robust"))
    assert summary.per_gait == {"three_phase/paper": "1/1"} and summary.jobs == 1
    paper_key = GridPoint("three_phase", "paper", SEEDED.speed_m_s, STEP_M).key
    entry = LibraryEntry.read(tmp_path / "cross" / POINTS_DIR / f"{paper_key}.npz")
    assert entry.verified and entry.request.profile == "paper"
    assert entry.source.startswith(f"library entry {SEEDED.key}"), entry.source
    # Rendered as the paper profile's page; planner.yaml gets its rows beside the robust ones.
    reachable = write_continuation_docs(tmp_path / "cross", grid, tmp_path / "docs", "cmd")
    assert not (tmp_path / "docs" / "feasibility.md").exists()
    page = (tmp_path / "docs" / "feasibility_paper.md").read_text()
    assert "## three_phase, paper: 1 of 1 verified" in page and "## The paper profile's map" in page
    assert "Why points stay refused" not in page  # the robust map's notes stay on its own page
    assert reachable["profile"] == "paper" and reachable["region"]["three_phase"] == [[STEP_M, 0.6, 0.6]]
    current = yaml.safe_load((default_config_dir() / "planner.yaml").read_text())["reachable"]
    section = yaml.safe_load(reachable_section(reachable, current))["reachable"]
    assert section["region_by_profile"]["paper"]["three_phase"] == [[STEP_M, 0.6, 0.6]]
    assert section["region_by_profile"]["robust"] == {
        g: [list(r) for r in load_planner().region(g, "robust")] for g in ("two_phase", "three_phase")}
    # the map's points verified only at a fallback weight: this map has none; the robust map's stay as they were
    assert reachable["fallback"] == {} and not section["fallback_by_profile"]["paper"]
    assert section["fallback_by_profile"]["robust"] == current["fallback_by_profile"]["robust"]


def test_the_fallback_rows_are_the_grid_points_verified_only_at_a_fallback_weight():
    from biped_planner.analysis.feasibility import ContinuationCell, fallback_rows

    def cell(speed, how, verified=True, edge=False):
        return ContinuationCell("two_phase", "robust", 0.4, speed, verified, "verified" if verified else "refused",
                                how, 60, 1.0, None, edge=edge)

    cells = [cell(0.2, "continuation from k in 3 solves at objective weight 0.9"), cell(0.3, "library entry k"),
             cell(0.25, "continuation from k in 2 solves at objective weight 0.9", edge=True),
             cell(0.4, "refused", verified=False)]
    assert fallback_rows(cells) == {"two_phase": [[0.4, 0.2, 0.9]]}
    assert [c.weight for c in cells] == [0.9, None, 0.9, None]


def test_a_request_that_fails_cold_is_planned_by_continuation(seeded_map):
    params = load_planner().with_overrides(reachable_profile_regions={"robust": ROWS})
    planner = Planner(params=params, ipopt_options={"ipopt.max_iter": FEW_ITERATIONS})
    request = PlanRequest("three_phase", CONTINUED.speed_m_s, STEP_M)
    validate_request(request, params)  # inside the region
    with pytest.raises(PlannerError):
        planner.plan(request)  # the cold path fails
    library = GaitLibrary.load(seeded_map, params=params)
    found = plan_with_library(planner, library, request)
    assert found.source == "continuation" and found.entry_key == SEEDED.key and found.solves >= 2
    assert found.plan.verification_failures == () and found.plan.request.speed_m_s == CONTINUED.speed_m_s
    assert "SolverFailedError" in found.fallback_reason and "continuation" in found.describe()
    from tests.test_walk_physics import assert_audited

    assert_audited(found.plan)  # the continuation's answer, re-checked by Pinocchio's inverse dynamics
    with pytest.raises(PlannerError):  # without continuation: library start, then cold, both fail
        plan_with_library(planner, library, request, continuation=False)


def test_binding_constraint_from_multipliers(seeded_map):
    planner = Planner()
    entry = LibraryEntry.read(seeded_map / POINTS_DIR / f"{SEEDED.key}.npz").load_arrays()
    assert entry.raw_multipliers  # the map keeps them: a refused neighbour's binding reads them
    plan = planner.restore(entry.request, entry.mesh, entry.raw_solution, raw_multipliers=entry.raw_multipliers)
    shares = multiplier_families(planner, plan)
    known = {f for f, _ in ROW_FAMILIES.values()} | {f for f, _ in BOUND_FAMILIES.values()}
    assert shares and set(shares) <= known and sum(shares.values()) == pytest.approx(1.0)
    assert list(shares.values()) == sorted(shares.values(), reverse=True)
    cause = SolverFailedError("Infeasible_Problem_Detected", 50, 1.0)
    error = ContinuationError("stopped", cause, plan, (0.6, STEP_M), 3, 0.5)
    text = binding(planner, error)
    assert binding_family(text) == next(iter(shares)) and "Infeasible_Problem_Detected" in text
    assert error.code == cause.code  # the node maps the last step's code


def test_outside_the_region_refused_at_once_with_its_binding_constraint():
    params = load_planner()
    refused = [(gait, r) for gait in ("two_phase", "three_phase")
               for r in refused_points(params, gait, params.default_profile)]
    if not refused:
        pytest.skip("planner.yaml names no refused point of the continuation map")
    gait, (step, speed, family) = refused[0]
    t0 = time.perf_counter()
    with pytest.raises(UnreachableRequestError) as info:
        validate_request(PlanRequest(gait, speed, step), params)
    assert time.perf_counter() - t0 < 0.5  # no solve
    assert f"bound by the {family}" in str(info.value) and f"{speed:g} m/s x {step:g} m" in str(info.value)


def test_another_region_cites_no_foreign_map():
    params = load_planner().with_overrides(reachable_profile_regions={"robust": ROWS})
    assert refused_points(params, "three_phase", "robust") == ()
    with pytest.raises(UnreachableRequestError) as info:
        validate_request(PlanRequest("three_phase", 0.2, 0.3), params)
    assert "bound by" not in str(info.value)


def test_intermediate_requests_are_geometric(seeded_map):
    """continue_to's path: speeds and step lengths of the intermediate requests are log-linear and each step at
    most 15 %."""
    seen: list[tuple[float, float]] = []

    class Recorder:
        max_wall_time_s = 60.0

        def plan(self, request, **_kwargs):
            seen.append((request.speed_m_s, request.step_length_m))
            return type("P", (), {"request": request})()

    from biped_planner.core.continuation import MAX_STEP_LOG, continue_to

    start = type("P", (), {"request": PlanRequest("three_phase", 0.6, 0.3)})()
    continue_to(Recorder(), start, PlanRequest("three_phase", 0.2, 0.4))
    logs = np.log([(0.6, 0.3)] + seen)
    assert seen[-1] == (0.2, 0.4) and np.all(np.abs(np.diff(logs, axis=0)) <= MAX_STEP_LOG + 1e-12)


def test_edges_are_probed_beyond_the_last_verified_speed(tmp_path, seeded_map):
    """run_edges: from a row's slowest verified speed toward a refused grid point below it, probes 15 % apart by
    continuation; the rendered region row ends at the last verified probe (grid coverage unchanged)."""
    from biped_planner.analysis.feasibility import continuation_cells, region_columns
    from biped_planner.core.library.continuation_map import EDGE_FACTOR, edge_points, run_edges

    grid = LibraryGrid((0.3, SEEDED.speed_m_s), (STEP_M,), ("three_phase",), ("robust",))
    (tmp_path / POINTS_DIR).mkdir()
    shutil.copy(seeded_map / POINTS_DIR / f"{SEEDED.key}.npz", tmp_path / POINTS_DIR)
    slow = GridPoint("three_phase", "robust", 0.3, STEP_M)  # stands for a refused grid point
    refused = LibraryEntry(slow.key, validate_request(slow.request(), load_planner(), False), "solver_failed",
                           binding="landing cone (test)", source="refused")
    refused.write(tmp_path / POINTS_DIR)
    assert run_edges(tmp_path, grid, workers=1, probes=2) == 2
    probes = sorted(p.speed_m_s for p in edge_points(tmp_path, grid))
    assert probes == [round(round(0.6 / EDGE_FACTOR, 4) / EDGE_FACTOR, 4), round(0.6 / EDGE_FACTOR, 4)]
    cells = continuation_cells(tmp_path, grid)
    assert [c.edge for c in cells] == [False, True, True, False] and all(c.verified for c in cells[1:])
    assert region_columns(cells, "three_phase") == [[STEP_M, probes[0], 0.6]]
    assert run_edges(tmp_path, grid, workers=1, probes=2) == 0  # resumed: nothing left


def test_a_wider_box_carries_an_earlier_renders_refusals_and_reports_the_inner_grid(tmp_path, seeded_map):
    """`library map --extra-speeds/--extra-steps` keeps the inner grid's values (their point files are reused);
    `--carry-refused` stores an earlier render's refused point, tried from the neighbours it verified there, so the
    rounds do not solve it again from them; the page gives the inner grid's coverage beside the whole box's."""
    import argparse
    import json

    from biped_planner.analysis.feasibility import CARRIED, carried_refusals
    from biped_planner.analysis.library_cli import map_grid

    args = argparse.Namespace(speed_range=[0.1, 1.3], n_speeds=10, step_range=[0.15, 0.65], n_steps=10,
                              extra_speeds=[1.5, 0.05], extra_steps=[0.7, 0.1], gait=None, profile="robust")
    wide = map_grid(args)
    inner = map_grid(argparse.Namespace(**{**vars(args), "extra_speeds": [], "extra_steps": []}))
    assert wide.speeds_m_s == (0.05, *inner.speeds_m_s, 1.5)
    assert wide.step_lengths_m == (0.1, *inner.step_lengths_m, 0.7)

    cell = {"gait": "three_phase", "profile": "robust", "step_length_m": STEP_M, "max_intervals": 0,
            "min_margin_m": None, "edge": False, "backoff": False}
    earlier = tmp_path / "feasibility.json"
    earlier.write_text(json.dumps({"cells": [
        {**cell, "speed_m_s": 0.45, "verified": False, "code": "solver_failed", "how": "refused", "time_s": 99.0,
         "binding": "friction cone (test)"},
        {**cell, "speed_m_s": 0.6, "verified": True, "code": "verified", "how": "L", "time_s": 2.0, "binding": ""}]}))
    grid = LibraryGrid((CONTINUED.speed_m_s, SEEDED.speed_m_s), (STEP_M,), ("three_phase",), ("robust",))
    (carried,) = carried_refusals(earlier, grid, load_planner())
    assert (carried.key, carried.tried, carried.binding) == (CONTINUED.key, (SEEDED.key,), "friction cone (test)")
    assert carried.source == CARRIED and not carried.verified and carried.solve_time_s == 99.0

    folder = tmp_path / "wide"
    (folder / POINTS_DIR).mkdir(parents=True)
    shutil.copy(seeded_map / POINTS_DIR / f"{SEEDED.key}.npz", folder / POINTS_DIR)
    carried.write(folder / POINTS_DIR)
    summary = run_map(folder, grid, library=None, workers=1)
    assert summary.jobs == 0 and summary.per_gait == {"three_phase/robust": "1/2"}
    write_continuation_docs(folder, grid, tmp_path / "docs", "cmd", inner=((0.2, 0.3), (0.5, 0.7)))
    page = (tmp_path / "docs" / "feasibility.md").read_text()
    assert "## three_phase, robust: 1 of 2 verified (50%); inside 0.2-0.3 m x 0.5-0.7 m/s 1 of 1 (100%)" in page
    assert "friction cone (test)" in page
