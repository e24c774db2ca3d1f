"""Walks beyond one segment (issue 38): a speed change (a transition step between two periodic gaits) ending
"walking", then a second walk continued from its end_state, faster than a walk may stop from, to standing through a
stop anchor. Every step passed the gate, each step starts where the one before ended, the continued walk starts at
the first one's end state and ends at rest, and Pinocchio's inverse dynamics of every 1 kHz sample agrees with the
published efforts, transitions and the stop from the anchor included."""

from __future__ import annotations

import numpy as np
import pytest

from biped_planner.analysis.id_audit import audit
from biped_planner.core.gaits import free_coordinates
from biped_planner.core.urdf import DEFAULT_JOINT_NAMES
from biped_planner.core.walk import WalkRequest, WalkSegment, plan_walk, toe_off_state
from tests.test_walk_physics import COP_M, EFFORT_SHARE, NEWTON_N

pytestmark = pytest.mark.slow
JOINTS = list(DEFAULT_JOINT_NAMES)
# A speed change within walk.max_change_per_transition, into the paper case. (Ending at 0.56 m/s x 0.43 m instead, the
# continued walk's termination is Infeasible_Problem_Detected, before this round's standing changes too: 69 iterations
# then, 185 now; a stop from there is a known gap, not what this test is about.)
FIRST = (WalkSegment(0.45, 0.38, 1), WalkSegment(0.5119, 0.4095, 1))
# Faster than walk.max_start_stop_speed_m_s (0.55): the stop goes through a standing anchor at that speed (plan_walk,
# _standing_anchor), its steps at most walk.max_stop_step_length_m (0.45) long. docs/walking.md's "paper case, then
# faster" stops so too.
SECOND = (WalkSegment(0.62, 0.45, 1),)


@pytest.fixture(scope="module")
def walks(planner, library_periodic):
    first = plan_walk(planner, WalkRequest("two_phase", FIRST, end="walking"), periodic=library_periodic)
    second = plan_walk(planner, WalkRequest("two_phase", SECOND, start="walking", start_state=first.end_state),
                       periodic=library_periodic)
    return first, second


def test_a_speed_change_has_a_transition_and_every_step_passed_the_gate(walks, params):
    first, second = walks
    kinds = [s.kind for s in first.steps]
    assert kinds[0] == "initiation" and "transition" in kinds and kinds[-1] == "periodic", kinds
    assert first.end_state is not None and len(first.end_state) == 14
    assert [s.kind for s in second.steps][-1] == "termination"
    for walk in walks:
        for s in walk.steps:
            assert not s.plan.verification_failures, (s.kind, s.plan.verification_failures)
            closure = s.plan.verification.get("boundary_error", s.plan.verification.get("periodicity_error"))
            assert closure <= params.verification.periodicity, s.kind
        # each step starts where the one before ended (the free coordinates of the ending phase)
        for a, b in zip(walk.steps[:-1], walk.steps[1:]):
            end, start = a.plan.phases[-1], b.plan.phases[0]
            free = list(free_coordinates(end.phase))
            assert np.allclose(end.q[free, -1], start.q[free, 0], atol=1e-6), (a.kind, b.kind)
            assert np.allclose(end.qd[free, -1], start.qd[free, 0], atol=1e-6), (a.kind, b.kind)
    # the transition lands on the second segment's periodic state, numerically (not the same object)
    i = [s.kind for s in first.steps].index("transition")
    assert np.allclose(toe_off_state(first.steps[i + 1].plan), toe_off_state(first.periodic_plans[-1]), atol=1e-9)
    assert first.steps[i].plan.request.speed_m_s != first.steps[i - 1].plan.request.speed_m_s or \
        first.steps[i].plan.request.step_length_m != first.steps[i - 1].plan.request.step_length_m


def test_the_continued_walk_starts_at_the_end_state_and_ends_at_rest(walks):
    first, second = walks
    assert np.allclose(toe_off_state(second.steps[0].plan), first.end_state, atol=1e-6)
    s = second.samples(1000.0, JOINTS)
    assert np.max(np.abs(s.velocities[:, -1])) <= 1e-6 and np.max(np.abs(s.accelerations[:, -1])) <= 1e-2


@pytest.mark.parametrize("which", (0, 1))
def test_every_sample_agrees_with_an_independent_inverse_dynamics(walks, which):
    walk = walks[which]
    s = walk.samples(1000.0, JOINTS)
    a = audit(s)
    kinds = np.array([walk.steps[k].kind for k in s.step_index])
    for kind in dict.fromkeys(kinds):
        sel = kinds == kind
        assert a.worst_effort_share(sel) <= EFFORT_SHARE, kind
        assert np.max(np.abs(a.newton_residual[:, sel])) <= NEWTON_N, kind
        assert np.max(np.abs(a.cop_error_m[sel])) <= COP_M, kind


def test_a_stop_from_a_segment_too_fast_to_stop_from_goes_through_a_standing_anchor(walks, params):
    """The continued walk's segment is faster than a walk may stop from: a transition leads from it to the anchor's
    periodic state (at the stop speed, steps no longer than the stop limit, no steps of its own), and the termination
    starts there, not from the segment's own steps."""
    _, second = walks
    limits = params.walk
    assert SECOND[0].speed_m_s > limits.max_start_stop_speed_m_s  # what the test is about
    assert [s.kind for s in second.steps] == ["transition", "periodic", "transition", "termination"]
    segment, anchor = second.periodic_plans[0], second.periodic_plans[-1]
    assert len(second.periodic_plans) == 2
    assert (segment.request.speed_m_s, segment.request.step_length_m) == (SECOND[0].speed_m_s, SECOND[0].step_length_m)
    assert anchor.request.speed_m_s == pytest.approx(limits.max_start_stop_speed_m_s)
    assert anchor.request.step_length_m <= limits.max_stop_step_length_m + 1e-9
    assert not anchor.verification_failures
    periodic = [s for s in second.steps if s.kind == "periodic"]
    assert len(periodic) == SECOND[0].steps  # the anchor has no steps of its own: the segment's steps only
    assert all(s.plan.request.speed_m_s == SECOND[0].speed_m_s for s in periodic)
    # the second transition leaves the segment's periodic state and ends in the anchor's, where the termination starts
    transition, termination = second.steps[2].plan, second.steps[3].plan
    assert np.allclose(toe_off_state(transition), toe_off_state(segment), atol=1e-6)
    assert np.allclose(toe_off_state(termination), toe_off_state(anchor), atol=1e-6)
    assert not np.allclose(toe_off_state(anchor), toe_off_state(segment), atol=1e-3)
