"""Stored walk pieces (core.library.pieces): a walk at a stored gait is assembled from restored steps without a
solve and is right on every 1 kHz sample; a piece is used only where it is the walk's own step; the nearest
stored gait within a tolerance; standing anchors the store covers; a piece index for another walk section is not
used; a piece built here is the one the shipped library holds."""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import replace

import numpy as np
import pytest

from biped_planner.core.config import load_planner
from biped_planner.core.errors import InvalidRequestError
from biped_planner.core.gaits import free_coordinates
from biped_planner.core.library.lookup import GaitLibrary
from biped_planner.core.library.pieces import build_pieces, library_steps
from biped_planner.core.library.store import PIECES_MANIFEST, load_pieces, piece_key
from biped_planner.core.urdf import DEFAULT_JOINT_NAMES
from biped_planner.core.walk import WalkRequest, WalkSegment, plan_walk, toe_off_state, validate_walk

GAIT, SPEED, STEP = "two_phase", 0.457496, 0.379355  # a robust entry: initiation and termination stored
JOINTS = list(DEFAULT_JOINT_NAMES)


def _request(segments=((SPEED, STEP, 2),), tolerance: float = 0.0) -> WalkRequest:
    return WalkRequest(GAIT, tuple(WalkSegment(*s) for s in segments), profile="robust", grid_tolerance=tolerance)


@pytest.fixture(scope="module")
def steps(planner, shipped_library):
    found = library_steps(planner, shipped_library, _request())
    assert found is not None and shipped_library.pieces, shipped_library.pieces_message
    return found


@pytest.fixture(scope="module")
def stored_walk(planner, shipped_library, library_periodic, steps):
    return plan_walk(planner, _request(), periodic=library_periodic, stored=steps)


def test_a_walk_at_a_stored_gait_is_assembled_without_a_solve(stored_walk, params):
    kinds = [s.kind for s in stored_walk.steps]
    assert kinds == ["initiation", "periodic", "periodic", "termination"]
    assert [s.answer_path for s in stored_walk.steps] == ["stored", "restored", "restored", "stored"]
    assert all(s.plan.solver.iterations == 0 for s in stored_walk.steps)
    assert stored_walk.timings_s["transient_s"] == 0.0
    periodic = stored_walk.steps[1].plan
    state = np.asarray(toe_off_state(periodic))
    init_end, term_start = stored_walk.steps[0].plan.phases[-1], stored_walk.steps[-1].plan.phases[0]
    # the stored steps meet the periodic step where the gate holds them (its toe-off state is their boundary
    # state): the termination's start in all seven coordinates, the initiation's end in those its last phase
    # leaves free (the others are held by its contacts), to the gate's periodicity tolerance
    tol = params.verification.periodicity
    free = list(free_coordinates(init_end.phase))
    assert np.max(np.abs(init_end.q[free, -1] - state[free])) <= tol
    assert np.max(np.abs(init_end.qd[free, -1] - state[[7 + i for i in free]])) <= tol
    assert np.max(np.abs(term_start.q[:, 0] - state[:7])) <= tol
    assert np.max(np.abs(term_start.qd[:, 0] - state[7:])) <= tol


def test_a_stored_walk_rests_at_both_ends_and_agrees_with_inverse_dynamics_at_1_khz(stored_walk, robot):
    from biped_planner.analysis.id_audit import audit
    from tests.test_walk_physics import COP_M, EFFORT_SHARE, NEWTON_N, assert_walk_audited

    s = stored_walk.samples(1000.0, JOINTS)
    for i in (0, -1):
        assert np.max(np.abs(s.velocities[:, i])) <= 1e-6 and np.max(np.abs(s.accelerations[:, i])) <= 1e-2
    a = audit(s)
    kinds = np.array([stored_walk.steps[k].kind for k in s.step_index])
    for kind in ("initiation", "periodic", "termination"):
        sel = kinds == kind
        assert np.max(np.abs(a.effort_error_n_m[:, sel]) / a.peak_effort_n_m[:, None]) <= EFFORT_SHARE, kind
        assert np.max(np.abs(a.newton_residual[:, sel])) <= NEWTON_N, kind
        assert np.max(np.abs(a.cop_error_m[sel])) <= COP_M, kind
    assert_walk_audited(stored_walk)  # every gate criterion, re-checked from the samples


