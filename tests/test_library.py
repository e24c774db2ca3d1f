"""The gait library: a tiny one built on a local Ray pool, planned from, resumed, and refused when stale."""

from __future__ import annotations

import json

import numpy as np
import pytest

from biped_planner.core.answer import plan_with_library
from biped_planner.core.config import load_planner
from biped_planner.core.library.build import build_library
from biped_planner.core.library.lookup import GaitLibrary
from biped_planner.core.library.maintain import merge_entries
from biped_planner.core.library.store import (
    FORMAT_VERSION,
    MANIFEST,
    LibraryEntry,
    LibraryError,
    LibraryGrid,
    config_hash,
    geometric_values,
)
from biped_planner.core.pool import PlannerSpec, run_all, shutdown
from biped_planner.core.request import PlanRequest
from biped_planner.core.solution import METRIC_NAMES, compute_metrics

pytestmark = pytest.mark.slow

# Two two-phase points around the paper case, 8 % apart in speed, in the default profile (the gate fails at 8
# intervals per phase: the configured first mesh is used).
GRID = LibraryGrid(speeds_m_s=(0.48, 0.52), step_lengths_m=(0.40,), gaits=("two_phase",),
                   profiles=(load_planner().default_profile,))
NEARBY = PlanRequest("two_phase", 0.505, 0.404)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The tiny library, built with 2 Ray workers; the summary of the build; a pool run on the same Ray."""
    path = tmp_path_factory.mktemp("library")
    try:
        summary = build_library(path, GRID, workers=2)
        pool_results = run_all(_default_profile, [1, 2, 3], workers=2, spec=PlannerSpec())
    finally:
        shutdown()
    return path, summary, pool_results


def test_geometric_grid_is_within_spacing_and_reachable(params):
    values = geometric_values(0.2, 0.6, 0.04)
    ratios = [b / a for a, b in zip(values, values[1:])]
    assert values[0] == 0.2 and values[-1] == 0.6 and max(ratios) <= 1.04 + 1e-6
    grid = LibraryGrid.spaced(params, 0.3)
    for point in grid.points(params):
        lo, hi = params.reachable_step_period_s
        assert lo <= point.step_length_m / point.speed_m_s <= hi


def test_pool_sequential_and_ray_agree(built):
    expected = [(n, load_planner().default_profile) for n in (1, 2, 3)]
    assert run_all(_default_profile, [1, 2, 3], workers=1) == built[2] == expected


def _default_profile(planner, n: int) -> tuple[int, str]:
    """A pool job that needs the worker's planner but no solve; results come back in job order."""
    return n, planner.params.default_profile


def test_build_stores_every_point_verified(built, params):
    path, summary, _ = built
    assert summary.total == summary.verified == 2 and summary.cold_solved == 2 and summary.neighbour_solved == 2
    manifest = json.loads((path / MANIFEST).read_text())
    assert manifest["format_version"] == FORMAT_VERSION == 2
    assert manifest["config_hash"] == config_hash(*_config(), GRID.profiles)
    for row in manifest["entries"]:  # format 2: multipliers and sensitivities with every verified entry
        entry = LibraryEntry.read(path / row["file"]).load_arrays()
        assert entry.raw_multipliers is not None and entry.sensitivity is not None
        assert entry.sensitivity.dx.shape == (entry.raw_solution.size, 2)
    assert {e["status"] for e in manifest["entries"]} == {"verified"}
    assert all((path / e["file"]).is_file() for e in manifest["entries"])
    # One mesh per gait (a library start never builds another NLP), unless the re-solve on it failed.
    own = [e for e in manifest["entries"] if e["own_mesh_reason"]]
    assert len({tuple(e["counts"]) for e in manifest["entries"] if not e["own_mesh_reason"]}) == 1, own


def test_grid_point_is_restored_without_a_solve(built, planner):
    library = GaitLibrary.load(built[0])
    answer = plan_with_library(planner, library, PlanRequest("two_phase", 0.52, 0.40))
    assert answer.source == "restored" and answer.distance == pytest.approx(0.0, abs=1e-9)
    assert answer.plan.solver.iterations == 0 and not answer.plan.verification_failures
    stored = next(e for e in library.entries if e.key == answer.entry_key)
    assert answer.plan.solver.objective == stored.objective
    # The stored metrics are reused (same solution, same keys): they equal a recomputation.
    assert set(answer.plan.metrics) == METRIC_NAMES
    fresh = compute_metrics(answer.plan, planner.params.verification)
    assert fresh == pytest.approx(answer.plan.metrics, rel=1e-12, abs=1e-15)


