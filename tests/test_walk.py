"""Walks in the core: hostile requests refused before any solve, naming the segment; a walk from standing to
standing whose every step passed the gate, at rest at both ends, continuous across step boundaries, accepted by
joint_trajectory_controller's default checks, and walked and stood in MuJoCo."""

from __future__ import annotations

import numpy as np
import pytest

from biped_planner.core.config import load_planner
from biped_planner.core.errors import InvalidRequestError, UnreachableRequestError
from biped_planner.core.gaits import free_coordinates, make_gait
from biped_planner.core.urdf import DEFAULT_JOINT_NAMES
from biped_planner.core.walk import WalkRequest, WalkSegment, plan_walk, toe_off_state, validate_walk

PAPER = (0.5119, 0.4095)
JOINTS = list(DEFAULT_JOINT_NAMES)
RATE_HZ = load_planner().walk.sample_rate_hz  # what walks are published at


@pytest.mark.parametrize(("segments", "field", "error"), [
    ((), "segments", InvalidRequestError),
    ((WalkSegment(*PAPER, 5000),), "segments[0].steps", InvalidRequestError),
    ((WalkSegment(*PAPER, 1), WalkSegment(*PAPER, 1), WalkSegment(float("nan"), 0.4, 1)), "segments[2].speed_m_s",
     InvalidRequestError),
    ((WalkSegment(*PAPER, 1), WalkSegment(5.0, 0.4, 1)), "segments[1].", UnreachableRequestError),
    ((WalkSegment(*PAPER, 1.5),), "segments[0].steps", InvalidRequestError),
])
def test_hostile_walks_are_refused_naming_the_segment(params, segments, field, error):
    with pytest.raises(error) as info:
        validate_walk(WalkRequest("two_phase", segments), params)
    assert info.value.field.startswith(field), info.value.field
    assert type(info.value) is error


def test_walk_start_and_end_are_checked(params):
    with pytest.raises(InvalidRequestError, match="start_state"):
        validate_walk(WalkRequest("two_phase", (WalkSegment(*PAPER, 1),), start="walking"), params)
    with pytest.raises(InvalidRequestError, match="end"):
        validate_walk(WalkRequest("two_phase", (WalkSegment(*PAPER, 1),), end="running"), params)
    with pytest.raises(InvalidRequestError, match="gait_type"):
        validate_walk(WalkRequest("hopping", (WalkSegment(*PAPER, 1),)), params)


def test_free_coordinates_leave_each_contact_set_its_degrees_of_freedom():
    # 7 link angles less one per constrained direction of the non-root contacts
    for key in ("two_phase/initiation", "three_phase/termination", "three_phase"):
        for ph in make_gait(key, (0.2, 0.8)).phases:
            rows = sum(len(c.directions) for c in ph.contacts if c.point != "support_heel")
            assert len(free_coordinates(ph)) == 7 - rows, (key, ph.name)


@pytest.fixture(scope="module")
def walk(planner, library_periodic):
    """standing -> one periodic step of the paper case -> standing, three-phase (periodic step from the library)."""
    return plan_walk(planner, WalkRequest("three_phase", (WalkSegment(*PAPER, 1),)), periodic=library_periodic)


def test_every_step_of_a_walk_passed_the_gate_and_meets_its_neighbours(walk, params):
    kinds = [s.kind for s in walk.steps]
    assert kinds == ["initiation", "periodic", "termination"]
    from biped_planner.core.answer import ANSWER_PATHS

    paths = [s["answer_path"] for s in walk.summary()["steps"]]  # the path as data: what walk --json prints
    assert paths[0::2] == ["transient", "transient"] and paths[1] in ANSWER_PATHS, paths
    th = params.verification
    for s in walk.steps:
        assert not s.plan.verification_failures, (s.kind, s.plan.verification_failures)
        closure = s.plan.verification.get("boundary_error", s.plan.verification.get("periodicity_error"))
        assert closure <= th.periodicity
        assert s.plan.verification["max_path_violation_ratio"] <= 1.0
    # Each step ends where the next begins: the periodic step's toe-off state, in the free coordinates of the
    # ending phase (the others are held by its contacts: equal to the contact drift the gate bounds).
    for a, b in zip(walk.steps[:-1], walk.steps[1:]):
        end, start = a.plan.phases[-1], b.plan.phases[0]
        free = list(free_coordinates(end.phase))
        assert np.allclose(end.q[free, -1], start.q[free, 0], atol=1e-6)
        assert np.allclose(end.qd[free, -1], start.qd[free, 0], atol=1e-6)
        assert np.allclose(end.q[:, -1], start.q[:, 0], atol=1e-3)
    # The initiation ends on the periodic plan's own toe-off state (the anchor it was planned to), all seven angles.
    init_end = walk.steps[0].plan.phases[-1]
    assert np.allclose(np.asarray(toe_off_state(walk.periodic_plans[0]))[:7], init_end.q[:, -1], atol=1e-3)


