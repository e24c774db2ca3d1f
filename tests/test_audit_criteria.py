"""The independent re-check names each gate figure it finds broken (issue 38): copies of one plan's published samples
(the paper case's three-phase plan, one step at 1 kHz), each broken on purpose in one way, handed to
analysis/id_audit.audit, and violations() must name that criterion; the unbroken samples pass every criterion.
A stored walk (the shipped library's pieces, no solve) covers a walk's standing ends and knees."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from biped_planner.analysis.id_audit import CRITERIA, audit, violations
from biped_planner.core.multistep import CONTACT_POINT_FORCE_NAMES, sample_steps
from biped_planner.core.urdf import DEFAULT_JOINT_NAMES

JOINTS = list(DEFAULT_JOINT_NAMES)


def named(samples, params, **kw) -> list[str]:
    """The criteria the audit of these samples fails (periodic, the paper profile, unless told)."""
    kw = {"profile": "paper", "periodic": True} | kw
    found = [f.split(":")[0] for f in violations(audit(samples, params=params, **kw), params)]
    assert set(found) <= set(CRITERIA), found
    return found


@pytest.fixture(scope="module")
def base(paper_plans, params):
    """The three-phase paper-case plan's step (it passes every criterion), and its audit."""
    plan = paper_plans["three_phase"]
    assert not plan.verification_failures
    samples = sample_steps(plan, 1, 1000.0, JOINTS)
    a = audit(samples, params=params, profile="paper", periodic=True)
    assert violations(a, params) == []
    return samples, a


def broken(base):
    return copy.deepcopy(base[0])


def ssp(samples) -> np.ndarray:
    return np.nonzero(np.array([samples.phase_names[i] for i in samples.phase_index]) == "SSP")[0]


def test_a_foot_pushed_2_mm_below_the_ground(base, params):
    s = broken(base)
    window = ssp(s)[100:120]
    s.hip_position[1, window] -= 0.002  # the whole robot, the stance foot with it
    assert "above ground" in named(s, params)


def test_a_loaded_foot_1_mm_above_the_ground(base, params):
    s = broken(base)
    s.hip_position[1, ssp(s)[100:120]] += 0.001
    found = named(s, params)
    assert "contact height" in found and "above ground" not in found


def test_a_swing_foot_below_the_clearance_curve(base, params):
    """The swing ankle turned 0.05 rad where the swing foot rides nearest eq. 26's curve: heel or toe 4 mm under it."""
    s = broken(base)
    i = int(np.nanargmin(base[1].swing_clearance_m))
    swing = "right" if s.support_leg[i] == "left" else "left"
    s.positions[JOINTS.index(f"{swing}_ankle"), i - 5:i + 6] += 0.05
    assert named(s, params) == ["swing clearance"]


def test_a_heel_inside_the_landing_cone(base, params):
    """The paper plan's late swing judged under the robust profile's landing cone (20 1/s): its heel skims the
    ground faster than the cone allows (~5 cm too low); under its own profile the cone does not apply."""
    assert "landing cone" in named(base[0], params, profile="robust")
    assert "landing cone" not in named(base[0], params, profile="paper")


def test_a_torque_5_percent_over_its_limit(base, params, robot):
    s = broken(base)
    j, i = np.unravel_index(np.argmax(np.abs(s.efforts)), s.efforts.shape)
    s.efforts[j, i] = np.sign(s.efforts[j, i]) * 1.05 * robot.joint_limits.effort_n_m
    assert "effort limit" in named(s, params)


@pytest.mark.parametrize("kind, side", [("knee", 0), ("hip", 0), ("hip", 1), ("ankle", 0), ("ankle", 1)])
def test_a_joint_past_its_position_limit(base, params, robot, kind, side):
    """Where a joint comes nearest its lower (side 0) or upper (1) limit, 5 mrad past it (the knee's lower limit:
    eq. 24's no hyper-extension)."""
    s = broken(base)
    limit = robot.joint_limits.for_joint(kind)[side]
    rows = [JOINTS.index(f"{leg}_{kind}") for leg in ("left", "right")]
    gap = (s.positions[rows] - limit) * (1 if side == 0 else -1)
    r, i = np.unravel_index(np.argmin(gap), gap.shape)
    s.positions[rows[r], i] = limit + (-0.005 if side == 0 else 0.005)
    assert "joint position limit" in named(s, params)


def test_a_joint_rate_over_its_limit(base, params, robot):
    s = broken(base)
    s.velocities[JOINTS.index("right_knee"), 200] = robot.joint_limits.velocity_rad_s + 0.5
    assert "joint rate limit" in named(s, params)


def test_a_stance_foot_that_slides_1_mm(base, params):
    """The whole robot moved forward 1 mm over the SSP, the published joints unchanged: the stance foot slides."""
    s = broken(base)
    window = ssp(s)
    s.hip_position[0, window] += np.linspace(0.0, 0.001, window.size)
    s.hip_position[0, window[-1] + 1:] += 0.001
    found = named(s, params)
    assert "contact drift" in found and "contact height" not in found


