"""Mutation checks of the verification gate (issue 38): a real plan that passed the gate, made wrong on purpose in
one way at a time, must be refused by `verify` with the figure of that fault named in its failures.

The plan is the paper case (two_phase, 0.5119 m/s, 0.4095 m) in the default (robust) profile, solved once for this
module (~15 s; the robust profile has the landing cone). Each test first checks that the unmutated plan passes with
the figure under its threshold (so a refusal is the mutation's doing), then that the mutated plan is refused with
that figure over its threshold and named. Where the mutation touches nothing else the gate measures, the test also
checks that no other figure known here fails (figures added to the gate later are not held against it).

The mutations edit the solved values behind the plan's interpolants (PhaseTrajectory arrays). Between collocation
points q is the knot's value plus the integral of qd, and qd the knot's value plus the integral of qdd, so editing q
or qd at a knot column 2k moves interval k as a whole; qdd, u and forces are quadratic through the interval's three
columns 2k, 2k + 1, 2k + 2.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np
import pytest

from biped_planner.core.gaits import Gait, free_coordinates
from biped_planner.core.model import JOINT_KINDS, JOINT_MATRIX, JOINT_OFFSET, POINT_NAMES
from biped_planner.core.request import PlanRequest
from biped_planner.core.solution import verify
from tests.test_gate import assert_within_thresholds, independent_check

pytestmark = pytest.mark.slow

# Gate figure -> the label `verify` names it by in `failures` ("<label> <value> > <limit>"), and its threshold
# (planner.yaml verification:). The figures the gate has today; a test ignores failures of figures not listed.
FIGURES = {
    "max_dynamics_residual": ("dynamics residual (relative)", "dynamics_residual_rel"),
    "max_effort_residual_share": ("effort residual (share of the joint's peak)", "effort_residual_share"),
    "max_friction_violation_body_weights": ("friction cone (body weights)", "force_tolerance_body_weights"),
    "max_friction_ratio_excess": ("friction ratio over mu (relative)", "friction_ratio_excess"),
    "max_unilateral_violation_body_weights": ("unilateral force (body weights)", "force_tolerance_body_weights"),
    "max_clearance_violation_m": ("clearance / ground (m)", "distance_tolerance_m"),
    "max_joint_position_violation_rad": ("joint position limit (rad)", "joint_position_tolerance_rad"),
    "max_joint_velocity_violation_rad_s": ("joint velocity limit (rad/s)", "joint_velocity_tolerance_rad_s"),
    "max_effort_violation_n_m": ("effort limit (N m)", "effort_tolerance_n_m"),
    "max_zmp_outside_support_m": ("ZMP outside the support polygon (m)", "zmp_outside_support_m"),
    "max_zmp_cop_gap_m": ("ZMP off the centre of pressure (m)", "zmp_cop_gap_m"),
    "max_landing_cone_violation_m": ("landing cone (m)", "distance_tolerance_m"),
    "max_contact_drift_m": ("contact drift (m)", "contact_drift_m"),
    "periodicity_error": ("periodicity", "periodicity"),
    "boundary_error": ("boundary states", "periodicity"),
    "max_constraint_violation": ("constraints at collocation points", "collocation_violation"),
}
# Gate figure -> the figure of the independent re-check (tests/test_gate.py: the interpolants on random times, the
# Lagrange form of the dynamics) that must catch the same mutation; a joint limit's key is its joint's kind.
INDEPENDENT = {
    "max_dynamics_residual": "residual_rel", "max_friction_violation_body_weights": "friction",
    "max_unilateral_violation_body_weights": "unilateral", "max_clearance_violation_m": "clearance",
    "max_joint_position_violation_rad": None, "max_joint_velocity_violation_rad_s": "joint_rate",
    "max_effort_violation_n_m": "effort", "max_zmp_outside_support_m": "zmp_out",
    "max_landing_cone_violation_m": "landing_cone", "max_contact_drift_m": "drift", "periodicity_error": "periodicity",
    "boundary_error": "boundary",
}
JOINT_IDS = ("support_ankle", "support_knee", "support_hip", "swing_hip", "swing_knee", "swing_ankle")  # model order


class Passed(NamedTuple):
    """A plan that passed the gate, and what `verify` needs to judge it (and its mutants) again."""

    plan: object
    path_functions: dict
    p: np.ndarray
    violation: float  # its NLP constraints' largest violation at the collocation points
    planner: object
    thresholds: object
    check: object  # its own verification by `verify` (the figures each mutation is compared with)
    params: object
    independent: dict  # its figures on the independent re-check


@pytest.fixture(scope="module")
def passed(planner, params) -> Passed:
    plan = planner.plan(PlanRequest("two_phase", params.paper_speed_m_s, params.paper_step_length_m))
    assert not plan.verification_failures
    tr = planner.solver_for(plan.request.gait_type, plan.mesh.counts, plan.request.profile).transcription
    p = tr.path_parameters(plan.request, params.friction_coefficient)
    violation = plan.verification["max_constraint_violation"]
    return Passed(plan, tr.path_functions, p, violation, planner, params.verification,
                  verify(plan, tr.path_functions, p, violation, params.verification), params,
                  independent_check(plan, params))


def gate(g: Passed, plan, violation: float | None = None, p: np.ndarray | None = None):
    return verify(plan, g.path_functions, g.p if p is None else p, g.violation if violation is None else violation,
                  g.thresholds)


def mutated(plan, phase: int, **edits):
    """A copy of the plan with phase `phase`'s arrays edited in place by edits[name](array copy)."""
    phases = list(plan.phases)
    ph = phases[phase]
    new = {}
    for name, edit in edits.items():
        a = getattr(ph, name).copy()
        edit(a)
        new[name] = a
    phases[phase] = dataclasses.replace(ph, **new)
    return dataclasses.replace(plan, phases=phases)