def test_a_piece_is_used_only_as_the_walks_own_step(stored_walk, steps, params):
    from biped_planner.core.library.pieces import piece_request

    periodic = stored_walk.steps[1].plan
    request = piece_request(params, periodic, "termination")
    assert steps.transient(request, periodic, None) is not None
    moved = replace(periodic, phases=[replace(periodic.phases[0], qd=periodic.phases[0].qd + 1e-6),
                                      *periodic.phases[1:]])  # not the entry's own solution: planned instead
    assert steps.transient(piece_request(params, moved, "termination"), moved, None) is None
    assert steps.transient(replace(request, landing_m=request.landing_m * 1.01), periodic, None) is None
    assert steps.transient(replace(request, weight=0.2), periodic, None) is None


def test_grid_tolerance_walks_the_nearest_stored_gait(steps, params):
    near = WalkSegment(0.47, 0.39, 3)
    assert steps.snap(near, 0.07) == WalkSegment(SPEED, STEP, 3)
    assert steps.snap(near, 0.01) == near  # 2.7 % off in speed: outside 1 %
    for bad in (-0.01, 0.5, True, float("nan")):
        with pytest.raises(InvalidRequestError) as err:
            validate_walk(_request(tolerance=bad), params)
        assert err.value.field == "grid_tolerance"


def test_standing_anchors_are_stored_gaits_within_the_start_and_stop_limits(steps, shipped_library, params):
    limits = params.walk
    fast = WalkSegment(limits.max_start_stop_speed_m_s, 0.5, 0)
    for stop, kind in ((False, "initiation"), (True, "termination")):
        a = steps.anchor(fast, stop)
        entry = shipped_library.exact(replace(stored_request(shipped_library), speed_m_s=a.speed_m_s,
                                              step_length_m=a.step_length_m))
        assert entry is not None and piece_key(entry.key, kind) in shipped_library.pieces
        assert a.speed_m_s <= limits.max_start_stop_speed_m_s
        assert not stop or a.step_length_m <= limits.max_stop_step_length_m


def stored_request(library: GaitLibrary):
    return next(e.request for e in library.entries if e.request.gait_type == GAIT and e.request.profile == "robust")


def test_pieces_built_for_another_walk_section_are_not_used(shipped_library, params, tmp_path):
    shutil.copy(shipped_library.path / PIECES_MANIFEST, tmp_path / PIECES_MANIFEST)
    found, _ = load_pieces(tmp_path, shipped_library.manifest, params)
    assert found  # the same index, read from elsewhere: used
    m = json.loads((tmp_path / PIECES_MANIFEST).read_text())
    (tmp_path / PIECES_MANIFEST).write_text(json.dumps({**m, "walk_hash": "0" * 16}))
    found, message = load_pieces(tmp_path, shipped_library.manifest, params)
    assert found == {} and "rebuild" in message


def test_a_piece_built_here_is_the_stored_one_and_the_build_resumes(planner, shipped_library, tmp_path):
    """The build plans the step as plan_walk does (same request, same start): the objective it finds is the
    shipped piece's; a second build solves nothing."""
    entry = next(e for e in shipped_library.entries if e.key == f"{GAIT}-robust-v{SPEED:.6f}-L{STEP:.6f}")
    tiny = GaitLibrary(tmp_path, shipped_library.manifest, [entry])
    summary = build_pieces(tiny, kinds=("initiation",))
    assert (summary.total, summary.verified, summary.solved) == (1, 1, 1)
    built, _ = load_pieces(tmp_path, shipped_library.manifest, planner.params)
    key = piece_key(entry.key, "initiation")
    shipped = shipped_library.pieces[key]
    assert built[key].request == shipped.request
    assert abs(built[key].objective - shipped.objective) <= 1e-6 * abs(shipped.objective)
    assert build_pieces(tiny, kinds=("initiation",)).solved == 0


def test_an_unstored_segment_starts_and_stops_through_the_nearest_stored_gait(steps):
    near = WalkSegment(0.47, 0.39, 2)
    for stop in (False, True):
        assert steps.via(WalkSegment(SPEED, STEP, 2), stop) is None  # stored itself: walked directly
        assert steps.via(near, stop) == WalkSegment(SPEED, STEP, 0)
    assert steps.via(WalkSegment(0.5, 0.6, 2), stop=True) is None  # every stored stop is > 10 % shorter