def test_restored_entries_are_kept_and_never_evict_solving_nlps(built, planner):
    library = GaitLibrary.load(built[0])
    assert library.restore_all(planner) == len(library)
    solving = list(planner._solvers)
    odd = library.entries[0]
    odd_counts = tuple(n + 2 for n in odd.counts)  # a mesh no request has solved on
    with pytest.raises(ValueError):  # the stored vector is not of that NLP's size: refused after the build
        planner.restore(odd.request, odd.mesh.resampled(odd_counts), odd.raw_solution)
    assert (odd.request.gait_type, odd_counts, odd.request.profile) in planner._checkers
    assert list(planner._solvers) == solving  # that NLP, built to judge, did not join (or evict) the solving ones
    first = plan_with_library(planner, library, library.entries[0].request)
    again = plan_with_library(planner, library, library.entries[0].request)
    assert first.source == again.source == "restored" and again.plan is first.plan  # gated once, kept


def test_nearby_request_starts_from_the_nearest_entry(built, planner):
    library = GaitLibrary.load(built[0])
    entry, distance = library.nearest(_validated(planner, NEARBY))
    assert entry.request.speed_m_s == 0.52 and 0 < distance < 1
    answer = plan_with_library(planner, library, NEARBY)
    cold = planner.plan(NEARBY)
    # from the entry: its prediction corrected by IPOPT, or the plain start when the prediction is no better
    assert answer.source in ("predictor_corrector", "library_start"), answer.describe()
    assert not answer.plan.verification_failures
    assert answer.plan.solver.iterations < cold.solver.iterations
    # Local optima lie within a few 1e-4 of each other: measured here, the start from the 0.52 m/s entry ends
    # 3.9e-4 above the cold solve (1.6e-4 when both are re-solved on the same mesh: another local optimum,
    # not the mesh). The benchmark counts the cases; here the answer must be one of those optima.
    relative = (answer.plan.solver.objective - cold.solver.objective) / cold.solver.objective
    print(f"library start vs cold: {relative:+.2e} relative ({answer.plan.solver.iterations} vs "
          f"{cold.solver.iterations} iterations)")
    assert relative <= 1e-3


def test_nearest_is_per_gait(built, planner):
    library = GaitLibrary.load(built[0])
    assert library.nearest(_validated(planner, PlanRequest("three_phase", 0.5, 0.4))) is None


def test_second_build_solves_nothing(built):
    path = built[0]
    before = {f.name: f.stat().st_mtime_ns for f in (path / "points").iterdir()}
    summary = build_library(path, GRID, workers=1)
    assert summary.cold_solved == summary.neighbour_solved == 0 and summary.verified == 2
    assert {f.name: f.stat().st_mtime_ns for f in (path / "points").iterdir()} == before