def named(check, figure: str) -> bool:
    label = FIGURES[figure][0]
    return any(f.startswith(label + " ") for f in check.failures)


def independent_limit(g: Passed, figure: str) -> float:
    th = getattr(g.thresholds, FIGURES[figure][1])
    if figure == "max_joint_velocity_violation_rad_s":  # the re-check reports the largest rate itself
        return g.plan.model.robot.joint_limits.velocity_rad_s + th
    return th


def assert_refused(g: Passed, bad, figure: str, only: bool = False, original=None, joint_kind: str | None = None,
                   also: tuple[str, ...] = (), **gate_kwargs):
    """The original plan passes with `figure` under its threshold; `bad` is refused with `figure` over it, named.
    only: no other figure listed in FIGURES fails for `bad` (the mutation touches nothing else the gate measures)
    but those in `also` (what the mutation necessarily changes too, e.g. the torques a moved robot needs).
    The independent re-check (tests/test_gate.py) must see the same: the original within, `bad` over the threshold
    (joint_kind: the joint limit's kind, its key there)."""
    limit = getattr(g.thresholds, FIGURES[figure][1])
    before = g.check if original is None else gate(g, original)
    assert before.passed, before.failures
    assert before.figures[figure] <= limit, (figure, before.figures[figure])
    check = gate(g, bad, **gate_kwargs)
    assert not check.passed
    assert named(check, figure), (figure, check.failures)
    assert check.figures[figure] > limit, (figure, check.figures[figure], limit)
    if only:
        others = [f for f in FIGURES if f != figure and f not in also and f in check.figures and named(check, f)]
        assert not others, check.failures
    if figure in INDEPENDENT:
        key = INDEPENDENT[figure] or joint_kind
        own = g.independent if original is None else independent_check(original, g.params)
        caught = independent_check(bad, g.params)
        assert own[key] <= independent_limit(g, figure) < caught[key], (key, own[key], caught[key])
    return check


def interval_columns(k: int) -> list[int]:
    """The three collocation columns of interval k (knot, midpoint, knot)."""
    return [2 * k, 2 * k + 1, 2 * k + 2]


def body_weight(g: Passed) -> float:
    return g.plan.model.body_weight_n


def mid_ssp(g: Passed) -> int:
    return g.plan.phases[0].n_intervals // 2


# --- the mutations ---------------------------------------------------------------------------------------------
def test_the_plan_passes_unmutated_with_every_figure_under_its_threshold(passed):
    check = gate(passed, passed.plan)
    assert check.passed, check.failures
    for figure, (_, threshold) in FIGURES.items():
        if figure in check.figures:
            assert check.figures[figure] <= getattr(passed.thresholds, threshold), figure
    assert {"periodicity_error", "max_landing_cone_violation_m", "max_dynamics_residual"} <= set(check.figures)
    assert_within_thresholds(passed.plan, passed.params)  # and on the independent re-check


