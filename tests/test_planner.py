"""The paper case for both gaits from the default guess: converged, and physically right on a dense grid."""

from __future__ import annotations

import numpy as np
import pytest

from biped_planner.core.model import POINT_NAMES
from biped_planner.core.solution import dense_times

pytestmark = pytest.mark.slow
GAITS = ("two_phase", "three_phase")


@pytest.mark.parametrize("gait", GAITS)
def test_paper_case_passes_the_verification_gate(paper_plans, gait, params):
    """The paper case, refined as needed, meets every threshold of planner.yaml's verification block."""
    plan = paper_plans[gait]
    v, th = plan.verification, params.verification
    assert plan.solver.status == "Solve_Succeeded" and plan.verification_failures == ()
    assert v["max_constraint_violation"] <= th.collocation_violation
    assert v["max_dynamics_residual"] <= th.dynamics_residual_rel
    assert v["max_friction_violation_body_weights"] <= th.force_tolerance_body_weights
    assert v["max_zmp_outside_support_m"] <= th.zmp_outside_support_m
    assert v["max_contact_drift_m"] <= th.contact_drift_m
    assert v["periodicity_error"] <= th.periodicity
    # The mesh used is part of the plan: the first mesh is the paper's 20 intervals per phase, refined only
    # where needed (never coarser).
    assert len(plan.intervals_per_phase) == len(plan.phases) and min(plan.intervals_per_phase) >= 20
    for ph in plan.phases:
        assert ph.fractions.sum() == pytest.approx(1.0, abs=1e-12) and np.all(ph.fractions > 0)


@pytest.mark.parametrize("gait", GAITS)
def test_zmp_inside_support_polygon_everywhere(paper_plans, gait):
    plan = paper_plans[gait]
    smp = plan.sample(dense_times(plan))
    assert np.all(smp.zmp_x >= smp.support_min_x - 1e-4)
    assert np.all(smp.zmp_x <= smp.support_max_x + 1e-4)
    # The ZMP of eq. 21 equals the centre of pressure of the explicit contact forces.
    f = smp.contact_forces
    pts = smp.points
    x = {n: pts[0, POINT_NAMES.index(n)] for n in ("support_heel", "support_toe", "swing_heel", "swing_toe")}
    normal = f[1] + f[3] + f[5] + f[7]
    cop = (x["support_heel"] * f[1] + x["support_toe"] * f[3] + x["swing_heel"] * f[5]
           + x["swing_toe"] * f[7]) / normal
    assert np.max(np.abs(cop - smp.zmp_x)) < 5e-3
    # Unilateral contact and friction on the dense grid.
    assert np.all(f[[1, 3, 5, 7]] >= -1e-3 * plan.model.body_weight_n)


@pytest.mark.parametrize("gait", GAITS)
def test_energy_balance(paper_plans, gait):
    """Contacts are stationary and there is no impact: dE/dt = sum u_i * joint rate_i, so the work of
    the joint torques up to t equals E(t) - E(0), and over a periodic step it is zero."""
    plan = paper_plans[gait]
    t = dense_times(plan)
    smp = plan.sample(t)
    energy = smp.mechanical_energy_j
    power = np.sum(smp.joint_torques * smp.joint_velocities, axis=0)
    work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(t))])
    scale = np.trapezoid(np.abs(power), t)
    assert np.max(np.abs(energy - energy[0] - work)) < 0.02 * scale
    assert abs(energy[-1] - energy[0]) < 1e-6 * abs(energy[0])