def test_merge_adds_the_plans_a_library_lacks_at_its_weight_and_nothing_else(built, tmp_path):
    """library merge: from a folder of the same config, the verified entries the library does not hold, at its
    weight (one at another weight is left out), only those beyond farther_than grid steps of every entry held when
    asked, copied with their arrays and loadable; again: nothing more; a folder of another config is refused."""
    import dataclasses
    import shutil

    source, target = tmp_path / "source", tmp_path / "target"
    shutil.copytree(built[0], source)
    shutil.copytree(built[0], target)
    manifest = json.loads((target / MANIFEST).read_text())
    dropped = manifest["entries"].pop()
    (target / dropped["file"]).unlink()
    (target / MANIFEST).write_text(json.dumps(manifest))
    other = LibraryEntry.read(source / dropped["file"]).load_arrays()
    other.request = dataclasses.replace(other.request, weight=0.9)
    other.key += "-w0.9"
    other.write(source / "points")

    # GRID's two speeds are one grid step apart: within 1.5 steps of the entry held, beyond 0.5.
    assert merge_entries(target, [source], farther_than=1.5) == []
    # At the end of a region row it is added all the same with region_ends (into a copy: the target goes on below).
    r = LibraryEntry.read(source / dropped["file"]).request
    ends = load_planner().with_overrides(reachable_profile_regions={
        r.profile: {r.gait_type: ((r.step_length_m, 0.5 * r.speed_m_s, r.speed_m_s),)}})
    at_end = tmp_path / "at_end"
    shutil.copytree(target, at_end)
    assert merge_entries(at_end, [source], params=ends, farther_than=1.5) == []
    assert merge_entries(at_end, [source], params=ends, farther_than=1.5, region_ends=True) == [dropped["key"]]
    assert merge_entries(target, [source], farther_than=0.5) == [dropped["key"]]
    assert merge_entries(target, [source]) == []
    library = GaitLibrary.load(target)
    merged = next(e for e in library.entries if e.key == dropped["key"]).load_arrays()
    original = LibraryEntry.read(source / dropped["file"]).load_arrays()
    assert np.array_equal(merged.raw_solution, original.raw_solution) and merged.mesh.counts == original.mesh.counts
    assert len(library.entries) == len(GaitLibrary.load(built[0]).entries)
    foreign = json.loads((source / MANIFEST).read_text())
    (source / MANIFEST).write_text(json.dumps({**foreign, "config_hash": "0" * 16}))
    with pytest.raises(LibraryError, match="built for config"):
        merge_entries(target, [source])


def test_remesh_moves_an_entry_onto_the_common_mesh_only_when_it_passes_there(built, tmp_path):
    """library remesh: with the common mesh set finer than the entries' own, each entry is re-solved there and
    lands on it (the gate passes on the restored plan) or keeps its own mesh naming that mesh; a second run has
    nothing left to do."""
    import shutil

    from biped_planner.core.library.maintain import remesh_entries
    from biped_planner.core.library.store import mesh_key, restore_entry
    from biped_planner.core.planner import Planner

    target = tmp_path / "lib"
    shutil.copytree(built[0], target)
    manifest = json.loads((target / MANIFEST).read_text())
    key = mesh_key("two_phase", GRID.profiles[0])
    own = {tuple(row["counts"]) for row in manifest["entries"]}
    first, *rest = (max(c) for c in zip(*own))
    common = (first + 10, *rest)  # 10 more intervals in the first phase than any entry, no fewer elsewhere
    manifest["common_counts"][key] = list(common)
    (target / MANIFEST).write_text(json.dumps(manifest))

    moved, kept, _ = remesh_entries(target)
    assert moved + kept == len(manifest["entries"]), (moved, kept)
    planner = Planner()
    for entry in GaitLibrary.load(target).entries:
        if entry.counts == common:
            assert restore_entry(planner, entry.load_arrays()).verification_failures == ()
        else:
            assert str(common) in entry.own_mesh_reason, entry.own_mesh_reason
    assert remesh_entries(target)[:2] == (0, 0)
    assert moved >= 1  # a finer mesh than its own holds a plan


def test_library_of_other_parameters_is_refused(built, params):
    robot, _ = _config()
    other = params.with_overrides(weight=0.25)
    with pytest.raises(LibraryError, match="rebuild"):
        GaitLibrary.load(built[0], robot, other)
    with pytest.raises(LibraryError, match="another folder"):
        build_library(built[0], GRID, spec=PlannerSpec(params=other), workers=1)


def test_a_build_may_add_profiles_to_a_library_but_never_drop_one(built):
    """A valid library is extended in place (its points stay solutions); a build that would drop a profile it
    holds from the index is refused before any solve."""
    from dataclasses import replace

    from biped_planner.core.library.build import check_folder

    other = next(p for p in ("paper", "robust") if p not in GRID.profiles)
    with pytest.raises(LibraryError, match="would drop"):
        build_library(built[0], replace(GRID, profiles=(other,)), workers=1)
    check_folder(built[0], replace(GRID, profiles=(*GRID.profiles, other)), *_config())  # accepted


def _config():
    from biped_planner.core.config import load_planner, load_robot

    return load_robot(), load_planner()


