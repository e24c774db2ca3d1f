"""What a bag says is physics (issue 34): the gate judges the dynamics from the kinematics of the published motion, so
a plan whose contacts accelerate is refused even when its own contact forces balance its equations of motion; and
an inverse dynamics that shares no equations with the planner (Pinocchio on the URDF, tests/audit_pinocchio.py)
agrees with a plan's published samples at 1 kHz. assert_audited re-checks, from the published samples alone, every
figure the gate checks (issue 38: analysis/id_audit.violations; tests/test_audit_criteria.py breaks each on purpose)."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from biped_planner.analysis.id_audit import COP_M, EFFORT_SHARE, NEWTON_N, REPORTED_ONLY, audit, violations
from biped_planner.core.config import load_planner
from biped_planner.core.model import JOINT_MATRIX
from biped_planner.core.multistep import sample_steps
from biped_planner.core.request import PlanRequest
from biped_planner.core.solution import mapped, verify
from biped_planner.core.urdf import DEFAULT_JOINT_NAMES

AUDIT_RATE_HZ = 1000.0
__all__ = ["COP_M", "EFFORT_SHARE", "NEWTON_N", "assert_audited", "assert_walk_audited"]  # (the thresholds: id_audit)


class AuditReport(UserWarning):
    """A criterion beyond the gate's checks (id_audit.REPORTED_ONLY) that an audited plan fails: shown, not failed."""


def _judged(a, params, what: str) -> None:
    failed = violations(a, params)
    required = [f for f in failed if f.split(":")[0] not in REPORTED_ONLY]
    assert not required, (what, required)
    for f in failed:
        if f not in required:
            warnings.warn(AuditReport(f"{what}: {f}"), stacklevel=3)


def assert_audited(plan, steps: int = 1, params=None) -> None:
    """A plan that passed the gate, re-checked independently on its published samples at 1 kHz (analysis/id_audit):
    Pinocchio's inverse dynamics (efforts, Newton's law, centre of pressure) and every figure the gate checks
    (clearance, ground, landing cone, effort / position / rate limits, contact drift and height, ZMP in the loaded
    points' hull, friction cone, unilateral forces; a periodic step's closure, a standing end's rest), at
    planner.yaml's tolerances."""
    assert not plan.verification_failures, plan.verification_failures
    params = params or load_planner()
    a = audit(sample_steps(plan, steps, AUDIT_RATE_HZ, list(DEFAULT_JOINT_NAMES)), params=params,
              clearance_height_m=plan.request.clearance_height_m, profile=plan.request.profile,
              ends_at_rest=(plan.gait.starts_standing, plan.gait.ends_standing), periodic=plan.gait.kind == "periodic")
    _judged(a, params, f"{plan.gait.name} {plan.request.speed_m_s} m/s x {plan.request.step_length_m} m")


def assert_walk_audited(walk, params=None) -> None:
    """A whole walk's published samples at 1 kHz, every step kind, under the same criteria (its ends at rest where
    it starts or ends standing)."""
    params = params or load_planner()
    r = walk.request
    a = audit(walk.samples(AUDIT_RATE_HZ, list(DEFAULT_JOINT_NAMES)), params=params,
              clearance_height_m=r.clearance_height_m, profile=r.profile,
              ends_at_rest=(r.start == "standing", r.end == "standing"))
    _judged(a, params, f"walk {r.gait_type} {[s.kind for s in walk.steps]}")


@pytest.fixture(scope="module")
def plan(planner, params):
    plan = planner.plan(PlanRequest("two_phase", params.paper_speed_m_s, params.paper_step_length_m))
    assert not plan.verification_failures
    return plan


def spinning(plan, amplitude: float):
    """The plan with its SSP's support foot given the motion the old standing phase had: an angular acceleration of
    +a at every knot and -a / 2 at every midpoint (Hermite-Simpson's silent mode: it integrates to no change of the
    foot's angle or rate at any knot), with the torques and contact forces changed so that the plan's own equations
    of motion still hold exactly with its own forces. Only the contact kinematics show it: the flat foot's toe
    accelerates while its angle stays 0."""
    m = plan.model
    phases = list(plan.phases)
    i = next(k for k, ph in enumerate(phases) if ph.phase.name == "ssp")
    ph = phases[i]
    npts = ph.qdd.shape[1]
    spin = np.where(np.arange(npts) % 2 == 0, amplitude, -amplitude / 2)
    qdd = ph.qdd.copy()
    qdd[0] += spin
    u, forces = ph.u.copy(), ph.forces.copy()
    jac = m.contact_jacobian(ph.phase.contacts)
    for k in range(npts):
        mass9 = np.asarray(m.mass_matrix_floating(ph.q[:, k]))
        extra = mass9[:, 2:] @ (qdd[:, k] - ph.qdd[:, k])  # what the spin adds to M qdd
        actuation = np.vstack([np.zeros((2, 6)), JOINT_MATRIX.T])  # generalized forces of u (9 x 6)
        contact = np.asarray(jac(ph.q[:, k])).T  # 9 x forces
        change = np.linalg.solve(np.hstack([actuation, contact]), extra)
        u[:, k] += change[:6]
        forces[:, k] += change[6:]
    phases[i] = dataclasses.replace(ph, qdd=qdd, u=u, forces=forces)
    return dataclasses.replace(plan, phases=phases)


