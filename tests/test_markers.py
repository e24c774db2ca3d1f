"""RViz markers of verified plans: what the markers draw is what the gate guarantees."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("visualization_msgs")

from biped_planner.core.multistep import sample_steps  # noqa: E402
from biped_planner.core.urdf import DEFAULT_JOINT_NAMES  # noqa: E402
from biped_planner.ros.markers import plan_markers  # noqa: E402


@pytest.mark.parametrize("gait", ["two_phase", "three_phase"])
def test_the_swing_toe_marker_stays_above_its_clearance_curve(paper_plans, gait):
    """Eq. 26 on the drawn lines of a verified plan (two steps at 100 Hz): the gate holds the clearance within
    0.1 mm on its dense grid, so the markers' samples are within 1 mm of the curve at worst."""
    samples = sample_steps(paper_plans[gait], 2, 100.0, list(DEFAULT_JOINT_NAMES))
    markers = plan_markers(samples, "world").markers
    toes = [m for m in markers if m.ns == "swing_toe"]
    floors = [m for m in markers if m.ns == "clearance_curve"]
    assert len(toes) == len(floors) == 2  # one swing per step
    for toe, floor in zip(toes, floors):
        assert len(toe.points) == len(floor.points) > 10
        assert all(math.isfinite(f.z) and t.z >= f.z - 1e-3 for t, f in zip(toe.points, floor.points))
        assert max(f.z for f in floor.points) > 0.01