def _validated(planner, request: PlanRequest) -> PlanRequest:
    from biped_planner.core.request import validate_request

    return validate_request(request, planner.params)


def test_profile_constraints_count_only_for_the_profiles_a_library_holds():
    """Defining or changing another profile leaves a paper library valid; a library holding a profile is
    bound to that profile's constraints."""
    from biped_planner.core.config import ProfileParams

    robot, params = _config()
    paper_only = params.with_overrides(profiles=(("paper", ProfileParams()),), default_profile="paper",
                                       reachable_profile_regions={})
    assert config_hash(robot, params) == config_hash(robot, paper_only)
    both = ("paper", "robust")
    assert config_hash(robot, params, both) != config_hash(robot, params)
    steeper = params.with_overrides(profiles=(("paper", ProfileParams()),
                                              ("robust", ProfileParams(landing_cone_rate_1_s=30.0))))
    assert config_hash(robot, steeper) == config_hash(robot, params)
    assert config_hash(robot, steeper, both) != config_hash(robot, params, both)


def test_the_common_mesh_is_the_smallest_that_holds_most_points():
    """Per gait and profile: the fewest intervals that 90 % of the verified points fit in. A few points with a
    fine mesh in one phase (here (20, 60)) do not force the fine count into every phase."""
    from types import SimpleNamespace

    from biped_planner.core.library.build import common_counts

    def entry(counts, profile="robust", verified=True):
        return SimpleNamespace(verified=verified, counts=counts,
                               request=SimpleNamespace(gait_type="two_phase", profile=profile))

    entries = ([entry((40, 30))] * 12 + [entry((60, 30))] * 6 + [entry((20, 60))] + [entry((60, 60), verified=False)]
               + [entry((20, 20), profile="paper")] * 3)
    assert common_counts(entries) == {"two_phase/robust": (60, 30), "two_phase/paper": (20, 20)}
    assert common_counts(entries, coverage=1.0)["two_phase/robust"] == (60, 60)


def test_region_audit_probes_between_rows_and_plans_as_the_node_does(built, planner, params):
    """`library audit`: probes half-way between the region's rows, inside its interpolated span; a probe is
    planned from the library as the node plans it, and a request the planner refuses counts as no plan."""
    from biped_planner.analysis.region_audit import AuditJob, audit_jobs, audit_point, summary_lines
    from biped_planner.core.request import region_speed_span

    rows = params.region("two_phase", "robust")
    jobs = audit_jobs(params, "two_phase", "robust", fractions=(0.0, 0.5, 1.0))
    assert len(jobs) == 3 * (len(rows) - 1)
    for job in jobs:
        below = max(r[0] for r in rows if r[0] < job.step_length_m)
        above = min(r[0] for r in rows if r[0] > job.step_length_m)
        assert abs(job.step_length_m - 0.5 * (below + above)) < 1e-4
        lo, hi = region_speed_span(params, "two_phase", job.step_length_m, "robust")
        assert lo - 1e-4 <= job.speed_m_s <= hi + 1e-4
    library = GaitLibrary.load(built[0])
    profile = GRID.profiles[0]
    near = audit_point(planner, library, AuditJob("two_phase", profile, NEARBY.step_length_m, NEARBY.speed_m_s, 0.5))
    assert near.planned and near.source in ("predictor_corrector", "library_start")
    assert near.code == "success" and near.iterations > 0
    far = audit_point(planner, library, AuditJob("two_phase", profile, 0.40, 5.0, 1.5))
    assert not far.planned and far.code == "unreachable" and far.iterations == -1
    lines = summary_lines([near, far])
    assert lines[0].startswith(f"two_phase/{profile}: 1 of 2 points inside the region planned (")
    assert "1 from a library entry's prediction" in lines[0] or "1 from a library start" in lines[0], lines[0]
    assert lines[1].startswith("  no plan at 5 m/s x 0.4 m (150% of the span): unreachable")


def test_region_audit_refuses_a_library_it_cannot_use(tmp_path, capsys):
    """`library audit` with an unusable library stops with a clear error (it would measure the cold path)."""
    from biped_planner import cli

    assert cli.main(["library", "audit", "--library", str(tmp_path / "missing"), "--workers", "1"]) == 2
    assert "error: gait library not used" in capsys.readouterr().err