def test_a_plan_whose_flat_foot_spins_is_refused_though_its_own_forces_balance(planner, plan):
    tr = planner.solver_for(plan.request.gait_type, plan.mesh.counts, plan.request.profile).transcription
    p = tr.path_parameters(plan.request, planner.params.friction_coefficient)
    th = planner.params.verification
    bad = spinning(plan, 0.42)  # the support foot's acceleration the audit found in the initiation's standing phase
    ph = next(ph for ph in bad.phases if ph.phase.name == "ssp")
    # With the plan's own variables the equations of motion still hold (what the old gate computed) ...
    v = ph.interpolate(np.linspace(0.0, ph.duration, 400))
    own = np.asarray(mapped(plan.model.eom_residual(ph.phase.contacts), 400)(v["q"], v["qd"], v["qdd"], v["u"],
                                                                             v["forces"])[0])
    scale = verify(plan, tr.path_functions, p, 0.0, th).figures["max_dynamics_residual_abs"] / \
        verify(plan, tr.path_functions, p, 0.0, th).figures["max_dynamics_residual"]
    assert np.max(np.abs(own)) / scale < th.dynamics_residual_rel
    # ... and the foot's angle stays flat at every knot; but the toe accelerates, and the gate refuses it.
    assert np.max(np.abs(ph.q[0, ::2])) < 1e-9
    check = verify(bad, tr.path_functions, p, 0.0, th)
    assert check.figures["max_contact_acceleration_m_s2"] > 0.05
    assert any(f.startswith("dynamics residual") for f in check.failures), check.failures
    assert verify(plan, tr.path_functions, p, 0.0, th).passed


def test_an_independent_inverse_dynamics_agrees_with_a_plan_at_1_khz(plan):
    samples = sample_steps(plan, 2, AUDIT_RATE_HZ, list(DEFAULT_JOINT_NAMES))
    a = audit(samples, profile=plan.request.profile, periodic=True)
    assert a.worst_effort_share() <= EFFORT_SHARE, a.worst_effort_share()
    assert np.max(np.abs(a.newton_residual)) <= NEWTON_N
    assert np.max(np.abs(a.cop_error_m)) <= COP_M
    assert a.lowest_sole_m.min() >= -1e-4
    _judged(a, load_planner(), "two steps of the paper case")  # and every gate figure, across the step boundary


def test_the_audit_sees_a_spinning_foot(plan):
    """The audit can fail: the spinning plan, sampled, shows its contacts accelerating, and the motion the ground
    makes of it (Gauss's principle: the recorded accelerations with the contacts' removed) misses Newton's law with the
    plan's forces, in proportion to the spin. At the old standing phase's 0.42 rad/s^2 it is 1.0 N, the audit's
    tolerance (the gate refuses it: the test above); at twice that the audit's Newton criterion fails."""
    def audited(amplitude: float):
        return audit(sample_steps(spinning(plan, amplitude), 1, AUDIT_RATE_HZ, list(DEFAULT_JOINT_NAMES)))

    still, spun, twice = audited(0.0), audited(0.42), audited(0.84)
    assert spun.contact_acceleration_m_s2.max() > 5 * still.contact_acceleration_m_s2.max()
    assert np.max(np.abs(spun.newton_residual)) > 5 * np.max(np.abs(still.newton_residual))
    assert not any(f.startswith("Newton residual") for f in violations(still))
    assert any(f.startswith("Newton residual") for f in violations(twice)), violations(twice)


def test_the_friction_cones_hold_between_collocation_points(plan, params):
    """The NLP holds each cone on the whole of every interval (transcription.between_points_rows: a quadratic's
    Bernstein coefficients), so the published forces stay inside the planned cone mu (1 - backoff) at every dense
    sample, lightly loaded heel strikes and lift-offs included, not only at the knots and midpoints."""
    from biped_planner.core.solution import friction_ratio_excess

    planned_mu = params.friction_coefficient * (1.0 - params.friction_backoff_fraction)
    worst = 0.0
    for ph in plan.phases:
        v = ph.interpolate(np.linspace(0.0, ph.duration, 40 * ph.n_intervals + 1))
        worst = max(worst, float(friction_ratio_excess(ph, v["forces"] / plan.model.body_weight_n, planned_mu,
                                                       params.verification).max()))
    # The rows hold to IPOPT's constraint tolerance, 1e-9 body weights: under 3e-7 of the ratio at the gate's 1.4 N
    # floor. (Without them the shipped entries left mu itself by up to 10.8 % between the points.)
    assert worst <= 1e-6, worst


