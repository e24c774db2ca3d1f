"""Single support under a uniform joint PD: gravity stiffness, its floor and the sway rate."""

from __future__ import annotations

import numpy as np
import pytest

from biped_planner.core.model import joint_angles
from biped_planner.sim.joint_pd import JointPDStatics, statics_for


@pytest.fixture(scope="module")
def statics(robot):
    return statics_for(robot)


def test_absolute_angles_invert_the_joint_map():
    rng = np.random.default_rng(0)
    joints = rng.uniform(-0.5, 0.5, (6, 5))
    q = JointPDStatics.absolute_angles(joints)
    assert np.allclose(q[0], 0.0)  # the support foot flat
    assert np.allclose(joint_angles(q), joints, atol=1e-12)


def test_ankle_stiffness_of_the_upright_robot_is_its_inverted_pendulum(statics, model, robot):
    """Standing straight, tipping about the support ankle lowers everything above it: d2V = -g sum m_i h_i,
    h_i the height of link i's centre of mass above the ankle (all links but the support foot)."""
    q = JointPDStatics.absolute_angles(np.zeros((6, 1)))[:, 0]
    coms = np.asarray(model.link_coms(q))
    masses = np.array([link[0] for link in model._links])
    ankle_y = float(np.asarray(model.points(q))[1, 2])
    pendulum = -robot.gravity_m_s2 * float(np.sum(masses[1:] * (coms[1, 1:] - ankle_y)))
    hessian, _ = statics.matrices(q)
    assert hessian[0, 0] == pytest.approx(pendulum, rel=1e-9)
    # The floor is the worst direction, so at least the ankle's own.
    assert statics.stiffness_floors(np.zeros((6, 1)))[0] >= -pendulum - 1e-9


def test_sway_rate_changes_sign_at_the_floor(statics, paper_plans):
    """Below the floor the frozen closed loop has a growing mode (static instability), above it none."""
    ssp = next(ph for ph in paper_plans["two_phase"].phases if ph.phase.group == "ssp")
    joints = joint_angles(ssp.q[:, ::8])
    for k in range(joints.shape[1]):
        floor = statics.stiffness_floors(joints[:, k:k + 1])[0]
        for kp, grows in ((0.95 * floor, True), (1.05 * floor, False)):
            rate = statics.sway_rates(joints[:, k:k + 1], kp, 2 * np.sqrt(0.1 * kp))[0]
            assert (rate > 0) == grows, (k, floor, kp, rate)


def test_paper_case_single_support_needs_more_than_kp_200(statics, paper_plans):
    """Measured property of this robot: no posture of the paper plans' single support is held by kp 200."""
    for plan in paper_plans.values():
        ssp = next(ph for ph in plan.phases if ph.phase.group == "ssp")
        floors = statics.stiffness_floors(joint_angles(ssp.q))
        assert floors.min() > 200.0
        rates_200 = statics.sway_rates(joint_angles(ssp.q[:, ::10]), 200.0, 2 * np.sqrt(20.0))
        rates_1600 = statics.sway_rates(joint_angles(ssp.q[:, ::10]), 1600.0, 2 * np.sqrt(160.0))
        assert rates_200.min() > 0 and rates_1600.max() < 0