# --- the answer path's fallbacks, with real solves on the tiny library (issue 38) ------------------------------------
# Each answer is checked by the gate it had to pass and by Pinocchio's inverse dynamics of its published samples
# (analysis/id_audit: no equation shared with the planner), at the thresholds of tests/test_walk_physics.py.
ON_ENTRY = PlanRequest("two_phase", 0.52, 0.40)  # the 0.52 m/s entry's own point
BESIDE_ENTRY = PlanRequest("two_phase", 0.52005, 0.40)  # 1e-4 away: its prediction meets the collocation tolerance
# Measured on GRID: at 0.08 grid steps the prediction is 3x more feasible than the entry (corrected in 5 iterations);
# at 0.49 grid steps it is barely worse than the entry (3.0e-2 vs 2.3e-2, worth starting) and the corrector stops
# at PREDICTED_MAX_ITER.
CORRECTED = PlanRequest("two_phase", 0.518, 0.401)
CORRECTOR_STOPS = PlanRequest("two_phase", 0.50, 0.40)
# A gate stricter than planner.yaml's on the dynamics residual (1e-3): the 0.52 m/s entry (3.3e-4 on its mesh) fails
# it, a finer mesh passes it (1.8e-4 at (60, 20)). verification is not in the library's config hash: the library loads.
STRICT_DYNAMICS = 2.0e-4


def _audited(plan) -> None:
    from tests.test_walk_physics import assert_audited

    assert_audited(plan)


def _entry_for(library, planner, request):
    """The entry plan_with_library predicts from (the nearest, on the common mesh preferred)."""
    from biped_planner.core.answer import PREFER_COMMON_MESH_WITHIN

    return library.nearest(_validated(planner, request), on_common_mesh_within=PREFER_COMMON_MESH_WITHIN)[0]


def _strict_planner(params):
    from dataclasses import replace

    from biped_planner.core.planner import Planner

    strict = params.with_overrides(verification=replace(params.verification, dynamics_residual_rel=STRICT_DYNAMICS))
    return Planner(params=strict, ipopt_options={"ipopt.max_wall_time": 60.0})


def test_a_prediction_within_the_collocation_tolerance_is_the_answer_without_a_solve(built, planner):
    """predictor: the entry's stored sensitivities x the parameter change, judged by the gate, no IPOPT."""
    from biped_planner.core.answer import predict_from_entry

    library = GaitLibrary.load(built[0])
    entry = _entry_for(library, planner, BESIDE_ENTRY)
    library.start_plan(planner, entry)  # the entry's NLP is built (the answer path never builds one to predict)
    prediction = predict_from_entry(planner, entry, _validated(planner, BESIDE_ENTRY))
    assert prediction.violation <= planner.params.verification.collocation_violation < prediction.entry_violation
    answer = plan_with_library(planner, library, BESIDE_ENTRY)
    assert answer.source == "predictor" and answer.entry_key == entry.key, answer.describe()
    assert answer.solves == 0 and answer.plan.solver.iterations == 0 and answer.plan.mesh.counts == entry.counts
    assert answer.plan.request.speed_m_s == BESIDE_ENTRY.speed_m_s
    _audited(answer.plan)