def test_an_interval_whose_quadratic_leaves_the_cone_breaks_its_nlp_row():
    """The row behind it: knot values 1 and 0 with a midpoint of 0.1 are all >= 0, yet the quadratic through them
    dips below 0 near the second knot; the NLP's midpoint row (2 g_m - (g_0 + g_1) / 2) is negative. A quadratic
    whose rows are all >= 0 stays >= 0 on the whole interval."""
    import casadi as ca

    from biped_planner.core.transcription import between_points_rows

    class Rows:  # a path function's row names, as between_points_rows reads them
        ineq_names = ["friction_cone", "above_ground"]
        whole_interval_linear = True

        @staticmethod
        def name():
            return "rows"

    s = np.linspace(0.0, 1.0, 1001)
    rng = np.random.default_rng(3)
    for g0, gm, g1 in [(1.0, 0.1, 0.0), *rng.uniform(-0.2, 1.0, (200, 3))]:
        values = ca.DM([[g0, gm, g1], [g0, gm, g1]])
        rows = np.asarray(ca.evalf(between_points_rows(ca.SX(values), Rows)))
        dense = g0 + (-3 * g0 + 4 * gm - g1) * s + (2 * g0 - 4 * gm + 2 * g1) * s**2
        assert rows[1].tolist() == [g0, gm, g1]  # other rows keep their point values
        assert rows[0, 1] == pytest.approx(2 * gm - 0.5 * (g0 + g1))
        if rows[0].min() >= 0:
            assert dense.min() >= -1e-12
    g0, gm, g1 = 1.0, 0.1, 0.0  # inside at its three points, outside between them (g(0.75) = -0.05) ...
    assert min(g0, gm, g1) >= 0 > (g0 + (-3 * g0 + 4 * gm - g1) * s + (2 * g0 - 4 * gm + 2 * g1) * s**2).min()
    dips = np.asarray(ca.evalf(between_points_rows(ca.SX(ca.DM([[g0, gm, g1], [g0, gm, g1]])), Rows)))
    assert dips[0, 1] < 0  # ... and its NLP row refuses it


def test_audit_of_a_recorded_plan_bag_passes_and_fails_on_a_wrong_effort(plan, tmp_path, capsys):
    """`biped-planner audit --bag`: the bag the node records, read back (ROS messages, MCAP), every 1 kHz sample under
    every criterion; the same bag with one joint's recorded effort 2 N m off over 20 ms fails the effort criterion."""
    pytest.importorskip("trajectory_msgs")
    from biped_planner.analysis.cli import audit_bags
    from biped_planner.ros import conversions, recording

    def bag(folder, offset_n_m: float):
        samples, trajectory, zmp, metrics, resolved = conversions.plan_messages(
            plan, 2, AUDIT_RATE_HZ, list(DEFAULT_JOINT_NAMES), "left", "world", load_planner().friction_coefficient)
        for point in trajectory.points[300:320]:
            effort = list(point.effort)
            effort[1] += offset_n_m  # the left knee
            point.effort = effort
        return recording.record_plan(folder, resolved, trajectory, zmp, metrics, samples, "world")

    assert audit_bags([str(bag(tmp_path / "right", 0.0))]) == 0
    assert "within every criterion" in capsys.readouterr().out
    assert audit_bags([str(bag(tmp_path / "wrong", 2.0))]) == 1
    assert "inverse dynamics effort" in capsys.readouterr().out


def test_a_random_walk_inside_the_region_meets_every_audit_criterion_at_1_khz():
    """The audit study's walk property in a tiny configuration (`biped-planner audit --walks N` is the full set): a
    seeded random one-segment walk from standing to standing inside the region, planned the node's way, every 1 kHz
    sample and step kind within every criterion of analysis/audit_study (efforts, CoP, ZMP of the motion, friction,
    ground, rest at both ends)."""
    from biped_planner.analysis.audit_study import run_audit

    rows = run_audit(0, 1, seed=43, progress=lambda _: None)
    assert {r.what for r in rows} == {"walk: initiation", "walk: periodic", "walk: termination"}, rows
    assert all(r.samples > 100 for r in rows)
    assert not [r.failures() for r in rows if r.failures()], rows