def test_a_torque_the_dynamics_do_not_balance_is_refused_as_a_dynamics_residual(passed):
    """+2 N m on the support ankle over one mid-SSP interval (1 % of the effort limit; nothing else changes): the
    relative residual fails, and the torque is missing from the motion, a share of the ankle's peak effort too."""
    def edit(u):
        u[0, interval_columns(mid_ssp(passed))] += 2.0

    check = assert_refused(passed, mutated(passed.plan, 0, u=edit), "max_dynamics_residual")
    others = [f for f in FIGURES if f not in ("max_dynamics_residual", "max_effort_residual_share") and named(check, f)]
    assert not others, check.failures


def test_a_torque_the_motion_does_not_need_is_refused_by_its_share_of_the_joints_peak(passed):
    """The check behind an inverse dynamics of the bag (analysis/id_audit: efforts within 1 % of each joint's peak):
    on the joint kind with the smallest peak effort, 1.5 x the tolerated share of that peak over one mid-SSP
    interval. Against the largest generalized-force term that is under the relative residual's tolerance, so only
    this check refuses it; the audit of the mutant's samples finds the same share."""
    from biped_planner.analysis.id_audit import audit
    from biped_planner.core.multistep import sample_steps
    from biped_planner.core.urdf import DEFAULT_JOINT_NAMES

    th, plan = passed.thresholds, passed.plan
    u_all = np.abs(np.concatenate([ph.u for ph in plan.phases], axis=1))  # model order: JOINT_IDS
    peaks = np.maximum(u_all[[2, 1, 0]].max(axis=1), u_all[[3, 4, 5]].max(axis=1))  # hip, knee, ankle
    kind = int(np.argmin(peaks))
    joint = (2, 1, 0)[kind]  # the support leg's joint of that kind
    torque = 1.5 * th.effort_residual_share * peaks[kind]
    scale = passed.check.figures["max_dynamics_residual_abs"] / passed.check.figures["max_dynamics_residual"]
    assert torque / scale < 0.5 * th.dynamics_residual_rel, (torque, scale)  # the premise: the old check passes it

    def edit(u):
        u[joint, interval_columns(mid_ssp(passed))] += torque

    bad = mutated(plan, 0, u=edit)
    check = assert_refused(passed, bad, "max_effort_residual_share", only=True)
    assert check.figures["max_effort_residual_share"] == pytest.approx(1.5 * th.effort_residual_share, rel=0.1)
    seen = audit(sample_steps(bad, 2, 1000.0, list(DEFAULT_JOINT_NAMES)), profile=plan.request.profile)  # both roles
    assert seen.worst_effort_share() == pytest.approx(check.figures["max_effort_residual_share"], rel=0.1)


def test_forces_whose_centre_of_pressure_leaves_the_zmp_are_refused(passed):
    """In mid-SSP, normal force moved from the support heel to its toe so that the centre of pressure lies 1.5 x the
    tolerance ahead of the published ZMP (the totals unchanged): refused by that gap (the moment the move adds shows in
    the dynamics checks too), and the audit of the samples finds the same gap between CoP and ZMP."""
    from biped_planner.analysis.id_audit import audit
    from biped_planner.core.multistep import sample_steps
    from biped_planner.core.urdf import DEFAULT_JOINT_NAMES

    ph = passed.plan.phases[0]
    names = ph.phase.force_names
    heel, toe = names.index("support_heel_fy"), names.index("support_toe_fy")
    cols = interval_columns(mid_ssp(passed))
    shift = 1.5 * passed.thresholds.zmp_cop_gap_m
    moved = shift / passed.plan.model.robot.foot.length_m  # share of the foot's normal force moved heel -> toe

    def edit(forces):
        total = forces[heel, cols] + forces[toe, cols]
        forces[heel, cols] -= moved * total
        forces[toe, cols] += moved * total

    bad = mutated(passed.plan, 0, forces=edit)
    check = assert_refused(passed, bad, "max_zmp_cop_gap_m", only=True,
                           also=("max_dynamics_residual", "max_effort_residual_share"))
    assert check.figures["max_zmp_cop_gap_m"] == pytest.approx(shift, rel=0.1)
    seen = audit(sample_steps(bad, 1, 1000.0, list(DEFAULT_JOINT_NAMES)), profile=passed.plan.request.profile)
    assert np.max(np.abs(seen.cop_error_m)) == pytest.approx(shift, rel=0.15)


def test_a_zmp_pushed_out_of_the_support_polygon_is_refused(passed):
    """The torso's angular acceleration +5 rad/s^2 over one mid-SSP interval: the ZMP leaves the support foot (the
    dynamics residual fails too: the torques no longer produce that acceleration)."""
    def edit(qdd):
        qdd[3, interval_columns(mid_ssp(passed))] += 5.0

    assert_refused(passed, mutated(passed.plan, 0, qdd=edit), "max_zmp_outside_support_m")


