"""The reachable region from the continuation map (issue 23): every point the map refuses is refused before any
solve, citing its own binding constraint; requests drawn inside the region are answered as the node answers them
(the shipped gait library's entry restored, or a start from the nearest entry, or continuation), and every
SUCCESS is within the gate's thresholds on an independent dense check (tests/test_gate.py)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from biped_planner.core.answer import plan_with_library
from biped_planner.core.config import load_planner
from biped_planner.core.errors import PlannerError, UnreachableRequestError
from biped_planner.core.gaits import GAIT_TYPES
from biped_planner.core.library.lookup import GaitLibrary
from biped_planner.core.request import PlanRequest, refused_points, region_speed_span, validate_request
from tests.test_gate import assert_within_thresholds

PARAMS = load_planner()
PROFILE = PARAMS.default_profile
REFUSED = [(profile, gait, *r) for profile in PARAMS.profile_names for gait in GAIT_TYPES
           for r in refused_points(PARAMS, gait, profile)]
REQUESTS_PER_GAIT = 2  # the property's sample: a handful of requests, library starts (seconds each)
LIBRARY_STEPS = 1.0  # drawn requests lie within this many library grid steps of an entry (the node's start)


def _region_rows(gait: str) -> tuple:
    return PARAMS.region(gait, PROFILE)


@pytest.mark.skipif(not REFUSED, reason="planner.yaml names no refused point of the continuation map")
@pytest.mark.parametrize("profile,gait,step,speed,family", REFUSED,
                         ids=[f"{p}-{g}-{v:g}x{s:g}" for p, g, s, v, _ in REFUSED])
def test_every_refused_map_point_is_refused_at_once_with_its_binding(profile, gait, step, speed, family):
    """Each point the map refuses (planner.yaml reachable.refused_by_profile) lies outside the region rows, and a
    request there is refused before any solve, naming that point and its binding constraint family."""
    t0 = time.perf_counter()
    with pytest.raises(UnreachableRequestError) as info:
        validate_request(PlanRequest(gait, speed, step, profile=profile), PARAMS)
    assert time.perf_counter() - t0 < 0.5  # no solve
    message = str(info.value)
    assert f"{speed:g} m/s x {step:g} m, is bound by the {family}" in message, message


def test_region_rows_hold_no_refused_point():
    """The region is the map's verified runs: no refused map point lies inside a row's speed span."""
    for profile, gait, step, speed, family in REFUSED:
        span = region_speed_span(PARAMS, gait, step, profile)
        assert span is None or not span[0] - 1e-9 <= speed <= span[1] + 1e-9, (profile, gait, step, speed, family)


def _draw(library: GaitLibrary, gait: str, rng: np.random.Generator, n: int) -> list[PlanRequest]:
    """n requests uniform over the gait's region rows (step length, then speed within the span there), kept when
    the shipped library holds an entry within LIBRARY_STEPS grid steps (the node's library start)."""
    rows = _region_rows(gait)
    out: list[PlanRequest] = []
    for _ in range(1000):
        if len(out) == n:
            break
        step = float(rng.uniform(rows[0][0], rows[-1][0]))
        span = region_speed_span(PARAMS, gait, step, PROFILE)
        if span is None or span[1] <= span[0]:
            continue
        request = validate_request(PlanRequest(gait, round(float(rng.uniform(*span)), 4), round(step, 4),
                                               profile=PROFILE), PARAMS)
        found = library.nearest(request)
        if found is not None and found[1] <= LIBRARY_STEPS:
            out.append(request)
    return out


# Requests of the draw below that the region holds and the node's path refuses, each with its error code and why.
REGION_REFUSALS: dict[tuple[str, float, float], tuple[str, str]] = {}


@pytest.mark.slow
@pytest.mark.parametrize("gait", GAIT_TYPES)
def test_random_requests_inside_the_region_succeed_within_the_thresholds(planner, shipped_library, gait):
    """Property: every request drawn inside the region and planned as the node plans it (plan_with_library) is a
    SUCCESS that passes an independent dense check of the gate's thresholds, or a refusal named in REGION_REFUSALS
    with its code and why; any other refusal fails, naming the request."""
    rng = np.random.default_rng(23 + GAIT_TYPES.index(gait))
    requests = _draw(shipped_library, gait, rng, REQUESTS_PER_GAIT)
    assert len(requests) == REQUESTS_PER_GAIT, "the region and the shipped library do not overlap"
    answered, unnamed = 0, []
    for request in requests:
        key = (gait, round(request.speed_m_s, 4), round(request.step_length_m, 4))
        try:
            found = plan_with_library(planner, shipped_library, request)
        except PlannerError as exc:
            assert exc.code and str(exc)
            if REGION_REFUSALS.get(key, (None,))[0] != exc.code:
                unnamed.append(f"{key}: {exc.code}: {exc}")
            continue
        plan = found.plan
        assert plan.verification_failures == () and found.source in (
            "restored", "predictor", "predictor_corrector", "library_start", "continuation", "objective_fallback",
            "cold")
        assert math.isclose(plan.request.speed_m_s, request.speed_m_s)
        assert math.isclose(plan.request.step_length_m, request.step_length_m)
        assert_within_thresholds(plan, PARAMS)
        answered += 1
    assert not unnamed, "refused inside the region: " + "; ".join(unnamed)
    assert answered, "no request inside the region was planned"


def test_far_round_starts_from_the_nearest_verified_point():
    """run_map --far: a refused point without a verified grid neighbour starts once from the verified point nearest
    in grid steps (here a diagonal one); points with a verified neighbour and points tried from it already get no far
    start."""
    from biped_planner.core.library.continuation_map import far_starts
    from biped_planner.core.library.store import GridPoint, LibraryEntry, LibraryGrid

    grid = LibraryGrid((0.2, 0.4, 0.6), (0.15, 0.3, 0.45), ("two_phase",), ("robust",))
    points = [GridPoint("two_phase", "robust", v, s) for s in grid.step_lengths_m for v in grid.speeds_m_s]
    verified = {(0.6, 0.45), (0.6, 0.3)}

    def entry(p: GridPoint, tried: tuple[str, ...] = ()) -> LibraryEntry:
        request = validate_request(p.request(), PARAMS, check_reachable=False)
        return LibraryEntry(p.key, request, "verified" if (p.speed_m_s, p.step_length_m) in verified else "timeout",
                            tried=tried)

    entries = {p.key: entry(p) for p in points}
    starts = {(p.speed_m_s, p.step_length_m): (s.request.speed_m_s, s.request.step_length_m)
              for p, s in far_starts(grid, points, entries)}
    # (0.2, 0.45), (0.2, 0.3), (0.2, 0.15) and (0.4, 0.15): no verified neighbour; the nearest verified is (0.6, 0.3)
    # or (0.6, 0.45) (one grid step in log speed and in log step length weigh alike); (0.4, 0.45), (0.4, 0.3) and
    # (0.6, 0.15) have a verified neighbour.
    assert starts == {(0.2, 0.45): (0.6, 0.45), (0.2, 0.3): (0.6, 0.3), (0.2, 0.15): (0.6, 0.3),
                      (0.4, 0.15): (0.6, 0.3)}
    slow = GridPoint("two_phase", "robust", 0.2, 0.45)
    entries[slow.key] = entry(slow, tried=(GridPoint("two_phase", "robust", 0.6, 0.45).key,))
    assert (0.2, 0.45) not in {(p.speed_m_s, p.step_length_m) for p, _ in far_starts(grid, points, entries)}


def test_a_step_shorter_than_the_foot_plans_with_the_zmp_inside_the_hull(planner):
    """0.5 m/s x 0.15 m (the foot is 0.16 m long): in double support the rear toe is ahead of the front heel, the
    support polygon is the hull of the two, and the plan passes the gate and the independent dense check."""
    from biped_planner.core.model import POINT_NAMES

    request = PlanRequest("two_phase", 0.5, 0.15, profile=PROFILE)
    assert planner.robot.foot.length_m > request.step_length_m
    plan = planner.plan(request)  # inside the region: no check_reachable override
    assert plan.verification_failures == ()
    assert_within_thresholds(plan, PARAMS)
    dsp1 = next(ph for ph in plan.phases if ph.phase.support_polygon == ("swing_toe", "support_heel"))
    pts = np.asarray(plan.model.points(dsp1.interpolate(np.array([0.5 * dsp1.duration]))["q"])).reshape(2, 10)
    rear_toe, front_heel = pts[0, POINT_NAMES.index("swing_toe")], pts[0, POINT_NAMES.index("support_heel")]
    assert rear_toe > front_heel + 0.005  # the feet overlap in x by 1 cm



def test_fallback_weights_apply_only_to_a_request_without_a_weight_and_differ_from_the_default():
    """objective.fallback_weights: tried after the configured weight fails, only when the request names none (a
    request's own weight is planned at that weight or refused); a fallback equal to the default is a ConfigError."""
    from dataclasses import replace

    from biped_planner.core.answer import fallback_weights
    from biped_planner.core.config import _validate_planner
    from biped_planner.core.errors import ConfigError

    assert PARAMS.fallback_weights and PARAMS.weight not in PARAMS.fallback_weights
    assert fallback_weights(PlanRequest("two_phase", 0.3, 0.4), PARAMS) == PARAMS.fallback_weights
    assert fallback_weights(PlanRequest("two_phase", 0.3, 0.4, weight=PARAMS.weight), PARAMS) == ()
    with pytest.raises(ConfigError, match="fallback_weights"):
        _validate_planner(replace(PARAMS, fallback_weights=(PARAMS.weight,)))
    with pytest.raises(ConfigError, match="fallback_weights"):
        _validate_planner(replace(PARAMS, fallback_weights=(1.5,)))


def test_retry_points_start_from_the_earlier_renders_verified_neighbours(tmp_path):
    """library map --retry-refused: each refused grid point of the earlier render, with its binding, starts from its
    verified grid neighbours there (nearest first, at most RETRY_STARTS), else from the nearest verified point;
    verified, never-attempted and edge cells are not retried."""
    import json

    from biped_planner.analysis.feasibility import RETRY_STARTS, retry_points
    from biped_planner.core.library.store import LibraryGrid

    grid = LibraryGrid((0.2, 0.4, 0.6), (0.15, 0.3, 0.45), ("two_phase",), ("robust",))
    verified = {(0.6, 0.45), (0.6, 0.3), (0.4, 0.3), (0.2, 0.3)}

    def cell(v: float, s: float, how: str = "", edge: bool = False) -> dict:
        ok = (v, s) in verified
        return {"gait": "two_phase", "profile": "robust", "step_length_m": s, "speed_m_s": v, "verified": ok,
                "code": "verified" if ok else "timeout", "how": how or ("cold" if ok else "refused"),
                "max_intervals": 20, "time_s": 1.0, "min_margin_m": None, "binding": "" if ok else f"b{v}x{s}",
                "edge": edge}

    cells = [cell(v, s) for v in grid.speeds_m_s for s in grid.step_lengths_m if (v, s) != (0.6, 0.15)]
    cells += [cell(0.6, 0.15, how="not attempted"), cell(0.5, 0.45, edge=True)]
    (tmp_path / "feasibility.json").write_text(json.dumps({"cells": cells}))
    retry = {(p.speed_m_s, p.step_length_m): ([(q.speed_m_s, q.step_length_m) for q in starts], why)
             for p, starts, why in retry_points(tmp_path / "feasibility.json", grid)}
    assert set(retry) == {(0.2, 0.15), (0.4, 0.15), (0.2, 0.45), (0.4, 0.45)}
    assert retry[(0.4, 0.45)] == ([(0.6, 0.45), (0.4, 0.3)], "b0.4x0.45")  # both neighbours (equidistant: grid order)
    assert retry[(0.2, 0.15)] == ([(0.2, 0.3)], "b0.2x0.15")
    assert retry[(0.4, 0.15)] == ([(0.4, 0.3)], "b0.4x0.15")
    assert all(len(starts) <= RETRY_STARTS for starts, _ in retry.values())
    # --retry-all-weights: the default weight again (no binding carried), a joint limit's gate refusal first, then
    # fastest first, longest step first.
    for c in cells:
        if (c["speed_m_s"], c["step_length_m"]) == (0.2, 0.45):
            c["binding"] = "joint velocity limit (gate figure 3.84 x its threshold); landing cone (28% of ...)"
    (tmp_path / "feasibility.json").write_text(json.dumps({"cells": cells}))
    again = retry_points(tmp_path / "feasibility.json", grid, all_weights=True)
    assert [(p.speed_m_s, p.step_length_m) for p, _, _ in again] == [(0.2, 0.45), (0.4, 0.45), (0.4, 0.15),
                                                                      (0.2, 0.15)]
    assert {why for _, _, why in again} == {""}


def _fake_solves(monkeypatch, succeed_at: list, map_distance: float, entry_distance: float = 0.5):
    """Fakes for plan_with_library's run-time path: every planner.plan fails the gate; continue_to answers (in 3
    solves) at the weights in succeed_at and stops otherwise; the library holds one entry entry_distance away and
    every map point is map_distance away. Returns (planner, library, calls: ("plan" | "continue", weight))."""
    from types import SimpleNamespace

    import biped_planner.core.answer as answer
    from biped_planner.core.continuation import ContinuationError
    from biped_planner.core.errors import VerificationError

    calls: list[tuple[str, float]] = []

    class FakePlanner:
        params = PARAMS

        def plan(self, request, **_kwargs):
            calls.append(("plan", request.weight))
            raise VerificationError("fails the gate")

    class FakeLibrary:
        entry = SimpleNamespace(key="e", mesh=None)

        def nearest(self, request, **_kwargs):
            return self.entry, entry_distance

        def nearest_k(self, request, k):
            return [(self.entry, entry_distance)]

        def exact(self, request, found):
            return None

        def distances_to(self, request, points):
            return np.full(len(points), map_distance)

        def start_plan(self, planner, entry):
            return "start"

    def fake_continue_to(planner, start, request, **_kwargs):
        calls.append(("continue", request.weight))
        if request.weight not in succeed_at:
            raise ContinuationError("stopped", None, start, (0.0, 0.0), 1, 0.5)
        return SimpleNamespace(plan=SimpleNamespace(request=request), solves=3)

    monkeypatch.setattr(answer, "continue_to", fake_continue_to)
    return FakePlanner(), FakeLibrary(), calls


def test_plan_with_library_falls_back_to_the_fallback_weights_after_the_default_weight_fails(monkeypatch):
    """The run-time path (plan_with_library): the library start and the continuation at the configured weight fail,
    then continuation at each fallback weight answers (source objective_fallback, the plan's request at that
    weight); a request with a weight of its own goes to the cold path instead. Fakes stand in for the solves."""
    from biped_planner.core.errors import VerificationError

    first = PARAMS.fallback_weights[0]
    planner, library, calls = _fake_solves(monkeypatch, [first], map_distance=9.0)  # no map point near: no hint
    request = PlanRequest("two_phase", 0.3, 0.4, profile=PROFILE)
    found = plan_with_library(planner, library, request, predictor=False, check_reachable=False)
    assert found.source == "objective_fallback" and found.plan.request.weight == first and found.solves == 3
    assert calls == [("plan", None), ("continue", PARAMS.weight), ("continue", first)]  # plan() fills the default
    assert f"objective weight {first:g}" in found.describe()
    calls.clear()
    with pytest.raises(VerificationError):  # its own weight: no fallback, the cold path's refusal
        plan_with_library(planner, library, PlanRequest("two_phase", 0.3, 0.4, weight=PARAMS.weight, profile=PROFILE),
                          predictor=False, check_reachable=False)
    assert calls == [("plan", PARAMS.weight), ("continue", PARAMS.weight), ("plan", PARAMS.weight)]


def test_where_the_map_verified_only_a_fallback_weight_that_weight_is_tried_first(monkeypatch):
    """A request nearer a map point verified only at a fallback weight (planner.yaml fallback_by_profile) than any
    library entry: after the library start at the default weight fails, the continuation at that weight comes
    before the default weight's; when it fails too, the default weight's continuation follows. Fakes stand in for
    the solves."""
    import biped_planner.core.answer as answer
    from biped_planner.core.errors import VerificationError

    first = PARAMS.fallback_weights[0]
    succeed_at = [first]
    planner, library, calls = _fake_solves(monkeypatch, succeed_at, map_distance=0.3, entry_distance=1.0)
    monkeypatch.setattr(answer, "fallback_points",
                        lambda params, gait, profile: ((0.6, 0.25, first), (0.3, 1.0, first)))
    request = PlanRequest("three_phase", 0.25, 0.6, profile=PROFILE)
    found = plan_with_library(planner, library, request, predictor=False, check_reachable=False)
    assert found.source == "objective_fallback" and found.plan.request.weight == first
    assert calls == [("plan", None), ("continue", first)]  # no continuation at the default weight
    assert found.describe() == (f"planned at objective weight {first:g} by continuation from library entry e in 3 "
                                "steps after the library start failed, that weight before the default's "
                                "continuation: the map verified only that weight at 0.25 m/s x 0.6 m, 0.30 grid "
                                "steps away (the nearest library entry: 1.00) (VerificationError: fails the gate)")
    calls.clear()
    succeed_at[:] = [PARAMS.weight]  # the hinted weight fails: then the default weight's continuation
    found = plan_with_library(planner, library, request, predictor=False, check_reachable=False)
    assert found.source == "continuation"
    assert calls == [("plan", None), ("continue", first), ("continue", PARAMS.weight)]
    calls.clear()
    with pytest.raises(VerificationError):  # a weight of its own: no hint, no fallback
        plan_with_library(planner, library, PlanRequest("three_phase", 0.25, 0.6, weight=0.7, profile=PROFILE),
                          predictor=False, check_reachable=False)
    assert calls == [("plan", 0.7), ("continue", 0.7), ("plan", 0.7)]


def test_the_weight_hint_uses_the_shipped_map_and_library(shipped_library):
    """On the shipped library and planner.yaml: a request beside a point the paper map verified only at w 0.9
    (three_phase 0.2333 m/s x 0.5944 m) gets the hint; the paper case, a library entry, does not."""
    from biped_planner.core.answer import map_weight_hint
    from biped_planner.core.request import fallback_points

    points = fallback_points(PARAMS, "three_phase", "paper")
    assert (0.5944, 0.2333, PARAMS.fallback_weights[0]) in points
    for speed, step, hinted in ((0.25, 0.6, True), (PARAMS.paper_speed_m_s, PARAMS.paper_step_length_m, False)):
        request = PlanRequest("three_phase", speed, step, profile="paper")
        validated = validate_request(request, PARAMS)
        _, distance = shipped_library.nearest(validated)
        hint = map_weight_hint(shipped_library, PARAMS, request, validated, distance)
        assert (hint is not None) == hinted, (speed, step, hint, distance)
        if hinted:
            assert hint[0] == PARAMS.fallback_weights[0] and "at 0.2333 m/s x 0.5944 m" in hint[1]
    named = PlanRequest("three_phase", 0.25, 0.6, weight=PARAMS.weight, profile="paper")
    assert map_weight_hint(shipped_library, PARAMS, named, validate_request(named, PARAMS), 9.0) is None


def test_the_continuation_starts_from_the_nearest_entries_whatever_their_mesh(monkeypatch):
    """The library start prefers an entry on the common mesh (no NLP to build) even when it is farther; when that
    start fails, the continuation starts from the nearest entry, whatever its mesh (the closest plan: at the box's
    fast long steps the common-mesh entry is over a grid step farther than the map's own plan), then from the next
    nearest (CONTINUATION_STARTS). Fakes stand in for the solves."""
    from types import SimpleNamespace

    import biped_planner.core.answer as answer
    from biped_planner.core.continuation import ContinuationError
    from biped_planner.core.errors import VerificationError

    nearest, second = SimpleNamespace(key="near", mesh=None), SimpleNamespace(key="second", mesh=None)
    on_common = SimpleNamespace(key="common", mesh=None)
    starts: list[str] = []
    failing: set[str] = set()

    class FakePlanner:
        params = PARAMS

        def plan(self, request, start_from=None, **_kwargs):
            starts.append(f"plan from {start_from}")
            raise VerificationError("fails the gate")

    class FakeLibrary:
        def nearest(self, request, on_common_mesh_within=None):
            return (nearest, 0.44) if on_common_mesh_within is None else (on_common, 1.33)

        def nearest_k(self, request, k):
            return [(nearest, 0.44), (second, 0.45), (on_common, 1.33)][:k]

        def exact(self, request, found):
            return None

        def distances_to(self, request, points):  # every map point farther than the entry: no weight hint
            return np.full(len(points), 9.0)

        def start_plan(self, planner, entry):
            return entry.key

    def fake_continue_to(planner, start, request, **_kwargs):
        starts.append(f"continue from {start}")
        if start in failing:
            raise ContinuationError("stopped", None, start, (0.0, 0.0), 1, 0.5)
        return SimpleNamespace(plan=SimpleNamespace(request=request), solves=2)

    monkeypatch.setattr(answer, "continue_to", fake_continue_to)
    assert answer.CONTINUATION_STARTS == 2
    request = PlanRequest("three_phase", 1.44, 0.67, profile=PROFILE)
    found = plan_with_library(FakePlanner(), FakeLibrary(), request, predictor=False, check_reachable=False)
    assert starts == ["plan from common", "continue from near"]
    assert (found.source, found.entry_key, found.distance) == ("continuation", "near", 0.44)
    starts.clear()
    failing.add("near")  # the nearest plan fails the gate at the request: the next one is tried at the same weight
    found = plan_with_library(FakePlanner(), FakeLibrary(), request, predictor=False, check_reachable=False)
    assert starts == ["plan from common", "continue from near", "continue from second"]
    assert (found.source, found.entry_key) == ("continuation", "second")
    assert "continuation from near" in found.fallback_reason


@pytest.mark.slow
def test_a_point_refused_at_the_default_weight_verifies_at_the_fallback_weight(planner):
    """The map's fallback (map_point, as `library map --retry-refused` runs it): two_phase 0.2333 m/s x 0.3722 m,
    refused by the continuation map at w = 0.5 (a contact force step inside a phase; docs/feasibility.md), planned
    from a shipped library entry (restored, no solve) at the fallback weight; the stored plan is at that weight and
    passes the independent dense check of the gate's thresholds."""
    from biped_planner.core.library.continuation_map import MapJob, map_point
    from biped_planner.core.library.store import GridPoint, restore_entry

    target = GridPoint("two_phase", PROFILE, 0.2333, 0.3722)
    start = GridPoint("two_phase", PROFILE, 0.2714, 0.289809)  # a shipped library entry
    entry = map_point(planner, MapJob(target, None, start_points=(start,), earlier_binding="refused at w = 0.5",
                                      max_path_s=120.0))
    assert entry.verified, entry.binding
    assert entry.request.weight == PARAMS.fallback_weights[0]
    assert f"objective weight {PARAMS.fallback_weights[0]:g}" in entry.source
    plan = restore_entry(planner, entry)
    assert plan.verification_failures == ()
    assert_within_thresholds(plan, PARAMS)


@pytest.mark.slow
def test_a_joint_velocity_limit_overshot_between_points_is_backed_off_until_the_plan_passes(planner):
    """The joint-limit back-off (docs/model.md), as the map found it (map_point, `library map --retry-refused
    --retry-all-weights`): three_phase 1.3 m/s x 0.4833 m at the default weight, by continuation from its verified
    grid neighbour 1.1667 m/s x 0.4833 m (planned through the shipped library): a refinement round tightens the
    velocity rows at the collocation points (0.49 rad/s measured), the answer passes the independent dense check, and
    at its collocation points every joint rate stays the back-off inside the limit. (The map's own example, 1.3 m/s x
    0.5389 m, is refused since the gate samples the landing cone's onset: 1.87 x its threshold there.)"""
    from biped_planner.core.library.continuation_map import MapJob, map_point
    from biped_planner.core.library.store import GridPoint, restore_entry
    from biped_planner.core.model import JOINT_MATRIX

    target = GridPoint("three_phase", PROFILE, 1.3, 0.4833)
    entry = map_point(planner, MapJob(target, None, start_points=(GridPoint("three_phase", PROFILE, 1.1667, 0.4833),),
                                      max_path_s=120.0))
    assert entry.verified, entry.binding
    assert entry.request.weight == PARAMS.weight and "objective weight" not in entry.source
    backoff = entry.bound_backoff.get("joint_velocity_limit", 0.0)
    assert 0.0 < backoff <= PARAMS.mesh.max_joint_velocity_backoff_rad_s, entry.bound_backoff
    plan = restore_entry(planner, entry)
    assert plan.bound_backoff == entry.bound_backoff and plan.verification_failures == ()
    assert_within_thresholds(plan, PARAMS)
    vmax, tol = planner.robot.joint_limits.velocity_rad_s, PARAMS.verification.collocation_violation
    fastest = max(float(np.abs(JOINT_MATRIX @ ph.qd).max()) for ph in plan.phases)
    assert fastest <= vmax - backoff + tol