def test_a_zmp_moved_outside_the_support_polygon(base, params):
    s = broken(base)
    window = ssp(s)[150:155]
    s.zmp_x[window] = s.support_max_x[window] + 0.005
    assert "ZMP in support polygon" in named(s, params)


def _loaded(s, point: str, i: int) -> tuple[int, int]:
    rows = (CONTACT_POINT_FORCE_NAMES.index(f"{point}_fx"), CONTACT_POINT_FORCE_NAMES.index(f"{point}_fz"))
    assert s.contact_point_forces[rows[1], i] > 10.0
    return rows


def test_a_force_past_the_friction_cone(base, params):
    """A stance heel's tangential force at 1.05 mu times its foot's load (+ 1 N): the cone and the ratio named."""
    s = broken(base)
    i = ssp(s)[150]
    leg = s.support_leg[i]
    fx, fz = _loaded(s, f"{leg}_heel", i)
    other_fx, toe_fz = (CONTACT_POINT_FORCE_NAMES.index(f"{leg}_toe_{c}") for c in ("fx", "fz"))
    load = s.contact_point_forces[fz, i] + s.contact_point_forces[toe_fz, i]
    want = 1.05 * params.friction_coefficient * load + 1.0
    s.contact_point_forces[fx, i] = want - s.contact_point_forces[other_fx, i]
    found = named(s, params)
    assert "friction cone" in found and "friction ratio" in found


def test_a_contact_that_pulls(base, params):
    s = broken(base)
    i = ssp(s)[150]
    _, fz = _loaded(s, f"{s.support_leg[i]}_toe", i)
    s.contact_point_forces[fz, i] = -1.0  # the gate's tolerance: 1e-3 body weights, 0.29 N
    assert "unilateral force" in named(s, params)


def test_a_broken_periodicity(base, params):
    """The step's last sample 0.1 mrad off the first one's mirror image (the gate's tolerance: 1e-6)."""
    s = broken(base)
    s.positions[JOINTS.index("left_hip"), -1] += 1e-4
    assert "periodicity" in named(s, params)


def test_a_periodic_step_is_not_a_standing_end(base, params):
    assert "boundary rest" in named(base[0], params, ends_at_rest=(True, True))
    assert "boundary rest" not in named(base[0], params, ends_at_rest=(False, False))


@pytest.fixture(scope="module")
def stored_walk(planner, shipped_library, library_periodic):
    """A two-phase walk assembled from the shipped library's stored steps (initiation, periodic, termination)."""
    from biped_planner.core.library.pieces import library_steps
    from biped_planner.core.walk import WalkRequest, WalkSegment, plan_walk

    request = WalkRequest("two_phase", (WalkSegment(0.457496, 0.379355, 1),), profile="robust")
    steps = library_steps(planner, shipped_library, request)
    if steps is None:
        pytest.skip("no stored walk pieces for this gait")
    walk = plan_walk(planner, request, periodic=library_periodic, stored=steps)
    return walk, walk.samples(1000.0, JOINTS)


def part(samples, columns: slice):
    """A copy of some of the samples (every per-sample array and list cut to the columns)."""
    import dataclasses

    n = samples.t.size
    cut = {}
    for f in dataclasses.fields(samples):
        v = getattr(samples, f.name)
        if isinstance(v, np.ndarray) and v.shape[-1] == n:
            cut[f.name] = v[..., columns].copy()
        elif isinstance(v, list) and len(v) == n and f.name != "joint_names":
            cut[f.name] = v[columns]
    return dataclasses.replace(samples, **cut)


def test_a_stored_walk_passes_every_criterion_and_fails_each_end_or_knee_broken(stored_walk, params):
    """The whole walk re-checked (assert_walk_audited); then its standing start and its standing end (their first and
    last 200 samples), each with a knee rate of 1e-4 rad/s at the end sample, and a standing knee straighter than
    walk.standing_knee_flexion_min_rad (0.15 rad) though inside robot.yaml's [0, 2.2]."""
    from tests.test_walk_physics import assert_walk_audited

    walk, samples = stored_walk
    assert_walk_audited(walk, params)
    kw = {"profile": "robust", "periodic": False}
    for columns, ends, end in ((slice(0, 200), (True, False), 0), (slice(-200, None), (False, True), -1)):
        standing = part(samples, columns)
        assert set(standing.phase_names[i] for i in standing.phase_index) == {"STAND"}
        assert named(standing, params, ends_at_rest=ends, **kw) == []
        s = copy.deepcopy(standing)
        s.velocities[JOINTS.index("left_knee"), end] = 1e-4
        assert named(s, params, ends_at_rest=ends, **kw) == ["boundary rest"]
        s = copy.deepcopy(standing)
        s.positions[JOINTS.index("right_knee"), 100] = params.walk.standing_knee_flexion_min_rad - 0.01
        assert "joint position limit" in named(s, params, ends_at_rest=ends, **kw)