def test_a_force_past_the_friction_cone_is_refused(passed, params):
    """The support heel's tangential force set 0.01 body weights past mu x the foot's normal force, over one
    interval."""
    names = passed.plan.phases[0].phase.force_names
    fx = names.index("support_heel_fx")
    fy = [i for i, n in enumerate(names) if n.startswith("support") and n.endswith("_fy")]
    cols = interval_columns(mid_ssp(passed))

    def edit(forces):
        forces[fx, cols] = params.friction_coefficient * forces[fy][:, cols].sum(axis=0) + 0.01 * body_weight(passed)

    check = assert_refused(passed, mutated(passed.plan, 0, forces=edit), "max_friction_violation_body_weights")
    assert check.figures["max_friction_violation_body_weights"] == pytest.approx(0.01, rel=0.05)


def test_a_lightly_loaded_foot_past_mu_is_refused_by_its_friction_ratio(passed, params):
    """A lightly loaded foot (the rear foot late in double support, 6-30 N) given a tangential force of 1.01 mu its
    normal force over one interval: within the cone's absolute tolerance (0.29 N), so only the ratio sees it."""
    dsp = next(i for i, ph in enumerate(passed.plan.phases) if ph.phase.name != "ssp" and any(
        n.startswith("swing") and n.endswith("_fx") for n in ph.phase.force_names))
    ph = passed.plan.phases[dsp]
    names = ph.phase.force_names
    fx = next(i for i, n in enumerate(names) if n.startswith("swing") and n.endswith("_fx"))
    fy = [i for i, n in enumerate(names) if n.startswith("swing") and n.endswith("_fy")]
    normal = ph.forces[fy].sum(axis=0)
    light = [k for k in range(ph.n_intervals) if 6.0 <= normal[interval_columns(k)].min()
             and normal[interval_columns(k)].max() <= 30.0]
    assert light, normal
    cols = interval_columns(light[0])

    def edit(forces):
        forces[fx, cols] = 1.01 * params.friction_coefficient * forces[fy][:, cols].sum(axis=0)

    check = assert_refused(passed, mutated(passed.plan, dsp, forces=edit), "max_friction_ratio_excess")
    assert check.figures["max_friction_ratio_excess"] == pytest.approx(0.01, rel=0.05)
    assert check.figures["max_friction_violation_body_weights"] <= passed.thresholds.force_tolerance_body_weights


def test_a_pulling_contact_force_is_refused_as_unilateral(passed):
    """The support toe's normal force -0.01 body weights (the ground pulling) over one interval."""
    names = passed.plan.phases[0].phase.force_names

    def edit(forces):
        forces[names.index("support_toe_fy"), interval_columns(mid_ssp(passed))] = -0.01 * body_weight(passed)

    check = assert_refused(passed, mutated(passed.plan, 0, forces=edit), "max_unilateral_violation_body_weights")
    assert check.figures["max_unilateral_violation_body_weights"] == pytest.approx(0.01, rel=0.05)


def test_a_swing_foot_under_the_clearance_curve_is_refused(passed):
    """The swing leg turned 0.1 rad about the hip (links femur, tibia, foot of leg b) over one mid-SSP interval: its
    foot comes down under eq. 26's curve."""
    def edit(q):
        q[4:, 2 * mid_ssp(passed)] -= 0.1

    assert_refused(passed, mutated(passed.plan, 0, q=edit), "max_clearance_violation_m")


def test_a_higher_clearance_than_the_plan_was_solved_for_is_refused(passed, params):
    """The same plan judged for a 0.07 m clearance (solved for 0.055 m): its swing foot is under that curve."""
    request = dataclasses.replace(passed.plan.request, clearance_height_m=0.07)
    bad = dataclasses.replace(passed.plan, request=request)
    assert_refused(passed, bad, "max_clearance_violation_m", only=True, p=_path_parameters(passed, request, params))


def _path_parameters(g: Passed, request, params) -> np.ndarray:
    tr = g.planner.solver_for(request.gait_type, g.plan.mesh.counts, request.profile).transcription
    return tr.path_parameters(request, params.friction_coefficient)