def test_walk_samples_rest_at_both_ends_and_are_continuous(walk):
    s = walk.samples(RATE_HZ, JOINTS)
    assert np.all(np.diff(s.t) > 0)
    assert np.max(np.abs(s.velocities[:, 0])) < 1e-9 and np.max(np.abs(s.velocities[:, -1])) < 1e-9
    assert abs(s.t[-1] - walk.duration_s) < 1e-9
    # Step boundaries are on the grid; across each, positions and velocities change no more than nearby samples do.
    boundaries = np.cumsum([st.plan.period_s for st in walk.steps])[:-1]
    for b in boundaries:
        i = int(np.argmin(np.abs(s.t - b)))
        assert abs(s.t[i] - b) < 1e-9
        step = np.abs(np.diff(s.positions[:, i - 3:i + 4], axis=1)).max(axis=0)
        assert step[3] <= 2.0 * max(step[2], step[4]) + 1e-6
    # ZMP inside the support polygon at every sample.
    assert np.all(s.zmp_x >= s.support_min_x - 1e-3) and np.all(s.zmp_x <= s.support_max_x + 1e-3)
    # The initiation and the periodic step land one step length ahead each, the termination
    # walk.termination_step_fraction of one: the walk ends standing, the rear heel two step lengths ahead, the hips
    # over the middle of the support polygon (the centre of mass settled over the support).
    assert abs(s.support_min_x[-1] - 2 * PAPER[1]) < 0.03
    assert abs(s.hip_position[0, -1] - 0.5 * (s.support_min_x[-1] + s.support_max_x[-1])) < 0.05


def test_walk_is_exactly_at_rest_at_both_ends_and_agrees_with_an_independent_inverse_dynamics_at_1_khz(walk, robot):
    """Every 1 kHz sample of the walk, the standing phases included, against Pinocchio's inverse dynamics of the
    published motion and forces (tests/audit_pinocchio.py); the first and last sample at rest in rates and
    accelerations, the ground reaction there the robot's weight."""
    from biped_planner.analysis.id_audit import audit
    from tests.test_walk_physics import COP_M, EFFORT_SHARE, NEWTON_N

    s = walk.samples(1000.0, JOINTS)
    for i in (0, -1):
        assert np.max(np.abs(s.velocities[:, i])) <= 1e-6 and np.max(np.abs(s.accelerations[:, i])) <= 1e-2
        weight = robot.total_mass_kg * robot.gravity_m_s2
        fz, fx = s.foot_forces[[1, 3], i].sum(), s.foot_forces[[0, 2], i].sum()
        assert abs(fx) < 1e-6 * weight and abs(fz - weight) < 1e-6 * weight
    a = audit(s)
    kinds = np.array([walk.steps[k].kind for k in s.step_index])
    for kind in ("initiation", "periodic", "termination"):
        sel = kinds == kind
        share = np.max(np.abs(a.effort_error_n_m[:, sel]) / a.peak_effort_n_m[:, None])
        assert share <= EFFORT_SHARE, (kind, share)
        assert np.max(np.abs(a.newton_residual[:, sel])) <= NEWTON_N, kind
        assert np.max(np.abs(a.cop_error_m[sel])) <= COP_M, kind
    assert a.lowest_sole_m.min() >= -1e-4


def test_walk_trajectory_passes_jtc_default_checks(walk):
    pytest.importorskip("trajectory_msgs")
    from biped_planner.ros.conversions import joint_trajectory
    from biped_planner.ros.jtc import JtcConfig, trajectory_problems

    msg = joint_trajectory(walk.samples(RATE_HZ, JOINTS), "world")
    config = JtcConfig(joints=tuple(JOINTS), command_interfaces=("position", "effort"))
    assert config.allow_nonzero_velocity_at_trajectory_end is False
    assert trajectory_problems(msg, config) == []


def test_walk_walks_and_stands_in_mujoco(walk):
    pytest.importorskip("mujoco")
    from biped_planner.sim.reference import from_walk
    from biped_planner.sim.runner import SimConfig
    from biped_planner.sim.walking import HOLD_S, simulate_walk

    ref = from_walk(walk, RATE_HZ, hold_s=HOLD_S)
    assert abs(ref.t[-1] - (walk.duration_s + HOLD_S)) < 0.02
    result, run = simulate_walk(ref, SimConfig(kp_n_m_rad=800.0))
    assert result.walked, result.stop_reason
    assert result.stood, (result.final_travel_m, result.final_pitch_range_rad)
    # The robot went forward about the planned two step lengths.
    assert 1.5 * PAPER[1] < run.qpos[-1, 0] - run.qpos[0, 0] < 2.5 * PAPER[1]


