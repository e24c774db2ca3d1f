"""The rigid heel-strike impact: why the planned heel lands at rest (biped_planner.analysis.impact)."""

from __future__ import annotations

import pytest

from biped_planner.analysis.impact import heel_strike_impact


@pytest.mark.parametrize("gait", ["two_phase", "three_phase"])
def test_a_heel_strike_with_downward_velocity_would_lift_the_rear_foot(paper_plans, gait):
    plan = paper_plans[gait]
    at_rest = heel_strike_impact(plan, 0.0)  # the plan's own strike: nothing to stop, no impulse
    assert max(abs(p) for p in at_rest.impulses.values()) < 1e-6
    slow, fast = heel_strike_impact(plan, 0.05), heel_strike_impact(plan, 0.2)
    for r in (slow, fast):
        assert r.impulses["swing_heel_fy"] > 0.0  # the ground pushes the landing heel up
        assert not r.rear_foot_stays  # holding the rear foot down would take a pulling impulse
    # Rigid impacts are linear in the velocity they stop.
    for name, p in slow.impulses.items():
        assert fast.impulses[name] == pytest.approx(4.0 * p, rel=1e-6, abs=1e-9)