def test_a_restored_entry_and_a_prediction_that_fail_the_gate_go_to_the_corrector(built, params):
    """Under a stricter gate the grid point's entry is refused when restored; its prediction at the same point (the
    entry itself) and one 1e-4 beside it meet the collocation tolerance but fail the dense check; both are answered
    by the corrector (IPOPT from the prediction), which refines the mesh until the stricter gate passes."""
    from biped_planner.core.answer import predict_from_entry
    from biped_planner.core.errors import VerificationError

    strict = _strict_planner(params)
    library = GaitLibrary.load(built[0], params=strict.params)
    entry = next(e for e in library.entries if e.request.speed_m_s == ON_ENTRY.speed_m_s)
    with pytest.raises(VerificationError, match=r"dynamics residual \(relative\)"):
        library.start_plan(strict, entry)
    for request in (ON_ENTRY, BESIDE_ENTRY):
        prediction = predict_from_entry(strict, entry, _validated(strict, request))
        assert prediction.violation <= strict.params.verification.collocation_violation and prediction.worth_starting
        with pytest.raises(VerificationError, match=r"dynamics residual \(relative\)"):
            strict.restore(_validated(strict, request), entry.mesh, prediction.point.x, prediction.objective)
        answer = plan_with_library(strict, library, request)
        assert answer.source == "predictor_corrector" and answer.entry_key == entry.key, answer.describe()
        # on the grid point the answer says its own entry was refused, and why
        assert ("own entry was refused" in answer.describe()) == (request is ON_ENTRY), answer.describe()
        assert answer.plan.mesh.counts != entry.counts and answer.plan.solver.rounds >= 2, answer.plan.mesh.counts
        assert answer.plan.verification["max_dynamics_residual"] <= STRICT_DYNAMICS
        _audited(answer.plan)


def test_a_corrector_that_stops_drops_to_the_plain_library_start(built, planner):
    """A prediction worth starting (not far less feasible than the entry) whose corrector needs more than
    PREDICTED_MAX_ITER iterations: IPOPT stops it, and the plain start from the entry answers."""
    from biped_planner.core.answer import predict_from_entry
    from biped_planner.core.planner import PREDICTED_MAX_ITER

    library = GaitLibrary.load(built[0])
    entry = _entry_for(library, planner, CORRECTOR_STOPS)
    library.start_plan(planner, entry)
    prediction = predict_from_entry(planner, entry, _validated(planner, CORRECTOR_STOPS))
    assert prediction.worth_starting and prediction.violation > planner.params.verification.collocation_violation
    answer = plan_with_library(planner, library, CORRECTOR_STOPS)
    assert answer.source == "library_start" and answer.entry_key == entry.key, answer.describe()
    assert "the corrector stopped: SolverFailedError" in answer.prediction, answer.prediction
    assert f"after {PREDICTED_MAX_ITER} iterations" in answer.prediction, answer.prediction
    assert answer.plan.solver.iterations > 0
    _audited(answer.plan)


def test_without_the_predictor_a_request_starts_from_the_entry_itself(built, planner):
    """library_predictor false (plan_with_library(predictor=False)): no prediction is tried, the plain library
    start answers, where the predictor's corrector answers with it; both are optima of the same request."""
    library = GaitLibrary.load(built[0])
    with_predictor = plan_with_library(planner, library, CORRECTED)
    without = plan_with_library(planner, library, CORRECTED, predictor=False)
    assert with_predictor.source == "predictor_corrector", with_predictor.describe()
    assert without.source == "library_start" and without.prediction == "", without.describe()
    assert "predictor" not in without.describe()
    assert without.entry_key == with_predictor.entry_key
    assert without.plan.solver.iterations > with_predictor.plan.solver.iterations
    relative = abs(without.plan.solver.objective / with_predictor.plan.solver.objective - 1)
    print(f"predictor off vs on: {relative:.1e} relative objective, {without.plan.solver.iterations} vs "
          f"{with_predictor.plan.solver.iterations} iterations")
    assert relative <= 1e-3
    _audited(without.plan)
    _audited(with_predictor.plan)


def test_the_predictor_runs_in_a_fresh_process_too(built):
    """A fresh planner (no NLP built on the entry's mesh yet) predicts all the same: the entry's restore builds the
    NLP the prediction is judged on (before, the first request beside an entry silently went to the plain start)."""
    from biped_planner.core.planner import Planner

    fresh = Planner(ipopt_options={"ipopt.max_wall_time": 60.0})
    answer = plan_with_library(fresh, GaitLibrary.load(built[0]), CORRECTED)
    assert answer.source == "predictor_corrector", answer.describe()


def test_a_restored_entry_meets_the_independent_re_check(built, planner):
    """restored: a grid point's stored entry, judged by this process's gate (no solve), and re-checked by
    Pinocchio's inverse dynamics of its published samples."""
    library = GaitLibrary.load(built[0])
    answer = plan_with_library(planner, library, ON_ENTRY)
    assert answer.source == "restored" and answer.plan.solver.iterations == 0
    _audited(answer.plan)