def test_a_walk_between_grid_points_starts_and_stops_through_stored_steps(planner, library_periodic, steps, robot):
    """Off the grid: the stored initiation into the nearest stored gait, a transition to the segment, its
    periodic step, a transition back, the stored termination; every step through the gate, every 1 kHz sample
    agreeing with inverse dynamics, both ends at rest."""
    from tests.test_walk_physics import assert_walk_audited

    walk = plan_walk(planner, _request(((0.47, 0.39, 1),)), periodic=library_periodic, stored=steps)
    assert [(s.kind, s.answer_path) for s in walk.steps] == [
        ("initiation", "stored"), ("transition", "transient"), ("periodic", walk.steps[2].answer_path),
        ("transition", "transient"), ("termination", "stored")]
    assert walk.steps[2].plan.request.speed_m_s == 0.47 and walk.steps[2].answer_path != "stored"
    s = walk.samples(1000.0, JOINTS)
    for i in (0, -1):
        assert np.max(np.abs(s.velocities[:, i])) <= 1e-6 and np.max(np.abs(s.accelerations[:, i])) <= 1e-2
    assert_walk_audited(walk)  # effort, Newton, CoP and every gate criterion, re-checked from the samples


FASTER = 0.521293  # the next grid speed: its entry's transitions from and to SPEED x STEP are stored


def test_a_walk_between_neighbouring_stored_gaits_is_all_stored_steps(planner, library_periodic, steps, params):
    walk = plan_walk(planner, _request(((SPEED, STEP, 1), (FASTER, STEP, 1))), periodic=library_periodic,
                     stored=steps)
    assert [(s.kind, s.answer_path) for s in walk.steps] == [
        ("initiation", "stored"), ("periodic", "restored"), ("transition", "stored"), ("periodic", "restored"),
        ("termination", "stored")]
    assert all(s.plan.solver.iterations == 0 for s in walk.steps)
    src, dst = walk.steps[1].plan, walk.steps[3].plan
    trans = walk.steps[2].plan
    # the stored transition starts in the source's toe-off state and ends in the destination's (free coordinates)
    tol = params.verification.periodicity
    assert np.max(np.abs(trans.phases[0].q[:, 0] - np.asarray(toe_off_state(src))[:7])) <= tol
    free = list(free_coordinates(trans.phases[-1].phase))
    assert np.max(np.abs(trans.phases[-1].q[free, -1] - np.asarray(toe_off_state(dst))[free])) <= tol
    # the other way round is another piece; a transition between plans that are not the entries' own is planned
    from biped_planner.core.request import validate_request
    from biped_planner.core.walk import transition_requests

    base = validate_request(src.request, params, check_reachable=False)
    assert steps.transient(transition_requests(base, dst, src)[0], dst, src) is not None
    moved = replace(dst, phases=[replace(dst.phases[0], q=dst.phases[0].q + 1e-6), *dst.phases[1:]])
    assert steps.transient(transition_requests(base, src, moved)[0], src, moved) is None


def test_a_walk_between_stored_gaits_passes_through_stored_gaits_when_their_transitions_are_stored(
        planner, library_periodic, steps):
    """0.457 x 0.379 -> 0.594 x 0.434 (two grid steps in speed): no transition between them is stored, but one into
    0.521 x 0.379 and one from there: the walk passes through that gait (no steps of its own) and solves nothing;
    the route is the shortest; every step through the gate and the independent re-check."""
    from tests.test_walk_physics import assert_walk_audited

    fast, long_step = 0.593987, 0.434023
    a, b = WalkSegment(SPEED, STEP, 1), WalkSegment(fast, long_step, 1)
    assert steps.route(a, b) == (WalkSegment(FASTER, STEP, 0),)
    assert steps.route(a, WalkSegment(FASTER, STEP, 1)) == ()  # a stored transition itself: nothing between
    assert steps.route(a, WalkSegment(0.5, STEP, 1)) is None  # not a stored gait
    walk = plan_walk(planner, _request(((SPEED, STEP, 1), (fast, long_step, 1))), periodic=library_periodic,
                     stored=steps)
    assert [(s.kind, s.answer_path) for s in walk.steps][:5] == [
        ("initiation", "stored"), ("periodic", "restored"), ("transition", "stored"), ("transition", "stored"),
        ("periodic", "restored")]
    assert all(s.plan.solver.iterations == 0 for s in walk.steps) and walk.timings_s["transient_s"] == 0.0
    through = walk.steps[2].plan.request
    assert (through.speed_m_s, through.step_length_m) == (FASTER, STEP)  # the first hop, at its destination's timing
    assert walk.steps[2].plan.request.end_state == walk.steps[3].plan.request.start_state
    assert_walk_audited(walk)


