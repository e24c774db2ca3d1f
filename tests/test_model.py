"""Physics of the symbolic model: mass matrix, energy, contact Jacobians, ZMP, reset map."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from biped_planner.core.gaits import FLAT_SUPPORT_FOOT
from biped_planner.core.model import POINT_NAMES, RELABEL, ZERO_POSE, Contact, joint_angles

RNG = np.random.default_rng(7)


def random_q(n: int = 1) -> np.ndarray:
    return ZERO_POSE[:, None] + RNG.uniform(-0.6, 0.6, (7, n))


def test_zero_pose_geometry(model, robot):
    pts = np.asarray(model.points(ZERO_POSE))
    hip = pts[:, POINT_NAMES.index("hip")]
    assert hip[1] == pytest.approx(robot.leg_length_m)
    assert hip[0] == pytest.approx(robot.foot.heel_to_ankle_m)
    assert np.allclose(joint_angles(ZERO_POSE), 0.0)
    # Both feet flat on the ground, toes 0.16 m ahead of the heels.
    for side in ("support", "swing"):
        heel, toe = pts[:, POINT_NAMES.index(f"{side}_heel")], pts[:, POINT_NAMES.index(f"{side}_toe")]
        assert heel[1] == pytest.approx(0.0, abs=1e-12) and toe[1] == pytest.approx(0.0, abs=1e-12)
        assert toe[0] - heel[0] == pytest.approx(robot.foot.length_m)


def test_mass_matrix_symmetric_positive_definite(model):
    for q in random_q(50).T:
        mass = np.asarray(model.mass_matrix(q))
        assert np.allclose(mass, mass.T, atol=1e-12)
        assert np.linalg.eigvalsh(mass).min() > 1e-4


def test_passive_pinned_chain_conserves_energy(model):
    """u = 0, support heel on a pin: RK4 with dt = 1e-4 s over 1 s keeps E within 1e-6 (relative)."""
    f = model.forward_dynamics_pinned
    x = ca.SX.sym("x", 14)
    rhs = ca.vertcat(x[7:], f(x[:7], x[7:], ca.DM.zeros(6)))
    dt = 1e-4
    k1 = rhs
    sub = lambda e, xx: ca.substitute(e, x, xx)  # noqa: E731
    k2 = sub(rhs, x + dt / 2 * k1)
    k3 = sub(rhs, x + dt / 2 * k2)
    k4 = sub(rhs, x + dt * k3)
    step = ca.Function("rk4", [x], [x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    sim = step.mapaccum("sim", 10_000)
    x0 = np.concatenate([ZERO_POSE + np.array([0.1, 0.15, 0.3, -0.2, 0.4, -0.3, 0.2]), RNG.uniform(-1, 1, 7)])
    traj = np.asarray(sim(x0))
    energy = np.asarray(model.energy.map(traj.shape[1])(traj[:7], traj[7:])).ravel()
    e0 = float(model.energy(x0[:7], x0[7:]))
    drift = np.max(np.abs(energy - e0)) / abs(e0)
    assert drift < 1e-6, drift
    # The chain really moved (this is not a system at rest).
    assert np.max(np.abs(traj[:7, -1] - x0[:7])) > 0.5


def test_contact_jacobians_match_finite_differences(model):
    contacts = (Contact("support_heel", "xy"), Contact("support_toe", "y"), Contact("swing_toe", "xy"),
                Contact("swing_heel", "xy"))
    jac_fn = model.contact_jacobian(contacts)
    eps = 1e-6
    for q in random_q(10).T:
        jac = np.asarray(jac_fn(q))[:, 2:]
        numeric = np.zeros_like(jac)
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = eps
            rows = []
            for sign in (1, -1):
                pts = np.asarray(model.points(q + sign * dq))
                rows.append(np.concatenate([
                    pts[:, POINT_NAMES.index("support_heel")], pts[1:, POINT_NAMES.index("support_toe")],
                    pts[:, POINT_NAMES.index("swing_toe")], pts[:, POINT_NAMES.index("swing_heel")]]))
            numeric[:, i] = (rows[0] - rows[1]) / (2 * eps)
        assert np.allclose(jac, numeric, atol=1e-8)
        # The support heel is the root: its base columns are the identity.
        assert np.allclose(np.asarray(jac_fn(q))[:2, :2], np.eye(2))


def _flat_support_forward_dynamics(model, q, qd, u):
    """Solve EoM + toe-contact acceleration for (qdd, forces) in flat-foot support."""
    eom = model.eom_residual(FLAT_SUPPORT_FOOT)
    acc = model.contact_acceleration(FLAT_SUPPORT_FOOT)
    z = ca.SX.sym("z", 10)
    res = ca.vertcat(eom(q, qd, z[:7], u, z[7:])[0], acc(q, qd, z[:7]))
    lin = ca.Function("lin", [z], [ca.jacobian(res, z), res])
    jac, r0 = (np.asarray(v) for v in lin(np.zeros(10)))
    sol = np.linalg.solve(jac, -r0.ravel())
    return sol[:7], sol[7:]


def test_zmp_equals_centre_of_pressure_in_flat_support(model):
    """Eq. 21 (with the sign derived for CCW angles) equals the CoP of the explicit contact forces."""
    for _ in range(30):
        q = random_q(1)[:, 0]
        q[0] = 0.0
        qd = RNG.uniform(-2, 2, 7)
        qd[0] = 0.0
        u = RNG.uniform(-30, 30, 6)
        qdd, forces = _flat_support_forward_dynamics(model, q, qd, u)
        assert abs(qdd[0]) < 1e-9  # the foot stays flat
        heel_fx, heel_fy, toe_fy = forces
        pts = np.asarray(model.points(q))
        x_heel, x_toe = pts[0, POINT_NAMES.index("support_heel")], pts[0, POINT_NAMES.index("support_toe")]
        cop = (x_heel * heel_fy + x_toe * toe_fy) / (heel_fy + toe_fy)
        zmp, normal = (float(v) for v in model.zmp(q, qd, qdd))
        assert zmp == pytest.approx(cop, rel=1e-9, abs=1e-9)
        assert normal == pytest.approx(heel_fy + toe_fy, rel=1e-9)


def test_reset_map_is_an_involution_and_mirrors_every_point(model):
    assert np.allclose(RELABEL @ RELABEL, np.eye(7))
    mirror = [POINT_NAMES.index(n.replace("support_", "@").replace("swing_", "support_").replace("@", "swing_"))
              for n in POINT_NAMES]
    for q in random_q(20).T:
        qd = RNG.uniform(-2, 2, 7)
        q_new, qd_new, new_root = model.reset(q, qd)
        before = np.asarray(model.points(q))
        after = np.asarray(model.points(q_new)) + new_root[:, None]
        # Same physical robot, legs relabelled: point i after the swap is its mirror before it.
        assert np.allclose(after, before[:, mirror], atol=1e-12)
        # Joint angles swap leg for leg; kinetic energy is unchanged.
        assert np.allclose(joint_angles(q_new), joint_angles(q)[::-1])
        q_back, qd_back, _ = model.reset(q_new, qd_new)
        assert np.allclose(q_back, q) and np.allclose(qd_back, qd)


def test_virtual_work_equations_equal_the_lagrangian_ones(model):
    """The NLP's equations of motion (sum J_i^T m_i (a_i - g) + I qdd) equal M qdd + h of the Lagrangian."""
    contacts = FLAT_SUPPORT_FOOT
    eom = model.eom_residual(contacts)
    for _ in range(20):
        q, qd, qdd = random_q(1)[:, 0], RNG.uniform(-3, 3, 7), RNG.uniform(-50, 50, 7)
        u = RNG.uniform(-30, 30, 6)
        lagrange = np.asarray(model.inverse_dynamics_lagrange(q, qd, qdd, u)).ravel()
        virtual_work = np.asarray(eom(q, qd, qdd, u, np.zeros(3))[0]).ravel()
        assert np.allclose(virtual_work, lagrange, rtol=1e-10, atol=1e-9)