@pytest.mark.parametrize("gait", GAITS)
def test_step_geometry_clearance_and_timing(paper_plans, gait, params):
    plan = paper_plans[gait]
    step = params.paper_step_length_m
    ssp = plan.phases[0]
    assert ssp.duration == pytest.approx(0.75 * step / params.paper_speed_m_s, rel=1e-9)
    assert plan.period_s == pytest.approx(step / params.paper_speed_m_s, rel=1e-9)
    lo, hi = params.dsp1_fraction_bounds
    t_dsp = 0.25 * plan.period_s
    if gait == "three_phase":
        assert lo * t_dsp - 1e-9 <= plan.t_dsp1_s <= hi * t_dsp + 1e-9
    else:
        assert plan.t_dsp1_s == pytest.approx(t_dsp)
    pts = plan.sample([0.0, ssp.duration]).points
    toe, heel = POINT_NAMES.index("swing_toe"), POINT_NAMES.index("swing_heel")
    sup_heel, sup_toe = POINT_NAMES.index("support_heel"), POINT_NAMES.index("support_toe")
    # Eqs. 28-29: toe-off 0.2495 m behind the support heel, heel strike 0.2495 m ahead of its toe.
    assert pts[0, sup_heel, 0] - pts[0, toe, 0] == pytest.approx(step - 0.16, abs=1e-5)
    assert pts[1, toe, 0] == pytest.approx(0.0, abs=1e-5)  # the pinned rear toe drifts ~1e-6 m over the DSP
    assert pts[0, heel, 1] - pts[0, sup_toe, 1] == pytest.approx(step - 0.16, abs=1e-6)
    assert pts[1, heel, 1] == pytest.approx(0.0, abs=1e-6)
    # Eq. 26: swing toe and heel above the clearance curve during the SSP (collocation + dense).
    t = np.linspace(0.0, ssp.duration, 601)
    smp = plan.sample(t)
    curve = params.clearance_height_m * (t * (t - ssp.duration) / (-(ssp.duration / 2) ** 2)) ** 2
    assert np.all(smp.points[1, toe] >= curve - 1e-4)
    assert np.all(smp.points[1, heel] >= curve - 1e-4)
    assert smp.points[1, toe].max() > params.clearance_height_m - 1e-4


def test_three_phase_has_positive_transition_margin_two_phase_does_not(paper_plans):
    assert paper_plans["two_phase"].metrics["transition_margin_m"] <= 0.0
    assert paper_plans["three_phase"].metrics["transition_margin_m"] > 0.01


def test_mumps_ordering_comes_from_planner_yaml_per_gait(planner, params, tmp_path):
    """planner.yaml's solver.mumps_pivot_order reaches IPOPT per gait; a value outside 0..7 is refused."""
    import yaml

    from biped_planner.core.config import default_config_dir, load_planner
    from biped_planner.core.errors import ConfigError

    assert params.solver.pivot_order("three_phase") == 0 and params.solver.pivot_order("two_phase") == 7
    for gait in ("two_phase", "three_phase"):
        assert planner.solver_for(gait).options["ipopt.mumps_pivot_order"] == params.solver.pivot_order(gait)
    d = yaml.safe_load((default_config_dir() / "planner.yaml").read_text())
    d["solver"]["mumps_pivot_order"]["three_phase"] = 9
    bad = tmp_path / "planner.yaml"
    bad.write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError, match="mumps_pivot_order.three_phase"):
        load_planner(bad)


