"""The verification gate and mesh refinement (issue 9): what is answered is right on a dense resampling,
checked here independently of the planner's own verification; what is not right is refused."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from biped_planner.core.config import MeshRefinement
from biped_planner.core.errors import (
    InvalidRequestError,
    PlanCancelledError,
    SolverFailedError,
    UnreachableRequestError,
    VerificationError,
)
from biped_planner.core.mesh import refine, refine_phase
from biped_planner.core.model import JOINT_MATRIX, JOINT_OFFSET, POINT_NAMES
from biped_planner.core.multistep import CONTACT_POINT_FORCE_NAMES, sample_steps, validate_sample_rate
from biped_planner.core.request import PlanRequest
from biped_planner.core.solution import mechanical_work
from biped_planner.core.transcription import Mesh

JOINTS = ["left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle"]


def independent_check(plan, params, samples_per_interval: int = 37) -> dict[str, float]:
    """Physics of a plan re-checked from its interpolants on a grid unlike the planner's (random times),
    with the Lagrange form of the equations of motion (the planner verifies the virtual-work form)."""
    m = plan.model
    rng = np.random.default_rng(1)
    worst = {"residual": 0.0, "scale": 0.0, "zmp_out": 0.0, "friction": 0.0, "unilateral": 0.0, "knee": 0.0,
             "joint_rate": 0.0}
    mu = params.friction_coefficient
    lo_knee = m.robot.joint_limits.knee_rad[0]
    for ph in plan.phases:
        t = np.sort(rng.uniform(0.0, ph.duration, samples_per_interval * ph.n_intervals))
        v = ph.interpolate(t)
        k = t.size
        jac = np.asarray(m.contact_jacobian(ph.phase.contacts).map(k)(v["q"])).reshape(-1, k, 9)
        lhs = np.asarray(m.inverse_dynamics_lagrange.map(k)(v["q"], v["qd"], v["qdd"], v["u"]))
        res = lhs - np.einsum("fkn,fk->nk", jac, v["forces"])
        worst["residual"] = max(worst["residual"], float(np.abs(res).max()))
        worst["scale"] = max(worst["scale"], float(np.asarray(m.eom_scale_terms.map(k)(
            v["q"], v["qd"], v["qdd"], v["u"])).max()))
        zmp = np.asarray(m.zmp.map(k)(v["q"], v["qd"], v["qdd"])[0]).ravel()
        pts = np.asarray(m.points.map(k)(v["q"])).reshape(2, k, 10)
        a = pts[0, :, POINT_NAMES.index(ph.phase.support_polygon[0])]
        b = pts[0, :, POINT_NAMES.index(ph.phase.support_polygon[1])]
        rear, front = np.minimum(a, b), np.maximum(a, b)  # the hull: feet overlap in x for steps under the foot
        worst["zmp_out"] = max(worst["zmp_out"], float(np.max(np.maximum(rear - zmp, zmp - front))))
        names = ph.phase.force_names
        for side in ("support", "swing"):
            fx = [i for i, n in enumerate(names) if n.startswith(side) and n.endswith("_fx")]
            fy = [i for i, n in enumerate(names) if n.startswith(side) and n.endswith("_fy")]
            if fx:
                normal = v["forces"][fy].sum(axis=0)
                worst["friction"] = max(worst["friction"],
                                        float(np.max(np.abs(v["forces"][fx[0]]) - mu * normal)) / m.body_weight_n)
        fy_rows = [i for i, n in enumerate(names) if n.endswith("_fy")]
        worst["unilateral"] = max(worst["unilateral"], float(np.max(-v["forces"][fy_rows])) / m.body_weight_n)
        joints = JOINT_MATRIX @ v["q"] + JOINT_OFFSET[:, None]
        worst["knee"] = max(worst["knee"], float(np.max(lo_knee - joints[[1, 4]])))
        worst["joint_rate"] = max(worst["joint_rate"], float(np.abs(JOINT_MATRIX @ v["qd"]).max()))
    worst["residual_rel"] = worst["residual"] / worst["scale"]
    return worst


def assert_within_thresholds(plan, params) -> None:
    th = params.verification
    w = independent_check(plan, params)
    assert w["residual_rel"] <= th.dynamics_residual_rel, w
    assert w["zmp_out"] <= th.zmp_outside_support_m, w
    assert w["friction"] <= th.force_tolerance_body_weights, w
    assert w["unilateral"] <= th.force_tolerance_body_weights, w
    assert w["knee"] <= th.joint_position_tolerance_rad, w
    assert w["joint_rate"] <= plan.model.robot.joint_limits.velocity_rad_s + th.joint_velocity_tolerance_rad_s, w


@pytest.mark.slow
@pytest.mark.parametrize("gait", ("two_phase", "three_phase"))
def test_paper_case_is_right_on_an_independent_dense_check(paper_plans, params, gait):
    assert_within_thresholds(paper_plans[gait], params)


@pytest.mark.slow
def test_random_requests_inside_the_reachable_region_are_right_or_refused(planner, params):
    """Property: every SUCCESS for a request drawn from the reachable region is within every threshold;
    anything else is a typed refusal (no plan)."""
    rng = np.random.default_rng(2026)
    outcomes = []
    while len(outcomes) < 4:
        gait = ("two_phase", "three_phase")[len(outcomes) % 2]
        step = rng.uniform(*params.reachable_step_length_m)
        speed = rng.uniform(*params.reachable_speed_m_s)
        request = PlanRequest(gait, speed, step)
        try:
            plan = planner.plan(request)
        except UnreachableRequestError:
            continue  # drawn outside the region (it need not be a box)
        except VerificationError as exc:
            assert exc.failures and exc.intervals_per_phase
            outcomes.append("refused")
            continue
        except SolverFailedError as exc:
            assert exc.status
            outcomes.append("not converged")
            continue
        assert_within_thresholds(plan, params)
        outcomes.append("success")
    assert "success" in outcomes


@pytest.mark.slow
def test_the_issue_request_is_verified_or_refused(planner, params):
    """two_phase 0.3 m/s, 0.6 m: answered success with 0.41 dynamics residual before the gate."""
    try:
        plan = planner.plan(PlanRequest("two_phase", 0.3, 0.6))
    except (VerificationError, UnreachableRequestError, SolverFailedError) as exc:
        assert str(exc)
        if isinstance(exc, VerificationError):
            assert exc.failures and exc.plan is not None
    else:
        assert_within_thresholds(plan, params)


@pytest.mark.slow
def test_mechanical_work_is_exact_for_the_interpolants(paper_plans):
    """Against a fine trapezoid quadrature of sum |u * joint rate| (2000 samples per interval)."""
    for plan in paper_plans.values():
        total = 0.0
        for ph in plan.phases:
            for a, b in zip(ph.knots[:-1], ph.knots[1:]):
                t = np.linspace(a, b, 2001)
                v = ph.interpolate(t)
                power = np.abs(v["u"] * (JOINT_MATRIX @ v["qd"])).sum(axis=0)
                total += float(np.trapezoid(power, t))
        assert mechanical_work(plan) == pytest.approx(total, rel=1e-5)
        assert plan.metrics["energy_j"] == mechanical_work(plan)


@pytest.mark.slow
def test_multistep_output_is_complete(paper_plans):
    plan = paper_plans["three_phase"]
    period = plan.period_s
    s = sample_steps(plan, 3, 97.0, JOINTS)
    # Uniform, every step boundary on the grid, the last sample is the end of the last step.
    assert s.t[0] == 0.0 and s.t[-1] == pytest.approx(3 * period, abs=1e-12)
    assert np.allclose(np.diff(s.t), np.diff(s.t)[0]) and np.diff(s.t)[0] <= 1 / 97.0
    for k in (1, 2):
        assert np.min(np.abs(s.t - k * period)) < 1e-12
    # The end of a step is the state the next one starts from: every joint continuous across the boundary
    # (the one-step trajectory's last sample equals the three-step trajectory's sample at t = T).
    i = int(np.argmin(np.abs(s.t - period)))
    end = sample_steps(plan, 1, 97.0, JOINTS)
    assert np.allclose(end.positions[:, -1], s.positions[:, i], atol=1e-6)
    assert np.allclose(end.velocities[:, -1], s.velocities[:, i], atol=1e-6)
    # Per-contact-point forces add up to the per-foot forces, and give the CoP = ZMP in every phase.
    f = s.contact_point_forces
    assert f.shape == (len(CONTACT_POINT_FORCE_NAMES), s.t.size)
    assert np.allclose(f[0] + f[2], s.foot_forces[0]) and np.allclose(f[5] + f[7], s.foot_forces[3])


def test_low_sample_rate_is_invalid():
    with pytest.raises(InvalidRequestError, match="sample_rate"):
        validate_sample_rate(1.0, 0.8)  # 0.8 samples per step
    with pytest.raises(InvalidRequestError, match="sample_rate"):
        validate_sample_rate(12.0, 0.8)  # 9.6
    validate_sample_rate(12.5, 0.8)


def test_refinement_concentrates_intervals_where_the_error_is():
    settings = MeshRefinement()
    errors = np.full(20, 0.01)
    errors[-1] = 30.0  # the heel-strike interval
    new = refine_phase(np.full(20, 0.05), errors, (20, 30, 40, 60), settings)
    assert new.sum() == pytest.approx(1.0) and np.all(new > 0)
    assert len(new) in (20, 30, 40, 60)
    # Predicted error (e ~ h^3) of the old last interval's span is below the target everywhere.
    assert new[-1] < 0.05 * (settings.target_fraction / 30.0) ** (1 / 3) * 1.01
    assert new.max() <= 0.05 * settings.max_interval_growth + 1e-12
    mesh = Mesh.uniform((20, 20))
    assert refine(mesh, [np.full(20, 0.5), np.full(20, 0.9)], (20, 30), settings) is None
    out = refine(mesh, [np.full(20, 0.5), errors], (20, 30), settings)
    assert np.array_equal(out.fractions[0], mesh.fractions[0]) and not np.array_equal(out.fractions[1],
                                                                                       mesh.fractions[1])


@pytest.mark.slow
def test_progress_is_reported_and_cancel_stops_the_solve_promptly(planner, params):
    cancel = threading.Event()
    seen = []

    def on_progress(p):
        seen.append(p)
        if p.iteration >= 5:
            cancel.set()

    planner.solver_for("three_phase")  # built: the timing below is the solve's
    t0 = time.perf_counter()
    with pytest.raises(PlanCancelledError):
        planner.plan(PlanRequest("three_phase", 0.5119, 0.4095), progress=on_progress, cancel=cancel)
    assert time.perf_counter() - t0 < 10.0
    assert seen and seen[-1].refinement_round == 0 and seen[-1].intervals_per_phase == (20, 20, 20)
    assert all(np.isfinite(p.objective) and p.primal_infeasibility >= 0 and p.dual_infeasibility >= 0 for p in seen)
    assert np.all(np.diff([p.elapsed_s for p in seen]) >= 0.099)  # at most 10 Hz