def _recorded_infeasible(library) -> tuple[str, tuple[float, float], tuple[float, float]]:
    """A transition the pieces build (or a refresh) found infeasible at either end's timing, whose way back is stored:
    (gait, (speed, step) from, (speed, step) to), read from the library's own record (which ones stay infeasible
    changes as the library is refreshed)."""
    from biped_planner.core.library.store import read_pieces

    verified, failed, _ = read_pieces(library.path, library.manifest, load_planner())
    ends = re.compile(r"(\w+)-robust-v([\d.]+)-L([\d.]+)-to-v([\d.]+)-L([\d.]+)-transition")
    for key in sorted(failed):
        gait, v0, l0, v1, l1 = ends.fullmatch(key).groups()
        if f"{gait}-robust-v{v1}-L{l1}-to-v{v0}-L{l0}-transition" in verified:
            return gait, (float(v0), float(l0)), (float(v1), float(l1))
    pytest.skip("the shipped library records no infeasible transition whose way back is stored")


def test_a_transition_infeasible_at_both_timings_is_split_at_a_periodic_state_half_way(planner, library_periodic,
                                                                                         shipped_library):
    """A transition the library records as infeasible at either end's timing (not stored; today three-phase 0.457 m/s
    x 0.434 m -> 0.521 m/s x 0.497 m): plan_walk splits it at the periodic gait half-way (geometric) without trying it
    again and walks the two halves (stored where the pieces hold them, else planned); every step through the gate and
    the independent re-check."""
    from tests.test_walk_physics import assert_walk_audited

    gait, start, end = _recorded_infeasible(shipped_library)
    segments = ((*start, 1), (*end, 1))
    request = WalkRequest(gait, tuple(WalkSegment(*s) for s in segments), profile="robust")
    steps = library_steps(planner, shipped_library, request)
    asked = _transition(planner, library_periodic, start, end, gait)
    assert steps.transient(*asked) is None  # not stored
    # the pieces build found it infeasible: the walk splits it at once; the other way round is stored, not infeasible
    back = _transition(planner, library_periodic, end, start, gait)
    assert steps.infeasible(*asked) and not steps.infeasible(*back)
    plan_request, src, dst = asked
    moved = replace(dst, phases=[replace(dst.phases[0], q=dst.phases[0].q + 1e-6), *dst.phases[1:]])
    assert not steps.infeasible(plan_request, src, moved)  # not the entry's own plan: tried as usual
    walk = plan_walk(planner, request, periodic=library_periodic, stored=steps)
    kinds = [s.kind for s in walk.steps]
    first = start[0]
    i = next(k for k, s in enumerate(walk.steps) if s.kind == "periodic" and s.plan.request.speed_m_s == first)
    assert kinds[i + 1:i + 3] == ["transition", "transition"] and walk.steps[i + 3].kind == "periodic", kinds
    left, right = walk.steps[i + 1].plan.request, walk.steps[i + 2].plan.request
    # the halves meet in one state, the half-way gait's toe-off state: neither end's
    assert left.start_state == toe_off_state(walk.steps[i].plan) and right.end_state == toe_off_state(
        walk.steps[i + 3].plan)
    assert left.end_state == right.start_state
    assert left.end_state not in (left.start_state, right.end_state)
    mid = round((first * end[0]) ** 0.5, 6)  # at the half-way gait's timing, or the neighbour's
    assert {round(left.speed_m_s, 6), round(right.speed_m_s, 6)} <= {first, mid, end[0]}, (left, right)
    assert_walk_audited(walk)


def _transition(planner, periodic, src: float | tuple[float, float], dst: float | tuple[float, float],
                gait: str = GAIT):
    """(request, src, dst) of the transition between two library gaits (their own plans): each a speed at STEP, or
    (speed, step length)."""
    from biped_planner.core.request import PlanRequest, validate_request
    from biped_planner.core.walk import transition_requests

    ends = [g if isinstance(g, tuple) else (g, STEP) for g in (src, dst)]
    src_plan, dst_plan = (periodic(PlanRequest(gait, v, step, profile="robust"))[0] for v, step in ends)
    base = validate_request(src_plan.request, planner.params, check_reachable=False)
    return transition_requests(base, src_plan, dst_plan)[0], src_plan, dst_plan