def test_a_front_toe_below_the_ground_is_refused(passed):
    """In double support the front foot turns down about its heel: that foot turned 0.05 rad further down over one
    late-DSP interval puts its toe below the ground (the rear toe leaves its pin too: contact drift)."""
    ph = passed.plan.phases[1]
    k = ph.n_intervals - 4
    assert "support_toe" in ph.phase.airborne_points

    def edit(q):
        q[0, 2 * k] -= 0.05

    bad = mutated(passed.plan, 1, q=edit)
    toe = POINT_NAMES.index("support_toe")
    heights = [float(np.asarray(passed.plan.model.points(p.phases[1].q[:, 2 * k]))[1, toe]) for p in (passed.plan, bad)]
    assert heights[0] >= 0.0 > heights[1], heights
    assert_refused(passed, bad, "max_clearance_violation_m")


def test_a_heel_landing_too_fast_for_its_height_is_refused_by_the_landing_cone(passed):
    """The swing leg's rate +0.5 rad/s from a knot in the late SSP (the cone's part): the heel moves forward faster
    than 20 x its height (and the swing leg moved so needs other torques: the dynamics checks may fail too)."""
    k = passed.plan.phases[0].n_intervals - 4

    def edit(qd):
        qd[4:, 2 * k] += 0.5

    assert_refused(passed, mutated(passed.plan, 0, qd=edit), "max_landing_cone_violation_m", only=True,
                   also=("max_dynamics_residual", "max_effort_residual_share"))


@pytest.mark.parametrize("joint", range(6), ids=JOINT_IDS)
def test_a_joint_past_its_position_limit_is_refused(passed, joint):
    """Joint `joint` pushed 0.02 rad past its nearer limit at the SSP interval where it comes closest to one, by
    turning every link beyond it (toward the swing foot) together: that joint alone changes."""
    ph = passed.plan.phases[0]
    lo, hi = passed.plan.model.robot.joint_limits.for_joint(JOINT_KINDS[joint])
    knots = (JOINT_MATRIX @ ph.q + JOINT_OFFSET[:, None])[joint, 0:-1:2]  # interval starts
    inner = np.arange(1, ph.n_intervals - 1)  # not the phase ends (periodicity, heel strike)
    k = int(inner[np.argmin(np.minimum(knots[inner] - lo, hi - knots[inner]))])
    change = -(knots[k] - lo + 0.02) if knots[k] - lo < hi - knots[k] else hi - knots[k] + 0.02
    # joint j = +-(link j+1 - link j): turning links j+1.. by d changes it by +d (support side) or -d (swing side)
    delta = change if joint < 3 else -change

    def edit(q):
        q[joint + 1:, 2 * k] += delta

    bad = mutated(passed.plan, 0, q=edit)
    moved = (JOINT_MATRIX @ (bad.phases[0].q - ph.q))[:, 2 * k]
    assert moved[joint] == pytest.approx(change) and np.allclose(np.delete(moved, joint), 0.0)
    check = assert_refused(passed, bad, "max_joint_position_violation_rad", only=(JOINT_IDS[joint] == "swing_ankle"),
                           joint_kind=JOINT_KINDS[joint])
    assert check.figures["max_joint_position_violation_rad"] >= 0.02 - 1e-3


def test_a_joint_rate_past_the_velocity_limit_is_refused(passed):
    """The swing foot's rate +40 rad/s from a mid-SSP knot (the limit is 20 rad/s)."""
    def edit(qd):
        qd[6, 2 * mid_ssp(passed)] += 40.0

    assert_refused(passed, mutated(passed.plan, 0, qd=edit), "max_joint_velocity_violation_rad_s")


def test_an_effort_above_the_limit_is_refused(passed):
    """The support knee's torque 205 N m over one interval (the limit is 200 N m)."""
    limit = passed.plan.model.robot.joint_limits.effort_n_m

    def edit(u):
        u[1, interval_columns(mid_ssp(passed))] = limit + 5.0

    check = assert_refused(passed, mutated(passed.plan, 0, u=edit), "max_effort_violation_n_m")
    assert check.figures["max_effort_violation_n_m"] == pytest.approx(5.0)


def test_a_support_toe_that_drifts_is_refused(passed):
    """The whole robot turned 1 mrad about the support heel from one mid-SSP interval on: the support toe, held on
    the ground, lifts 0.16 mm. Turned so, gravity needs other joint torques: at this drift about 2.5 % of the smallest
    peak effort, which the effort residual sees too (nothing else the gate measures moves past its threshold)."""
    def edit(q):
        q[:, 2 * mid_ssp(passed)] += 1e-3

    check = assert_refused(passed, mutated(passed.plan, 0, q=edit), "max_contact_drift_m", only=True,
                           also=("max_effort_residual_share",))
    assert check.figures["max_contact_drift_m"] == pytest.approx(passed.plan.model.robot.foot.length_m * 1e-3,
                                                                 rel=0.1)