def _late_swing_heel(plan, from_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Swing heel height (m) and horizontal speed (m/s) on a dense grid over the late SSP."""
    ssp = next(ph for ph in plan.phases if ph.phase.group == "ssp")
    t = np.linspace(from_fraction * ssp.duration, ssp.duration, 400)
    v = ssp.interpolate(t)
    j = POINT_NAMES.index("swing_heel")
    heights = np.array([np.asarray(plan.model.points(v["q"][:, k]))[1, j] for k in range(t.size)])
    speeds = np.array([np.asarray(plan.model.point_velocities(v["q"][:, k], v["qd"][:, k]))[0, j]
                       for k in range(t.size)])
    return heights, speeds


def test_robust_profile_lands_the_heel_inside_its_cone(planner, params, paper_plans):
    """The robust profile's landing cone holds on a dense resampling of what is published, and it is not
    a constraint the paper optimum meets anyway."""
    from biped_planner.core.request import PlanRequest

    cone = params.profile("robust")
    robust = planner.plan(PlanRequest("two_phase", params.paper_speed_m_s, params.paper_step_length_m,
                                      profile="robust"))
    assert robust.request.profile == "robust" and not robust.verification_failures
    tol = params.verification.distance_tolerance_m
    heights, speeds = _late_swing_heel(robust, cone.landing_cone_from_ssp_fraction)
    assert np.all(heights >= np.abs(speeds) / cone.landing_cone_rate_1_s - tol)
    heights, speeds = _late_swing_heel(paper_plans["two_phase"], cone.landing_cone_from_ssp_fraction)
    assert np.min(heights - np.abs(speeds) / cone.landing_cone_rate_1_s) < -10 * tol
    assert robust.solver.objective > paper_plans["two_phase"].solver.objective


def test_profiles_come_from_planner_yaml(tmp_path):
    """A profile planner.yaml lacks is refused as a request field; an unknown one in planner.yaml is refused."""
    import yaml

    from biped_planner.core.config import default_config_dir, load_planner
    from biped_planner.core.errors import ConfigError, InvalidRequestError
    from biped_planner.core.request import PlanRequest, validate_request

    d = yaml.safe_load((default_config_dir() / "planner.yaml").read_text())
    assert d["profiles"]["default"] == "robust"  # requests without a profile get plans that walk
    del d["profiles"]["robust"]
    del d["reachable"]["region_by_profile"]["robust"]
    (tmp_path / "no_default.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError, match="default 'robust'"):
        load_planner(tmp_path / "no_default.yaml")
    d["profiles"]["default"] = "paper"
    (tmp_path / "paper_only.yaml").write_text(yaml.safe_dump(d))
    paper_only = load_planner(tmp_path / "paper_only.yaml")
    assert paper_only.profile_names == ("paper",)
    with pytest.raises(InvalidRequestError, match="profile"):
        validate_request(PlanRequest("two_phase", 0.5119, 0.4095, profile="robust"), paper_only)
    d["profiles"]["sturdy"] = {"landing_cone_rate_1_s": 5.0}
    (tmp_path / "unknown.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError, match="sturdy"):
        load_planner(tmp_path / "unknown.yaml")


def test_the_nlp_cache_never_evicts_the_nlp_it_hands_out(params):
    """First meshes stay and count against mesh_refinement.max_cached_nlps; with as many of them as the cap
    (two gaits x two profiles), a refined NLP is still built, handed out and kept until the next one."""
    from dataclasses import replace

    from biped_planner.core.planner import Planner

    small = params.with_overrides(intervals_per_phase=3, mesh=replace(params.mesh, max_cached_nlps=4))
    planner = Planner(params=small)
    for gait in ("two_phase", "three_phase"):
        for profile in ("paper", "robust"):
            planner.solver_for(gait, profile=profile)
    refined = planner.solver_for("two_phase", (4, 3), "robust")
    assert refined.transcription.counts == (4, 3) and ("two_phase", (4, 3), "robust") in planner._solvers
    planner.solver_for("two_phase", (3, 4), "robust")
    assert ("two_phase", (4, 3), "robust") not in planner._solvers and len(planner._solvers) == 5
    # warm_up's start meshes (a gait library's common meshes) stay too, in every profile warmed, whatever else
    # is solved after.
    planner.warm_up(("two_phase",), start_meshes={"two_phase": (4, 4)}, profiles=("robust", "paper"))
    for counts in ((5, 3), (3, 5), (5, 5)):
        planner.solver_for("two_phase", counts, "robust")
    assert {("two_phase", (4, 4), "paper"), ("two_phase", (4, 4), "robust")} <= set(planner._solvers)
    assert ("two_phase", (5, 5), "robust") in planner._solvers
    assert ("two_phase", (3, 5), "robust") not in planner._solvers


@pytest.mark.parametrize("gait", GAITS)
def test_two_sided_limits_are_one_nlp_row_each_bounding_what_the_gate_checks(planner, params, gait):
    """Joint position and velocity limits reach IPOPT as one range row per pair (half the slacks), and each
    row bounds exactly the gate's two rows: at random points the kept row is the first, width minus it the
    second, and nothing else of the gate's rows is left out of the NLP. The friction cones' midpoint rows are the
    middle Bernstein coefficient of their quadratic, 2 g_m - (g_0 + g_1) / 2 (between_points_rows); every other
    row is the gate's at its point."""
    import casadi as ca

    from biped_planner.core.request import PlanRequest, validate_request
    from biped_planner.core.transcription import WHOLE_INTERVAL_ROWS, Mesh

    gs = planner.solver_for(gait)
    tr = gs.transcription
    request = validate_request(PlanRequest(gait, params.paper_speed_m_s, params.paper_step_length_m), params)
    lbx, ubx = tr.bounds(request)
    rng = np.random.default_rng(3)
    p = tr.nlp_parameters(request, Mesh.uniform(tr.counts))
    offsets = np.cumsum([0] + [b.size for b in tr.constraint_blocks])
    for ph in tr.gait.phases:
        fn = tr.path_functions[ph.name]
        kept, widths = fn.nlp_ineq_rows, fn.nlp_ineq_upper
        dropped = sorted(set(range(len(fn.ineq_names))) - set(kept))
        assert len(dropped) == 12 and {fn.ineq_names[i] for i in dropped} == {"joint_limit", "joint_velocity_limit"}
        k = [b.name for b in tr.constraint_blocks].index(f"{ph.name}.path_ineq")
        gate_rows = ca.Function("gate", [tr.x, tr.p], [tr.path_inequalities[ph.name]])
        for _ in range(3):
            x = rng.uniform(np.maximum(lbx, -2.0), np.minimum(ubx, 2.0))
            gate = np.asarray(gate_rows(x, p))
            nlp = np.asarray(gs.constraint_fn(x, p)).ravel()[offsets[k]:offsets[k + 1]].reshape(gate.shape[1], -1).T
            expected = gate.copy()
            cones = [i for i, name in enumerate(fn.ineq_names) if name in WHOLE_INTERVAL_ROWS]
            assert len(cones) >= 2
            mid = np.arange(1, gate.shape[1], 2)
            expected[np.ix_(cones, mid)] = 2 * gate[np.ix_(cones, mid)] - 0.5 * (gate[np.ix_(cones, mid - 1)]
                                                                                + gate[np.ix_(cones, mid + 1)])
            assert not np.allclose(expected[cones], gate[cones])  # (so the rows below are the combination)
            np.testing.assert_allclose(nlp, expected[kept, :], atol=1e-9)
            for row, width in enumerate(widths):
                if np.isfinite(width):  # a range row: its pair is width - row
                    pair = kept[row] + 1
                    assert pair in dropped
                    np.testing.assert_allclose(width - nlp[row], gate[pair, :], atol=1e-9)
        assert np.all(tr.ubg[offsets[k]:offsets[k + 1]] == np.tile(widths, gate.shape[1]))


@pytest.mark.parametrize("gait", GAITS)
def test_a_joint_limit_back_off_moves_exactly_its_rows_inward(planner, gait):
    """GaitTranscription.g_bounds: the joint position and velocity rows of every phase's path block move inward
    by their back-off on both sides (a range row's lower bound up, its upper bound down, its width less twice the
    back-off); no other row moves; without a back-off the NLP's own bounds come back."""
    tr = planner.solver_for(gait).transcription
    assert tr.g_bounds({})[0] is tr.lbg and tr.g_bounds(None)[1] is tr.ubg
    backoff = {"joint_limit": 0.01, "joint_velocity_limit": 0.3}
    lbg, ubg = tr.g_bounds(backoff)
    offsets = np.cumsum([0] + [b.size for b in tr.constraint_blocks])
    moved = 0
    for k, block in enumerate(tr.constraint_blocks):
        sl = slice(offsets[k], offsets[k + 1])
        if not block.name.endswith(".path_ineq"):
            assert np.array_equal(lbg[sl], tr.lbg[sl]) and np.array_equal(ubg[sl], tr.ubg[sl])
            continue
        fn = tr.path_functions[block.name.split(".")[0]]
        names = np.tile([fn.ineq_names[i] for i in fn.nlp_ineq_rows], block.size // len(fn.nlp_ineq_rows))
        shift = np.array([backoff.get(n, 0.0) for n in names])
        np.testing.assert_allclose(lbg[sl] - tr.lbg[sl], shift, atol=1e-15)
        ranged = np.isfinite(tr.ubg[sl])
        np.testing.assert_allclose(tr.ubg[sl][ranged] - ubg[sl][ranged], shift[ranged], atol=1e-12)
        assert np.all(ubg[sl][~ranged] == np.inf)
        assert np.all(ubg[sl] - lbg[sl] >= 0)
        moved += int(np.count_nonzero(shift))
    points = sum(b.size // len(tr.path_functions[b.name.split(".")[0]].nlp_ineq_rows)
                 for b in tr.constraint_blocks if b.name.endswith(".path_ineq"))
    assert moved == 12 * points  # 6 joint position + 6 joint velocity range rows at every collocation point


def test_an_overshot_joint_limit_is_tightened_by_the_factor_up_to_its_cap(planner, params):
    """Planner._tightened: a family whose dense samples overshoot the gate's tolerance is backed off by
    backoff_factor x the overshoot more each round, never past its cap; one within tolerance is left alone."""
    m, th = params.mesh, params.verification
    over = 3 * th.joint_position_tolerance_rad
    figures = {"max_joint_position_violation_rad": over,
               "max_joint_velocity_violation_rad_s": th.joint_velocity_tolerance_rad_s}  # at tolerance: passes
    first = planner._tightened({}, figures)
    assert first == {"joint_limit": pytest.approx(m.backoff_factor * over)}
    second = planner._tightened(first, figures)
    assert second["joint_limit"] == pytest.approx(2 * m.backoff_factor * over) and first["joint_limit"] < second[
        "joint_limit"]
    assert planner._tightened(first, {**figures, "max_joint_position_violation_rad": 1.0}) == {
        "joint_limit": m.max_joint_position_backoff_rad}
    assert planner._tightened(first, {"max_joint_velocity_violation_rad_s": 10.0}) == {
        "joint_limit": first["joint_limit"], "joint_velocity_limit": m.max_joint_velocity_backoff_rad_s}
    assert planner._tightened(first, {}) == first