def test_a_walk_bag_simulates_from_standing_and_stands(walk, tmp_path):
    """The recorded walk (the bag the node and `biped-planner walk --bag-dir` write), simulated as
    `biped-planner simulate --from-bag` does: from standing still, the whole walk, then 2 s standing."""
    pytest.importorskip("mujoco")
    pytest.importorskip("trajectory_msgs")
    from biped_planner.ros import conversions, recording
    from biped_planner.sim.reference import from_walk_bag, is_walk_bag
    from biped_planner.sim.runner import SimConfig
    from biped_planner.sim.walking import HOLD_S, simulate_walk

    samples, trajectory, zmp, metrics, resolved = conversions.walk_messages(
        walk, RATE_HZ, JOINTS, "left", "world", load_planner().friction_coefficient)
    bag = recording.record_walk(tmp_path, resolved, trajectory, zmp, metrics, samples, "world")
    assert is_walk_bag(bag)
    ref = from_walk_bag(bag, HOLD_S)
    assert ref.num_steps == len(walk.steps) and abs(ref.t[-1] - walk.duration_s - HOLD_S) < 0.02
    assert np.allclose(ref.positions[:, 0], samples.positions[:, 0])
    # The bag as read back, sample by sample, against Pinocchio's inverse dynamics (standing phases included).
    from biped_planner.analysis.id_audit import audit, bag_samples, violations

    recorded = bag_samples(bag)
    assert recorded.t.size == samples.t.size
    a = audit(recorded)  # every criterion, its ends at rest (the bag's request says it starts and ends standing)
    assert np.isfinite(a.boundary_rate_rad_s).all()
    assert not violations(a), violations(a)
    result, _ = simulate_walk(ref, SimConfig(kp_n_m_rad=800.0))
    assert result.walked and result.stood, result


def test_a_failing_periodic_step_names_its_segment(planner):
    """A segment whose periodic step fails (here: its planner raises the gate's refusal) is named by index and
    speed x step length in the error, before any transient step is solved."""
    from biped_planner.core.errors import VerificationError

    def periodic(r):
        if r.speed_m_s == 0.52:
            raise VerificationError("two_phase: the plan fails the verification gate")
        return object(), "stub plan: stored, never read before the transient steps"

    request = WalkRequest("two_phase", (WalkSegment(0.5, 0.4, 2), WalkSegment(0.52, 0.41, 2)))
    with pytest.raises(VerificationError, match=r"^walk segment 1 \(periodic step 0.52 m/s x 0.41 m\): two_phase"):
        plan_walk(planner, request, periodic=periodic)


def test_the_walking_page_is_its_study_rendered_and_names_the_runs_that_did_not_stand():
    """docs/walking.md is what `walk-study --out docs` makes of the committed docs/walking/study.json; its fall line
    follows the runs (not text written for one outcome)."""
    import copy
    import json
    from pathlib import Path

    from biped_planner.sim.walking import markdown

    docs = Path(__file__).resolve().parents[1] / "docs"
    rows = json.loads((docs / "walking" / "study.json").read_text())
    page = markdown({"rows": rows, "rate_hz": RATE_HZ}, "biped-planner walk-study --out docs")
    assert page == (docs / "walking.md").read_text()
    falls = [(r, s) for r in rows for s in r["sims"] if s["required"] and not s["stood"]]
    line = next(x for x in page.splitlines() if x.startswith("Required runs standing at the end"))
    required = sum(s["required"] for r in rows for s in r["sims"])
    assert line.startswith(f"Required runs standing at the end: {required - len(falls)} / {required}.")
    assert line.count(" at Kp ") == len(falls)
    stood = copy.deepcopy(rows)  # every run standing: no fall named
    for r in stood:
        for s in r["sims"]:
            s["stood"] = s["stood"] or s["required"]
    page = markdown({"rows": stood, "rate_hz": RATE_HZ}, "cmd")
    assert f"standing at the end: {required} / {required}.\n" in page
    fell = copy.deepcopy(stood)  # one required run falling: named in the line
    sim = next(x for x in fell[0]["sims"] if x["required"])
    sim.update(walked=False, stood=False, stop_reason="off_track", t_stop_s=4.5)
    line = next(x for x in markdown({"rows": fell, "rate_hz": RATE_HZ}, "cmd").splitlines()
                if x.startswith("Required runs standing at the end"))
    assert line == (f"Required runs standing at the end: {required - 1} / {required}. {fell[0]['gait']} "
                    f"'{fell[0]['label']}' at Kp {sim['kp_n_m_rad']:g}, torso mass {sim['torso_mass_scale']:g} x "
                    "nominal: off_track at 4.50 s.")


def test_walk_planner_processes_run_one_job_each_and_send_the_planners_errors_back():
    """The walk's planner processes (core.pool.PlannerProcesses): on_every_process runs a job once on each; a
    planner error raised there (its arguments are not its message) comes back as itself, message kept; a cancel
    reaches every process."""
    from biped_planner.core.errors import PlanCancelledError
    from biped_planner.core.pool import PlannerProcesses
    from biped_planner.core.request import PlanRequest
    from biped_planner.core.walk import TransientJob, solve_stripped

    job = TransientJob("initiation", 0, 3, (PlanRequest("two_phase/initiation", *PAPER),), None, None)
    pool = PlannerProcesses(workers=2)
    try:
        futures = pool.on_every_process(solve_stripped, job, timeout_s=300)
        pool.cancel_running()  # the jobs submitted so far, queued or running
        assert len(futures) == 2
        for f in futures:
            with pytest.raises(PlanCancelledError, match=r"^cancelled after 0 iterations"):
                f.result(timeout=600)
    finally:
        pool.close()