def test_a_pinned_rear_toe_that_drifts_is_refused(passed):
    """In double support the rear toe is pinned: the rear leg turned 5 mrad about the hip over one mid-DSP interval
    moves it."""
    k = passed.plan.phases[1].n_intervals // 2

    def edit(q):
        q[4:, 2 * k] += 5e-3

    assert_refused(passed, mutated(passed.plan, 1, q=edit), "max_contact_drift_m")


def test_a_step_that_does_not_end_where_it_started_is_refused_by_periodicity(passed):
    """The torso's angle at the step's end +1 mrad: the stored end column, and the interpolant's end with it (the
    torso's rate at the last interval's midpoint raised so that Simpson's rule over that interval gains 1 mrad)."""
    last = len(passed.plan.phases) - 1
    h = passed.plan.phases[last].knots[-1] - passed.plan.phases[last].knots[-2]

    def edit_q(q):
        q[3, -1] += 1e-3

    def edit_qd(qd):
        qd[3, -2] += 1e-3 * 6 / (4 * h)

    bad = mutated(passed.plan, last, q=edit_q, qd=edit_qd)
    end = bad.phases[last].interpolate(np.array([bad.phases[last].duration]))["q"][3, 0]
    assert end - passed.plan.phases[last].q[3, -1] == pytest.approx(1e-3, rel=1e-6)
    check = assert_refused(passed, bad, "periodicity_error", only=True)
    assert check.figures["periodicity_error"] == pytest.approx(1e-3)


def as_transition_step(plan, start_state=None, end_state=None):
    """The same solved step judged as a walk's transition step (same phases, kind "transition"), between boundary
    states that default to the plan's own start and end."""
    first, last = plan.phases[0], plan.phases[-1]
    own_start = tuple(np.concatenate([first.q[:, 0], first.qd[:, 0]]))
    own_end = tuple(np.concatenate([last.q[:, -1], last.qd[:, -1]]))
    gait = Gait(f"{plan.gait.name}/transition", plan.gait.phases, "transition")
    request = dataclasses.replace(plan.request, gait_type=gait.name, start_state=start_state or own_start,
                                  end_state=end_state or own_end)
    return dataclasses.replace(plan, gait=gait, request=request)


@pytest.mark.parametrize("where", ("end", "start"))
def test_a_walk_step_off_its_boundary_state_is_refused(passed, where):
    """A transition step whose end (in a coordinate its last phase leaves free), or start, is 1 mrad off the state
    it was asked for. The step between its own ends passes first."""
    good = as_transition_step(passed.plan)
    last = passed.plan.phases[-1]
    if where == "end":
        free = list(free_coordinates(last.phase))[0]
        target = np.concatenate([last.q[:, -1], last.qd[:, -1]])
        target[free] += 1e-3
        bad = as_transition_step(passed.plan, end_state=tuple(target))
    else:
        first = passed.plan.phases[0]
        target = np.concatenate([first.q[:, 0], first.qd[:, 0]])
        target[7 + 3] += 1e-3  # the torso's rate
        bad = as_transition_step(passed.plan, start_state=tuple(target))
    check = assert_refused(passed, bad, "boundary_error", only=True, original=good)
    assert check.figures["boundary_error"] == pytest.approx(1e-3)
    assert "periodicity_error" not in check.figures


def test_a_walk_step_asked_to_end_standing_while_moving_is_refused(passed):
    """The same step asked to end at rest (end_state None: standing): it ends moving."""
    good = as_transition_step(passed.plan)
    bad = dataclasses.replace(good, request=dataclasses.replace(good.request, end_state=None))
    assert_refused(passed, bad, "boundary_error", original=good)


def test_a_solution_off_its_collocation_constraints_is_refused(passed):
    """One NLP variable of the plan's raw solution moved by 1e-3: the NLP's own constraints at the collocation
    points, evaluated by the planner, are violated, and the gate refuses that violation."""
    plan = passed.plan
    x = plan.raw_solution.copy()
    x[x.size // 2] += 1e-3
    _, violation, _, _ = passed.planner.evaluate(plan.request, plan.mesh, x)
    _, own, _, _ = passed.planner.evaluate(plan.request, plan.mesh, plan.raw_solution)
    assert own == pytest.approx(passed.violation, abs=1e-12)
    assert_refused(passed, plan, "max_constraint_violation", only=True, violation=violation)
